"""The view's cost to the control loop (docs/view.md): step p50/p99 with and without it.

Fig 11 offline (3 vehicles), each control step (all agents' sense + solve + act, the observer,
the airframes' advance) measured between the runner's per-step progress callbacks, as wall time
and as the control thread's own CPU time (``thread_time``), and the observer call alone. Modes:
- ``none``, ``recording``, ``none_b``: unpaced (as an offline run): no view, the offline
  recording (recording.rrd, its writer process behind the ring), no view again (the noise);
- ``paced_none``, ``paced_live``, ``paced_none_b``: paced at Ts, as a SIL agent's loop is (each
  step starts at its tick): no view, what SIL agents run (each vehicle's LiveView, a writer
  process each), no view again (the noise).

The modes are interleaved in rounds, in a rotated order, so that the machine's drift (it is
shared) falls on every mode alike. Ratios are p99(mode) / p99(its baseline without the view):
over all rounds' steps pooled, with the spread of the per-round ratios (min..max), and over each
step's least time in the rounds (the flight is deterministic, so step k is the same work in
every run: its least time filters the interference of the other programs out).
``observer_cpu``: the control thread's CPU time in the view's call.

    .venv/bin/python tools/bench_view.py [--quick] [--rounds N] [--out JSON] [--doc MD]
    (also tools/bench.py --only view)
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario

ROOT = Path(__file__).resolve().parent.parent
# mode: (what observes, paced at Ts as a SIL agent is, the baseline it is compared with)
MODES = {
    "none": (None, False, "none"),
    "recording": ("recording", False, "none"),
    "none_b": (None, False, "none"),  # the noise of the unpaced ratios
    "paced_none": (None, True, "paced_none"),
    "paced_live": ("live", True, "paced_none"),
    "paced_none_b": (None, True, "paced_none"),  # the noise of the paced ratios
}


def _pct(x_s: np.ndarray) -> dict[str, float]:  # s -> us
    x = np.asarray(x_s) * 1e6
    return {"p50": round(float(np.percentile(x, 50)), 1),
            "p99": round(float(np.percentile(x, 99)), 1)}  # fmt: skip


def step_times(view: str | None, paced: bool, duration_s: float) -> dict[str, np.ndarray | int]:
    from mavformation.view.live import LiveView
    from mavformation.view.offline import RRD_NAME, OfflineView

    sc = load_scenario(ROOT / "tools/scenarios/paper_fig11.toml",
                       [f"duration_s={duration_s}", "controller.solver=daqp"])  # fmt: skip
    ends: list[float] = []  # each step's end, wall and the control thread's own CPU
    cpu_ends: list[float] = []
    starts: list[float] = []  # the next step's start (after the pacing sleep)
    cpu_starts: list[float] = []
    obs: list[float] = []
    obs_cpu: list[float] = []
    ts_s = sc.controller.ts_s
    t0 = [0.0]

    def progress(done: int, total: int) -> None:
        ends.append(time.perf_counter())
        cpu_ends.append(time.thread_time())  # not the writers' (other processes)
        if paced:  # real time, as a SIL agent's loop: the next step at the next tick
            if done == 1:
                t0[0] = ends[-1]
            time.sleep(max(0.0, t0[0] + done * ts_s - time.perf_counter()))
        starts.append(time.perf_counter())
        cpu_starts.append(time.thread_time())

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        observe = None
        feeds = []
        if view == "recording":
            observe = OfflineView(sc, out / RRD_NAME, recording_id="bench")
            feeds.append(observe.feed)
        elif view == "live":
            views = {
                v.vehicle_id: LiveView(sc, v.vehicle_id, rrd_path=out / f"agent_{v.vehicle_id}.rrd",
                                       recording_id="bench")
                for v in sc.vehicles
            }  # fmt: skip
            feeds += [v.feed for v in views.values()]

            def observe(reports, q_ned):  # type: ignore[no-untyped-def]
                for vid, r in reports.items():
                    views[vid](r)

        for f in feeds:  # a quiet start: the writers have imported rerun before the flight
            f.wait_ready()
        timed = None
        if observe is not None:
            inner = observe

            def timed(reports, q_ned):  # type: ignore[no-untyped-def]
                t0, c0 = time.perf_counter(), time.thread_time()
                inner(reports, q_ned)
                obs_cpu.append(time.thread_time() - c0)
                obs.append(time.perf_counter() - t0)

        run_scenario(sc, out, plots=False, record_timing=False, progress=progress,
                     observe=timed)  # fmt: skip
        dropped = sum(f.dropped for f in feeds)
        waits = sum(f.waits for f in feeds)
        for f in feeds:
            f.close()
            assert f.failed is None, f.failed
    wall = np.asarray(ends[1:]) - np.asarray(starts[:-1])
    cpu = np.asarray(cpu_ends[1:]) - np.asarray(cpu_starts[:-1])
    return {"wall": wall, "cpu": cpu, "observer": np.asarray(obs),
            "observer_cpu": np.asarray(obs_cpu), "dropped": dropped, "waits": waits}  # fmt: skip


def _ratio(a: np.ndarray, b: np.ndarray) -> float:
    return round(float(np.percentile(a, 99) / np.percentile(b, 99)), 3)


def bench_view(quick: bool, rounds: int | None = None) -> dict[str, object]:
    duration = 10.0 if quick else 16.0  # Fig 11's push acts from 8 to 14 s
    rounds = rounds or (2 if quick else 5)
    names = list(MODES)
    runs: dict[str, list[dict[str, np.ndarray | int]]] = {m: [] for m in names}
    load = [os.getloadavg()[0]]
    for r in range(rounds):
        for m in names[r % len(names) :] + names[: r % len(names)]:  # rotated order
            view, paced, _ = MODES[m]
            runs[m].append(step_times(view, paced, duration))
        load.append(os.getloadavg()[0])
    res: dict[str, object] = {
        "rounds": rounds, "steps_per_run": int(round(duration / 0.02)),
        "load_avg_1min": [round(min(load), 1), round(max(load), 1)],
    }  # fmt: skip
    keys = ("wall", "cpu", "observer", "observer_cpu")
    pooled = {m: {k: np.concatenate([x[k] for x in runs[m]]) for k in keys} for m in names}
    # The flight is deterministic (DAQP), so step k is the same work in every run: its least
    # time over the rounds is its cost with the machine's interference filtered out.
    least = {m: {k: np.min([x[k] for x in runs[m]], axis=0) for k in ("wall", "cpu")}
             for m in names}  # fmt: skip
    for m in names:
        row: dict[str, object] = {"wall": _pct(pooled[m]["wall"]), "cpu": _pct(pooled[m]["cpu"]),
                                  "cpu_least_of_rounds": _pct(least[m]["cpu"])}  # fmt: skip
        if pooled[m]["observer"].size:
            row["observer"] = _pct(pooled[m]["observer"])  # the control loop's own share
            row["observer_cpu"] = _pct(pooled[m]["observer_cpu"])
            row["dropped"] = sum(int(x["dropped"]) for x in runs[m])
            row["waited"] = sum(int(x["waits"]) for x in runs[m])
        res[m] = row
    for m in names:
        base = MODES[m][2]
        if m == base:
            continue
        for k in ("wall", "cpu"):
            per = [_ratio(a[k], b[k]) for a, b in zip(runs[m], runs[base], strict=True)]  # type: ignore[arg-type]
            res[f"{m}_{k}_p99_over_{base}"] = {
                "pooled": _ratio(pooled[m][k], pooled[base][k]),
                "least_of_rounds": _ratio(least[m][k], least[base][k]),
                "rounds_min": min(per), "rounds_max": max(per),
            }  # fmt: skip
        if MODES[m][0] is not None:  # the view's own CPU p99 as a share of the step's
            res[f"{m}_observer_cpu_p99_over_step_cpu_p99"] = round(
                float(np.percentile(pooled[m]["observer_cpu"], 99)
                      / np.percentile(pooled[base]["cpu"], 99)), 4)  # fmt: skip
    return res


BEGIN, END = "<!-- bench-view begin -->", "<!-- bench-view end -->"


def table(res: dict[str, object]) -> str:
    """The figures as docs/view.md shows them (between its bench-view markers)."""

    def r(key: str) -> str:
        x = res[key]  # type: ignore[index]
        return (f"{x['least_of_rounds']:.3f} | {x['pooled']:.3f} "  # type: ignore[index]
                f"({x['rounds_min']:.2f}..{x['rounds_max']:.2f})")  # type: ignore[index]  # fmt: skip

    lines = [
        "| mode | step CPU p99 / no view's, least of rounds | pooled (per round) "
        "| step wall p99 / no view's, least of rounds | pooled (per round) "
        "| the view's call in the loop, CPU p50 / p99 (us) | steps dropped, waited |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for m, what in (("recording", "offline recording (unpaced)"),
                    ("none_b", "no view again, unpaced (the noise)"),
                    ("paced_live", "3 agents' live views, paced at Ts"),
                    ("paced_none_b", "no view again, paced (the noise)")):  # fmt: skip
        row = res[m]
        base = MODES[m][2]
        assert isinstance(row, dict)
        obs = row.get("observer_cpu")
        call = "-" if obs is None else f"{obs['p50']:.0f} / {obs['p99']:.0f}"
        drops = "-" if obs is None else f"{row['dropped']}, {row['waited']}"
        lines.append(f"| {what} | {r(f'{m}_cpu_p99_over_{base}')} "
                     f"| {r(f'{m}_wall_p99_over_{base}')} | {call} | {drops} |")  # fmt: skip
    none, paced = res["none"], res["paced_none"]
    assert isinstance(none, dict) and isinstance(paced, dict)
    lines += [
        "",
        f"No view: step CPU p50 {none['cpu']['p50']:.0f} us, p99 {none['cpu']['p99']:.0f} us "
        f"unpaced, p50 {paced['cpu']['p50']:.0f} us, p99 {paced['cpu']['p99']:.0f} us paced. "
        f"{res['rounds']} rounds of {res['steps_per_run']} steps per mode; load average (1 min) "
        f"{res['load_avg_1min'][0]}..{res['load_avg_1min'][1]} on {os.cpu_count()} cores "  # type: ignore[index]
        f"(`tools/bench_view.py --doc docs/view.md`).",
    ]
    return "\n".join(lines)


def write_doc(path: Path, res: dict[str, object]) -> None:
    text = path.read_text()
    a, b = text.index(BEGIN) + len(BEGIN), text.index(END)
    path.write_text(text[:a] + "\n" + table(res) + "\n" + text[b:])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--rounds", type=int, default=None)
    ap.add_argument("--out", type=Path, help="also write the figures as JSON")
    ap.add_argument("--doc", type=Path, help="rewrite the table between the markers of this page")
    args = ap.parse_args()
    print("Fig 11 offline, one control step of 3 vehicles (us):")
    res = bench_view(args.quick, args.rounds)
    for k, v in res.items():
        print(f"  {k}: {v}")
    print(table(res))
    if args.out is not None:
        args.out.write_text(json.dumps(res, indent=2) + "\n")
    if args.doc is not None:
        write_doc(args.doc, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
