"""Scenarios: TOML to frozen dataclasses, offline runner, telemetry, report."""
