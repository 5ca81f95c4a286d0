"""A longer fuzz run of the CI fuzz targets (tests/fuzz): ``python tools/fuzz.py --minutes N``.

Runs the same hypothesis targets as ``pytest tests/fuzz``, each repeating rounds of new random
inputs until its share of the N minutes is spent (``MAVFORMATION_FUZZ_SECONDS`` per fuzz loop;
a CI round is >= 1000 inputs). With ``--atheris`` (if ``pip install atheris`` works) half of
the time goes to coverage-guided atheris runs of the pure parsers instead: the Zenoh payload
decoder, the scenario loader, and the vehicle's and the agent's MAVLink datagram parsers (each
in its own subprocess; corpus kept in runs/fuzz-corpus). Exit status: non-zero if any target
failed. Loopback only; everything started is stopped.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# fuzz loops in tests/fuzz: vehicle (API + GCS link), agent link, decoder, bus, scenario loader
N_LOOPS = 6
ATHERIS_TARGETS = ("decoder", "scenario", "vehicle_parse", "agent_parse")


def _atheris_target(name: str) -> None:
    """Body of one atheris run (in a subprocess): never returns (atheris exits)."""
    import atheris

    with atheris.instrument_imports():
        from mavformation.adapters.mavlink.transport import Counters, MavlinkTransport
        from mavformation.adapters.zenoh import wire
        from mavformation.scenario.load import ConfigError, loads_scenario
        from mavlink_common.links import UdpLink
        from sim_vehicles.mavlink import endpoint as mavlink_endpoint

    if name == "decoder":

        def one(data: bytes) -> None:
            try:
                wire.decode_state(data)
            except wire.PayloadError:
                pass

    elif name == "scenario":

        def one(data: bytes) -> None:
            try:
                loads_scenario(data.decode("utf-8", errors="replace"), "fuzz.toml")
            except ConfigError:
                pass

    elif name == "vehicle_parse":
        link = mavlink_endpoint.MavLink(
            "fuzz", 1, 1, ("127.0.0.1", 0), ("127.0.0.1", 9), mavlink_endpoint.Counters()
        )
        bad: list[str] = []

        def one(data: bytes) -> None:
            link._parse_datagram(data, lambda kind, _d: bad.append(kind))
            if "parse_error" in bad:
                raise AssertionError(f"parse_error on {data!r}")
            bad.clear()

    else:
        counters = Counters("fuzz")
        udp = MavlinkTransport(UdpLink(("127.0.0.1", 0), None, True), 245, 191, counters)

        def one(data: bytes) -> None:
            udp._parse(data)
            if "parse_error" in counters.snapshot():
                raise AssertionError(f"parse_error on {data!r}")

    atheris.Setup([sys.argv[0], *sys.argv[3:]], one)
    atheris.Fuzz()


def main() -> int:
    if len(sys.argv) > 2 and sys.argv[1] == "--atheris-target":
        _atheris_target(sys.argv[2])
        return 0
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0, help="total wall time (default 10)")
    p.add_argument("--atheris", action="store_true", help="also run atheris on the parsers")
    args = p.parse_args()
    total_s = max(6.0, args.minutes * 60.0)
    atheris_s = 0.0
    if args.atheris:
        try:
            import atheris  # noqa: F401
        except ImportError:
            print("atheris is not installed (pip install atheris): hypothesis only")
        else:
            atheris_s = total_s / 2
    env = dict(os.environ, PYTHONPATH=str(REPO))
    failed = []
    per_loop = (total_s - atheris_s) / N_LOOPS
    env["MAVFORMATION_FUZZ_SECONDS"] = f"{per_loop:.1f}"
    print(f"hypothesis: {per_loop:.0f} s per fuzz loop ({N_LOOPS} loops)", flush=True)
    cmd = [sys.executable, "-m", "pytest", "-q", "-s", "-p", "no:cacheprovider",
           f"--timeout={int(per_loop * 3 + 300)}", "tests/fuzz"]  # fmt: skip
    if subprocess.run(cmd, cwd=REPO, env=env).returncode != 0:
        failed.append("tests/fuzz")
    if atheris_s:
        per = int(atheris_s / len(ATHERIS_TARGETS))
        for name in ATHERIS_TARGETS:
            print(f"atheris {name}: {per} s", flush=True)
            corpus = REPO / "runs" / "fuzz-corpus" / name
            corpus.mkdir(parents=True, exist_ok=True)
            rc = subprocess.run(
                [sys.executable, __file__, "--atheris-target", name,
                 f"-max_total_time={per}", "-rss_limit_mb=2048", str(corpus)],
                cwd=REPO, env=env, timeout=per + 120,
            ).returncode  # fmt: skip
            if rc != 0:
                failed.append(f"atheris {name}")
    print("FAILED: " + ", ".join(failed) if failed else "fuzz: all targets passed", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
