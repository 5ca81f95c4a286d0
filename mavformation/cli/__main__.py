"""`python -m mavformation.cli`."""

from mavformation.cli.main import main

raise SystemExit(main())
