"""`mavformation bench` runs tools/bench.py of the checkout, with its own flags."""

from __future__ import annotations

import subprocess
import sys


def test_bench_subcommand_hands_its_flags_to_the_benchmark() -> None:
    p = subprocess.run(
        [sys.executable, "-m", "mavformation.cli", "bench", "--help"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "--only" in p.stdout and "sil" in p.stdout  # tools/bench.py's own options
    assert "lockstep" in p.stdout  # tools/bench_lockstep.py: the lockstep timings


def test_bench_subcommand_refuses_an_unknown_section() -> None:
    p = subprocess.run(
        [sys.executable, "-m", "mavformation.cli", "bench", "--only", "nothing"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert p.returncode == 2 and "invalid choice" in p.stderr
