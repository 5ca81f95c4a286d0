"""Real autopilots as swarm vehicles: PX4 SITL with SIH and ArduCopter SITL (pure commands).

One autopilot process per vehicle, each in its own working directory, its home at the vehicle's
start (the scenario's [world] moved by start_enu_m's east and north, on the ground: a real
autopilot boots landed). Nothing here builds them (docs/real_autopilots.md, /work/shared/SITL.md);
``mavformation swarm --vehicles px4-sih --px4-bin PATH`` and tools/real_autopilots*.py start them
from these command lines.

Ports, as each autopilot lays them out by its instance number ``-i``/``-I``:
- PX4 instance k streams its API link to UDP 14540 + k (from 14580 + k), its GCS link to 14550
  (from 18570 + k) and SIH's truth to 19410 + k; instances 0-9 only (from 10 on PX4 sends every
  API link to 14549). PX4 also takes the machine-wide files /tmp/px4_lock-k and /tmp/px4-sock-k,
  which a network namespace does not separate: ``free_px4_instances`` picks instance numbers
  nobody holds, and MAV_SYS_ID is set to the vehicle's id (``PX4_PARAM_MAV_SYS_ID``), not k + 1.
- ArduCopter instance k: ``--serial0 udpclient:127.0.0.1:<api port>`` (the agent),
  ``--serial1 udpclient:127.0.0.1:<gcs port>``; it binds TCP 5763 + 10 k (SERIAL2), and its
  sysid is ``--sysid``.
Both bind 0.0.0.0: run them in a private loopback-only network namespace (``ensure_netns``).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shlex
import shutil
import subprocess
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from mavlink_common.geo import GeoPoint, LatLonAlt, geodetic_from_enu

AutopilotKind = Literal["px4-sih", "ardupilot-sitl"]
VEHICLE_KINDS: tuple[str, ...] = ("sim", "px4-sih", "ardupilot-sitl")
PX4_ENV, ARDUCOPTER_ENV = "MAVFORMATION_PX4_BIN", "MAVFORMATION_ARDUCOPTER_BIN"
API_PORT_BASE, GCS_PORT, TRUTH_PORT_BASE = 14540, 14550, 19410
PX4_MAX_INSTANCES = 10  # from instance 10 on, PX4 sends every API link to 14549
PX4_LOCK = "/tmp/px4_lock-{}"  # platforms/posix/src/px4/common/main.cpp
NETNS_FLAG = "MAVFORMATION_IN_NETNS"
# What each prints once it runs (its stdout): the launcher's readiness for an autopilot.
READY_TEXT: dict[str, str] = {"px4-sih": "Ready for takeoff", "ardupilot-sitl": "Starting SITL"}
AGENT_AUTOPILOT: dict[str, str] = {"px4-sih": "px4", "ardupilot-sitl": "ardupilot"}


class AutopilotError(ValueError):
    """A binary, instance or port that cannot start this swarm (a message for a person)."""


@dataclass(frozen=True)
class AutopilotChild:
    """One autopilot process: ``cmd`` run in ``cwd`` with ``env`` added to the environment."""

    name: str
    cmd: tuple[str, ...]
    cwd: Path
    env: tuple[tuple[str, str], ...]
    api_port: int  # where it sends its API link: its agent listens there


def binary(env: str) -> Path | None:
    """The binary an environment variable names, if it is an executable file."""
    value = os.environ.get(env)
    if not value:
        return None
    p = Path(value)
    return p if p.is_file() and os.access(p, os.X_OK) else None


def check_binary(path: str | Path | None, flag: str, env: str) -> Path:
    """The autopilot binary of ``flag`` (or of ``env``), or AutopilotError saying what is wrong."""
    if path is None:
        path = os.environ.get(env) or None
    if path is None:
        raise AutopilotError(f"{flag}: required (or set {env}); see docs/real_autopilots.md")
    p = Path(path)
    if not p.exists():
        raise AutopilotError(f"{flag} {p}: no such file")
    if not p.is_file():
        raise AutopilotError(f"{flag} {p}: not a file")
    if not os.access(p, os.X_OK):
        raise AutopilotError(f"{flag} {p}: not executable (chmod +x, or the build's binary)")
    return p


def home_of(world: LatLonAlt, start_enu_m: Iterable[float]) -> GeoPoint:
    """A vehicle's home: [world] moved to its start's east and north, at [world]'s altitude."""
    e, n, _ = (float(x) for x in start_enu_m)
    return geodetic_from_enu(world, e, n, 0.0)


