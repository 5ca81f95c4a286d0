"""The view's cost to the control loop (docs/view.md): step p50/p99 with and without it.

Fig 11 offline (3 vehicles), each control step (all agents' sense + solve + act, the observer,
the airframes' advance) measured between the runner's per-step progress callbacks, as wall time
and as the control thread's own CPU time (``thread_time``: robust on a loaded machine), and the
observer call alone, in runs of the same flight:
- ``none``: no observer;
- ``recording``: the offline recorder (recording.rrd, batched columns);
- ``live``: what a SIL agent runs: each vehicle's LiveView (a background thread each, its
  recorder writing a file), the control thread only queueing.

    .venv/bin/python tools/bench_view.py [--quick]      (also: tools/bench.py --only view)
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario

ROOT = Path(__file__).resolve().parent.parent


def _pct(a: list[float]) -> dict[str, float]:  # s -> us
    x = np.asarray(a) * 1e6
    return {"p50": round(float(np.percentile(x, 50)), 1),
            "p99": round(float(np.percentile(x, 99)), 1)}  # fmt: skip


def step_times(mode: str, duration_s: float) -> dict[str, float]:
    from mavformation.view.live import LiveView
    from mavformation.view.offline import RRD_NAME, OfflineView
    from mavformation.view.viewer import open_stream

    sc = load_scenario(ROOT / "tools/scenarios/paper_fig11.toml",
                       [f"duration_s={duration_s}", "controller.solver=daqp"])  # fmt: skip
    marks: list[float] = []
    cpu: list[float] = []
    obs: list[float] = []

    def progress(done: int, total: int) -> None:
        marks.append(time.perf_counter())
        cpu.append(time.thread_time())  # the control thread's own CPU (not the view's threads)

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        observe = None
        closers = []
        if mode == "recording":
            observe = OfflineView(open_stream("bench", out / RRD_NAME), sc)
            closers.append(observe.close)
        elif mode == "live":
            views = {
                v.vehicle_id: LiveView(
                    sc, v.vehicle_id,
                    (lambda vid=v.vehicle_id: open_stream("bench", out / f"agent_{vid}.rrd")),
                )
                for v in sc.vehicles
            }  # fmt: skip
            closers += [v.close for v in views.values()]

            def observe(reports, q_ned):  # type: ignore[no-untyped-def]
                for vid, r in reports.items():
                    views[vid](r)

        timed = None
        if observe is not None:
            inner = observe

            def timed(reports, q_ned):  # type: ignore[no-untyped-def]
                t0 = time.perf_counter()
                inner(reports, q_ned)
                obs.append(time.perf_counter() - t0)

        run_scenario(sc, out, plots=False, record_timing=False, progress=progress,
                     observe=timed)  # fmt: skip
        for c in closers:
            c()
    res = {"wall": _pct(list(np.diff(marks))), "cpu": _pct(list(np.diff(cpu)))}
    if obs:
        res["observer"] = _pct(obs)  # the view's own share of the step (control thread)
    return res


def bench_view(quick: bool) -> dict[str, object]:
    duration = 10.0 if quick else 20.0
    res: dict[str, object] = {m: step_times(m, duration) for m in ("none", "recording", "live")}
    res["none_again"] = step_times("none", duration)  # the machine's drift between runs
    base = res["none"]["cpu"]["p99"]  # type: ignore[index]
    for m in ("recording", "live"):
        res[f"{m}_cpu_p99_over_none"] = round(res[m]["cpu"]["p99"] / base, 3)  # type: ignore[index]
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    print("Fig 11 offline, one control step of 3 vehicles (us):")
    for k, v in bench_view(args.quick).items():
        print(f"  {k}: {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
