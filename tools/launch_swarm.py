"""Launch the SIL swarm: the same as `mavformation swarm SCENARIO.toml [options]`."""

from __future__ import annotations

import sys

from mavformation.cli import main

if __name__ == "__main__":
    sys.exit(main(["swarm", *sys.argv[1:]]))