def px4_instance_free(k: int) -> bool:
    """Whether no PX4 holds instance ``k``'s lock file (any namespace of this machine)."""
    try:
        fd = os.open(PX4_LOCK.format(k), os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        return False
    try:
        fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    else:
        fcntl.lockf(fd, fcntl.LOCK_UN)
        return True
    finally:
        os.close(fd)


def free_px4_instances(n: int) -> list[int]:
    """``n`` PX4 instance numbers in 0-9 that no running PX4 holds, lowest first."""
    free = [k for k in range(PX4_MAX_INSTANCES) if px4_instance_free(k)]
    if len(free) < n:
        raise AutopilotError(
            f"--vehicles px4-sih: {n} vehicles need {n} PX4 instances, but only {len(free)} of "
            f"0-{PX4_MAX_INSTANCES - 1} are free (others hold /tmp/px4_lock-K: PX4 runs there)"
        )
    return free[:n]


def px4_child(
    bin_path: Path, instance: int, sysid: int, home: GeoPoint, workdir: Path
) -> AutopilotChild:
    """PX4 SITL, SIH quadrotor (SYS_AUTOSTART 10040), instance ``instance``, id ``sysid``."""
    env = (
        ("PX4_SYS_AUTOSTART", "10040"),
        ("PX4_SIMULATOR", "sihsim"),
        ("PX4_SIM_MODEL", "sihsim_quadx"),
        ("PX4_HOME_LAT", f"{home.lat_deg:.8f}"),
        ("PX4_HOME_LON", f"{home.lon_deg:.8f}"),
        ("PX4_HOME_ALT", f"{home.alt_m:.3f}"),
        ("PX4_PARAM_MAV_SYS_ID", str(sysid)),
    )
    etc = bin_path.resolve().parent.parent / "etc"
    cmd = (str(bin_path), "-i", str(instance), "-d", str(etc))
    return AutopilotChild(f"px4_{sysid}", cmd, workdir, env, API_PORT_BASE + instance)


def arducopter_defaults(bin_path: Path) -> Path:
    """The source tree's copter.parm beside <root>/build/sitl/bin/arducopter."""
    root = bin_path.resolve().parents[3]
    return root / "Tools" / "autotest" / "default_params" / "copter.parm"


def arducopter_child(
    bin_path: Path,
    instance: int,
    sysid: int,
    home: GeoPoint,
    workdir: Path,
    api_port: int,
    second_port: int,
) -> AutopilotChild:
    """ArduCopter SITL quad from fresh parameters (-w, copter.parm defaults): serial0 to the agent
    on ``api_port``, serial1 to ``second_port`` (the launcher's GCS link, or a recorder)."""
    cmd = (
        str(bin_path), "-w", "--model", "quad", "--speedup", "1", "--sysid", str(sysid),
        "-I", str(instance), "--home",
        f"{home.lat_deg:.8f},{home.lon_deg:.8f},{home.alt_m:.3f},0",
        "--defaults", str(arducopter_defaults(bin_path)),
        "--serial0", f"udpclient:127.0.0.1:{api_port}",
        "--serial1", f"udpclient:127.0.0.1:{second_port}",
    )  # fmt: skip
    return AutopilotChild(f"arducopter_{sysid}", cmd, workdir, (), api_port)


def arducopter_tcp_port(instance: int) -> int:
    """The TCP port ArduCopter SITL instance ``instance`` binds for its SERIAL2 (a server)."""
    return 5763 + 10 * instance


def autopilot_children(
    kind: str,
    bin_path: Path,
    world: LatLonAlt,
    starts: Iterable[tuple[int, Iterable[float]]],
    instances: Iterable[int],
    out_dir: Path,
    gcs_port: int = GCS_PORT,
) -> list[AutopilotChild]:
    """One autopilot per (vehicle id, start_enu_m), its home at the start, its directory
    ``out_dir/<name>``: PX4 instance k sends its API link to 14540 + k; ArduCopter instance k
    to 14540 + k too (its serial0), its GCS link to ``gcs_port``."""
    out = []
    for (vid, start), k in zip(starts, instances, strict=True):
        home = home_of(world, start)
        if kind == "px4-sih":
            out.append(px4_child(bin_path, k, vid, home, out_dir / f"px4_{vid}"))
        elif kind == "ardupilot-sitl":
            d = out_dir / f"arducopter_{vid}"
            out.append(arducopter_child(bin_path, k, vid, home, d, API_PORT_BASE + k, gcs_port))
        else:
            raise ValueError(f"not an autopilot kind: {kind!r}")
    return out


def own_ports(kind: str, instance: int) -> list[tuple[str, int]]:
    """(protocol, port) each autopilot instance binds itself (the launcher checks them free)."""
    if kind == "px4-sih":
        return [("udp", 14580 + instance), ("udp", 18570 + instance), ("udp", 19450 + instance)]
    return [("tcp", arducopter_tcp_port(instance))]


# --- network namespace -----------------------------------------------------------------------


def only_loopback() -> bool:
    """Whether this process's network namespace has no interface but lo."""
    out = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True, check=False)
    names = [ln.split(":")[1].strip() for ln in out.stdout.splitlines() if ln.count(":") >= 2]
    return names == ["lo"]


