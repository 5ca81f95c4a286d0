"""Resident memory of running processes, from /proc (Linux): for soak tests and the SIL bench."""

from __future__ import annotations

from pathlib import Path


def rss_mib(cmdline_contains: str) -> dict[int, float]:
    """{pid: resident set in MiB} of every process whose command line contains the string."""
    res = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            if cmdline_contains not in cmd:
                continue
            for line in (d / "status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    res[int(d.name)] = int(line.split()[1]) / 1024.0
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
