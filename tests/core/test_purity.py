"""The pure core and the agent load no I/O libraries (DESIGN: ports and adapters)."""

from __future__ import annotations

import json
import subprocess
import sys

FORBIDDEN = ("pymavlink", "zenoh")

_PROBE = """
import json, sys
import mavformation.core.mpc, mavformation.core.thrust, mavformation.core.formation
import mavformation.agent.control
print(json.dumps(sorted(sys.modules)))
"""


def test_core_and_agent_import_neither_pymavlink_nor_zenoh() -> None:
    # A fresh interpreter: this test process may already hold them (other tests, plugins).
    out = subprocess.run(
        [sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=60, check=True
    )
    modules = json.loads(out.stdout)
    assert "mavformation.agent.control" in modules and "mavformation.core.mpc" in modules
    loaded = [m for m in modules if m.split(".")[0] in FORBIDDEN]
    assert loaded == []


def test_forbidden_packages_are_installed() -> None:
    """Guard against a vacuous pass: the probe would also pass if they were not installed."""
    import importlib.util

    for name in FORBIDDEN:
        assert importlib.util.find_spec(name) is not None, name
