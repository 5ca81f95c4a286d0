"""The `mavformation` command line."""
