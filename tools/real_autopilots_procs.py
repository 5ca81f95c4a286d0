"""Start and stop real autopilots (PX4 SITL with SIH, ArduCopter SITL) for tools/real_autopilots.py
and tests/real_autopilots/. Nothing here builds them: the binaries come from
``MAVFORMATION_PX4_BIN`` / ``MAVFORMATION_ARDUCOPTER_BIN`` (see /work/shared/SITL.md).

Both bind 0.0.0.0: everything runs inside a private network namespace (``ensure_netns`` re-runs
the calling script under ``unshare -n`` with only loopback up). Every process is started in its
own session and stopped by process group (SIGTERM, 5 s, SIGKILL) in ``Autopilots.stop_all``.

Ports: PX4 instance i streams its API link to UDP 14540+i, the GCS link to 14550 and SIH's ground
truth (HIL_STATE_QUATERNION) to 19410+i. ArduCopter instance i gets ``--serial0
udpclient:127.0.0.1:14540+i`` (the agent) and ``--serial1 udpclient:127.0.0.1:19410+i`` (a
second link the recorder reads ATTITUDE from).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from mavlink_common.geo import GeoPoint

PX4_ENV, ARDUCOPTER_ENV = "MAVFORMATION_PX4_BIN", "MAVFORMATION_ARDUCOPTER_BIN"
API_PORT_BASE, TRUTH_PORT_BASE = 14540, 19410
STOP_WAIT_S = 5.0
NETNS_FLAG = "MAVFORMATION_IN_NETNS"


def binary(env: str) -> Path | None:
    """The binary an environment variable names, if it is an executable file."""
    value = os.environ.get(env)
    if not value:
        return None
    p = Path(value)
    return p if p.is_file() and os.access(p, os.X_OK) else None


def only_loopback() -> bool:
    """Whether this process's network namespace has no interface but lo."""
    out = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True, check=False)
    names = [ln.split(":")[1].strip() for ln in out.stdout.splitlines() if ln.count(":") >= 2]
    return names == ["lo"]


def ensure_netns(argv: list[str]) -> None:
    """Re-run ``argv`` (this script) inside a private loopback-only network namespace, unless
    already in one; exits with its status. ``unshare -n`` (root) or ``unshare -rn``."""
    if only_loopback():
        subprocess.run(["ip", "link", "set", "lo", "up"], check=False, capture_output=True)
        return
    if os.environ.get(NETNS_FLAG):
        raise SystemExit("error: re-run in a new namespace, but it has more than lo")
    if shutil.which("unshare") is None:
        raise SystemExit("error: unshare not found: cannot make a private network namespace")
    for flags in ("-n", "-rn"):
        if subprocess.run(["unshare", flags, "true"], capture_output=True).returncode == 0:
            inner = "ip link set lo up && exec " + " ".join(_quote(a) for a in argv)
            env = dict(os.environ, **{NETNS_FLAG: "1"})
            raise SystemExit(
                subprocess.run(["unshare", flags, "bash", "-c", inner], env=env).returncode
            )
    raise SystemExit("error: cannot create a network namespace (unshare -n and -rn refused)")


def _quote(a: str) -> str:
    return "'" + a.replace("'", "'\\''") + "'"


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen[bytes]
    log: Path

    def text(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""

    def alive(self) -> bool:
        return self.popen.poll() is None


@dataclass
class Autopilots:
    """The processes of one run (autopilots and agents); ``stop_all`` always leaves none."""

    workdir: Path
    procs: list[Proc] = field(default_factory=list)

    def start(
        self, name: str, cmd: list[str], cwd: Path, env: dict[str, str] | None = None
    ) -> Proc:
        cwd.mkdir(parents=True, exist_ok=True)
        log = self.workdir / f"{name}.log"
        with log.open("wb") as fh:
            popen = subprocess.Popen(
                cmd, cwd=cwd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                env=dict(os.environ, PYTHONUNBUFFERED="1", **(env or {})), start_new_session=True,
            )  # fmt: skip
        p = Proc(name, popen, log)
        self.procs.append(p)
        return p

    def px4(self, bin_path: Path, instance: int, home: GeoPoint) -> Proc:
        """PX4 SITL, SIH quadrotor, instance ``instance`` (MAV_SYS_ID = instance + 1)."""
        env = {
            "PX4_SYS_AUTOSTART": "10040",
            "PX4_SIMULATOR": "sihsim",
            "PX4_SIM_MODEL": "sihsim_quadx",
            "PX4_HOME_LAT": f"{home.lat_deg:.8f}",
            "PX4_HOME_LON": f"{home.lon_deg:.8f}",
            "PX4_HOME_ALT": f"{home.alt_m:.3f}",
        }
        etc = bin_path.resolve().parent.parent / "etc"
        cwd = self.workdir / f"px4_{instance}"
        return self.start(
            f"px4_{instance}", [str(bin_path), "-i", str(instance), "-d", str(etc)], cwd, env
        )

    def arducopter(self, bin_path: Path, instance: int, sysid: int, home: GeoPoint) -> Proc:
        """ArduCopter SITL quad, instance ``instance``, serial0 to the agent, serial1 to the
        recorder; defaults from the source tree's copter.parm, fresh parameters (-w)."""
        root = bin_path.resolve().parents[3]  # <root>/build/sitl/bin/arducopter
        parm = root / "Tools" / "autotest" / "default_params" / "copter.parm"
        cmd = [
            str(bin_path), "-w", "--model", "quad", "--speedup", "1", "--sysid", str(sysid),
            "-I", str(instance), "--home",
            f"{home.lat_deg:.8f},{home.lon_deg:.8f},{home.alt_m:.3f},0",
            "--defaults", str(parm),
            "--serial0", f"udpclient:127.0.0.1:{API_PORT_BASE + instance}",
            "--serial1", f"udpclient:127.0.0.1:{TRUTH_PORT_BASE + instance}",
        ]  # fmt: skip
        cwd = self.workdir / f"arducopter_{instance}"
        return self.start(f"arducopter_{instance}", cmd, cwd)

    def wait_text(self, p: Proc, text: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while text not in p.text():
            if not p.alive():
                raise RuntimeError(f"{p.name} exited ({p.popen.returncode}):\n{p.text()[-2000:]}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"{p.name}: no '{text}' after {timeout_s:g} s")
            time.sleep(0.1)

    def stop_all(self) -> None:
        for p in reversed(self.procs):  # agents (started last) first
            if p.alive():
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.popen.pid, signal.SIGTERM)
            try:
                p.popen.wait(timeout=STOP_WAIT_S)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.popen.pid, signal.SIGKILL)
                p.popen.wait(timeout=STOP_WAIT_S)


def python_cmd(*args: str) -> list[str]:
    return [sys.executable, *args]
