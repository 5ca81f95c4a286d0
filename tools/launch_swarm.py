"""Launch the SIL swarm: the same as `mavformation swarm SCENARIO.toml [options]`.

Every option of the CLI applies, e.g. ``--lockstep`` or ``--vehicles-per-process K`` (K agents
in each process, docs/agent_host.md).
"""

from __future__ import annotations

import sys

from mavformation.cli.main import main

if __name__ == "__main__":
    sys.exit(main(["swarm", *sys.argv[1:]]))
