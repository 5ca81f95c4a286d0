"""`python -m mavformation.cli`."""

from mavformation.cli.main.main import main

raise SystemExit(main())