def ensure_netns(argv: list[str]) -> None:
    """Re-run ``argv`` inside a private loopback-only network namespace, unless already in one
    (then bring lo up and return); exits with its status. ``unshare -n`` (root) or ``-rn``."""
    if only_loopback():
        subprocess.run(["ip", "link", "set", "lo", "up"], check=False, capture_output=True)
        return
    if os.environ.get(NETNS_FLAG):
        raise SystemExit("error: re-run in a new network namespace, but it has more than lo")
    if shutil.which("unshare") is None:
        raise SystemExit("error: unshare not found: cannot make a private network namespace")
    # A PID namespace too where allowed: if this process dies, even by SIGKILL, the kernel
    # ends every autopilot and agent in it (the namespace's first process is gone).
    kill = ["-p", "-f", "--kill-child"]
    for flags in (["-n", *kill], ["-rn", *kill], ["-n"], ["-rn"]):
        if subprocess.run(["unshare", *flags, "true"], capture_output=True).returncode == 0:
            inner = "ip link set lo up && exec " + shlex.join(argv)
            env = dict(os.environ, **{NETNS_FLAG: "1"})
            with contextlib.suppress(KeyboardInterrupt):
                raise SystemExit(
                    subprocess.run(["unshare", *flags, "bash", "-c", inner], env=env).returncode
                )
            raise SystemExit(130)
    raise SystemExit("error: cannot create a network namespace (unshare -n and -rn refused)")


__all__ = [
    "AGENT_AUTOPILOT",
    "API_PORT_BASE",
    "ARDUCOPTER_ENV",
    "GCS_PORT",
    "PX4_ENV",
    "READY_TEXT",
    "TRUTH_PORT_BASE",
    "VEHICLE_KINDS",
    "AutopilotChild",
    "AutopilotError",
    "AutopilotKind",
    "arducopter_child",
    "autopilot_children",
    "arducopter_tcp_port",
    "binary",
    "check_binary",
    "ensure_netns",
    "free_px4_instances",
    "home_of",
    "only_loopback",
    "own_ports",
    "px4_child",
]
