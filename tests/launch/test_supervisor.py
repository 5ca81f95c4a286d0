"""The supervisor on real child processes (small Python scripts): readiness, failures on start,
the stop order, SIGKILL after the stop timeout, and no process or open log left on any path."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from mavformation.launch.plan import ChildSpec, Role
from mavformation.launch.readiness import emit_ready, parse_ready, ready_line
from mavformation.launch.supervisor import StartFailed, Supervisor


def script(body: str) -> tuple[str, ...]:
    return (sys.executable, "-c", body)


def ready_then_wait(role: str, record: Path | None = None, **info: object) -> tuple[str, ...]:
    """A child that prints its ready line and waits for SIGTERM (then appends ``role`` to
    ``record``, the stop order, and exits 0)."""
    on_term = f"open({str(record)!r}, 'a').write({role!r} + '\\n'), " if record else ""
    return script(
        "import signal, sys, threading\n"
        "from mavformation.launch.readiness import emit_ready\n"
        "done = threading.Event()\n"
        f"signal.signal(signal.SIGTERM, lambda *_: ({on_term}done.set()))\n"
        f"emit_ready({role!r}, **{info!r})\n"
        "done.wait()\n"
    )


def open_logs(log_dir: Path) -> list[str]:
    """Files under log_dir this process holds open."""
    out = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith(str(log_dir)):
            out.append(target)
    return out


def test_ready_line_round_trip() -> None:
    line = ready_line("agent", vehicle=2)
    assert parse_ready(line) == {"ready": "agent", "vehicle": 2}
    for other in ("READY", '{"vehicle": 2, "t_s": 1.0}', "{not json", '{"ready": 1}', ""):
        assert parse_ready(other) is None
    with pytest.raises(ValueError, match="role"):
        ready_line("")
    with pytest.raises(ValueError, match="info key"):
        ready_line("x", ready="y")

    class Sink:
        text = ""

        def write(self, s: str) -> None:
            self.text += s

        def flush(self) -> None:
            pass

    sink = Sink()
    emit_ready("relay", sink, listen="127.0.0.1:1")  # type: ignore[arg-type]
    assert sink.text == ready_line("relay", listen="127.0.0.1:1") + "\n"


def test_group_ready_then_stopped_in_order(tmp_path: Path) -> None:
    record = tmp_path / "stopped.txt"
    specs: list[tuple[str, Role]] = [
        ("relay_1", "relay"),
        ("sim-vehicles", "vehicles"),
        ("zenoh-router", "router"),
        ("agent_1", "agent"),
    ]
    with Supervisor(tmp_path) as sup:
        for name, role in specs:
            vids = (1,) if role == "agent" else ()
            info = {"vehicle": 1} if role == "agent" else {}
            (c,) = sup.start_group(
                [ChildSpec(name, role, ready_then_wait(role, record, **info), vids)], 20.0
            )
            assert c.is_ready and c.ready[0]["ready"] == role and c.running()
        sup.stop_all()
        assert all(c.proc.returncode == 0 for c in sup.children)
    # Agents first (they hand back), then the vehicles, then what carries traffic.
    stopped = record.read_text().split()
    assert stopped[:2] == ["agent", "vehicles"] and sorted(stopped[2:]) == ["relay", "router"]
    assert open_logs(tmp_path) == []


def test_agent_host_is_ready_with_every_vehicle(tmp_path: Path) -> None:
    body = (
        "import sys, time\n"
        "from mavformation.launch.readiness import emit_ready\n"
        "emit_ready('agent', vehicle=1)\n"
        "sys.stdin.close()\n"
        'print(\'{"vehicle": 1, "t_s": 0.5, "mode": "x"}\', flush=True)\n'
        "emit_ready('agent', vehicle=2)\n"
        'print(\'{"vehicle": 2, "done": true, "steps": 3}\', flush=True)\n'
    )
    with Supervisor(tmp_path) as sup:
        (host,) = sup.start_group([ChildSpec("agents_1-2", "agent", script(body), (1, 2))], 20.0)
        assert host.is_ready
        assert sup.wait_for(lambda: host.eof, 20.0)
        assert host.status[1]["t_s"] == 0.5 and host.done[2]["steps"] == 3
    half = script(f"print({ready_line('agent', vehicle=1)!r})")
    one = ChildSpec("agents_1-2", "agent", half, (1, 2))
    with Supervisor(tmp_path) as sup, pytest.raises(StartFailed, match="agents_1-2 exited"):
        sup.start_group([one], 20.0)


def test_exit_before_ready_names_the_child_and_stops_the_rest(tmp_path: Path) -> None:
    good = ChildSpec("relay_1", "relay", ready_then_wait("relay"))
    fails = script("import sys; print('cannot bind', file=sys.stderr); sys.exit(1)")
    bad = ChildSpec("relay_2", "relay", fails)
    with pytest.raises(StartFailed, match=r"relay_2 exited before it was ready \(status 1"):
        with Supervisor(tmp_path) as sup:
            sup.start_group([good, bad], 20.0)
    assert "cannot bind" in (tmp_path / "relay_2.log").read_text()
    # The other was stopped on the way out (by SIGTERM, maybe before it was ready).
    assert [c.proc.returncode for c in sup.children] in ([0, 1], [-15, 1])
    assert open_logs(tmp_path) == []


def test_not_ready_in_time_and_interrupted(tmp_path: Path) -> None:
    silent = ChildSpec("sim-vehicles", "vehicles", script("import time; time.sleep(60)"))
    with Supervisor(tmp_path, stop_timeout_s=5.0) as sup:
        with pytest.raises(StartFailed, match="sim-vehicles not ready after 0.3 s"):
            sup.start_group([silent], 0.3)
        with pytest.raises(StartFailed, match="interrupted"):
            sup.start_group([silent], 20.0, interrupted=lambda: True)
    assert all(c.proc.returncode is not None for c in sup.children)


def test_a_child_ignoring_sigterm_is_killed(tmp_path: Path) -> None:
    stubborn = script(
        "import signal, time\n"
        "from mavformation.launch.readiness import emit_ready\n"
        "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
        "emit_ready('relay')\n"
        "time.sleep(60)\n"
    )
    with Supervisor(tmp_path, stop_timeout_s=0.5) as sup:
        (c,) = sup.start_group([ChildSpec("relay_1", "relay", stubborn)], 20.0)
    assert c.proc.returncode == -9
    assert open_logs(tmp_path) == []


def test_an_error_inside_leaves_nothing_running(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError, match="boom"):
        with Supervisor(tmp_path) as sup:
            sup.start_group(
                [ChildSpec("sim-vehicles", "vehicles", ready_then_wait("vehicles"))], 20.0
            )
            raise RuntimeError("boom")
    assert sup.children[0].proc.returncode == 0
    assert open_logs(tmp_path) == []


def test_start_of_a_missing_program_closes_its_log(tmp_path: Path) -> None:
    with Supervisor(tmp_path) as sup, pytest.raises(FileNotFoundError):
        sup.start(ChildSpec("relay_1", "relay", (str(tmp_path / "no-such-program"),)))
    assert open_logs(tmp_path) == [] and sup.children == []
