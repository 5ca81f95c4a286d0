"""Resident memory of running processes (/proc, Linux) and a run's mission time: for the soak
test and the SIL bench."""

from __future__ import annotations

import json
from pathlib import Path


def processes(cmdline_contains: str) -> dict[int, str]:
    """{pid: command line} of every process whose command line contains the string."""
    res = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:  # the process ended meanwhile
            continue
        if cmdline_contains in cmd:
            res[int(d.name)] = cmd
    return res


def rss_mib(cmdline_contains: str) -> dict[int, float]:
    """{pid: resident set in MiB} of every process whose command line contains the string."""
    res = {}
    for pid in processes(cmdline_contains):
        try:
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    res[pid] = int(line.split()[1]) / 1024.0
        except OSError:  # the process ended meanwhile
            continue
    return res


def children(pid: int) -> list[int]:
    """Pids whose parent is ``pid``."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def cmdline(pid: int) -> str:
    """The command line of ``pid``, space-separated ("" once it has ended)."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def newest_mission_t(run_dir: Path) -> float:
    """The newest mission time (s) any agent of a run directory has reported in its status
    lines (``agent*.log``), or -1 before the first."""
    best = -1.0
    for log in run_dir.glob("agent*.log"):
        try:
            tail = log.read_bytes()[-4000:].decode(errors="replace").splitlines()
        except OSError:
            continue
        for line in reversed(tail):
            if line.startswith('{"vehicle"') and '"t_s"' in line:
                try:
                    best = max(best, float(json.loads(line)["t_s"]))
                except (ValueError, KeyError):
                    pass
                break
    return best
