"""``mavformation sweep SPEC --out DIR``: fly every case of a sweep, on every core through
Dask's LocalCluster (``dask.distributed``), or on an existing Dask cluster (``--scheduler``);
resume where a stopped sweep left off; write the tables and plots (docs/sweeps.md).

DIR holds ``results.jsonl`` (one record per case, appended as cases finish: the resume point),
``table.md`` (what the flights determine: the same wherever they ran), ``timing.md``,
``sweep.png`` and ``spec.toml`` (the spec as given).
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import shutil
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from mavformation.sweep.cases import Case, FlyOptions, fly_case, sweep_cases
from mavformation.sweep.spec import SweepSpec, load_sweep_spec
from mavformation.sweep.table import plot_records, read_records, render_tables

TWO_L_M = 0.6  # the generator's protection radius l = 0.3 m, both ways


# The local cluster's own CPU, which its workers would otherwise spend beside every flight: no
# statistical profiler (a stack sample of the flight every 10 ms) and the resource monitors at
# 5 s instead of 0.5 s (nothing here reads them: no dashboard). A flight's numbers do not depend
# on it.
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.admin.system-monitor.disk": False,
    "distributed.worker.memory.monitor-interval": "5s",
}


class SweepError(RuntimeError):
    """A sweep that cannot start (its message says why)."""


@contextmanager
def dask_client(scheduler: str | None, workers: int) -> Iterator[Any]:
    """A client of the given scheduler, or of a LocalCluster of ``workers`` processes on
    127.0.0.1 (no dashboard); closed on the way out."""
    try:
        dist: Any = importlib.import_module("distributed")  # untyped: used through Any
    except ImportError:
        raise SweepError(
            "the sweep needs dask.distributed: pip install 'dask[distributed]'"
        ) from None
    if scheduler is not None:
        try:
            client = dist.Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise SweepError(
                f"--scheduler {scheduler}: cannot reach the Dask scheduler: {exc}"
            ) from None
        try:
            yield client
        finally:
            client.close()
        return
    dask_config: Any = importlib.import_module("dask").config
    with dask_config.set(LOCAL_CLUSTER_CONFIG):  # the workers get it from their nannies
        cluster = dist.LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address=None, silence_logs=40,
        )  # fmt: skip
        client = dist.Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


def _progress(name: str, total: int) -> Callable[[int, int], None]:
    t0 = time.monotonic()
    tty = sys.stderr.isatty()

    def show(done: int, errors: int) -> None:
        el = time.monotonic() - t0
        eta = el / max(done, 1) * (total - done)
        line = f"sweep {name}: {done}/{total} done, {errors} errors, {el:.0f} s, ETA {eta:.0f} s"
        sys.stderr.write(("\r" + line) if tty else (line + "\n"))
        if tty and done == total:
            sys.stderr.write("\n")
        sys.stderr.flush()

    return show


def run_sweep(
    spec: SweepSpec,
    out: Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    keep_runs: bool = False,
    limit: int | None = None,
    plots: bool = True,
    fly: bool = True,
) -> list[dict[str, Any]]:
    """Fly what ``out/results.jsonl`` does not hold yet (nothing with ``fly`` False: the tables
    of what it holds); returns every record of the sweep."""
    cases = sweep_cases(spec)
    total = len(cases)
    if limit is not None:
        cases = cases[:limit]
    results = out / "results.jsonl"
    done = {r["case"] for r in read_records(results)}
    todo = [c for c in cases if c.case_id not in done] if fly else []
    opts = FlyOptions(
        spec.random, spec.recovery_window_s, spec.recovery_tol_m,
        str(out / "runs") if keep_runs else None, spec.faults, spec.crossings,
    )  # fmt: skip
    if not fly:
        cases = [c for c in cases if c.case_id in done]
    show = _progress(spec.name, len(cases))
    n_done, n_err = len(cases) - len(todo), 0
    n_workers = workers if workers is not None else (os.cpu_count() or 1)
    local = n_workers == 0 and scheduler is None  # in this process (tests, debugging)
    with contextlib.ExitStack() as stack:
        # The cluster first: an unreachable scheduler is refused before anything is written.
        client = (
            None if local or not todo else stack.enter_context(dask_client(scheduler, n_workers))
        )
        out.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(spec.source, out / "spec.toml")
        with results.open("a") as fh:

            def record(r: dict[str, Any]) -> None:
                nonlocal n_done, n_err
                fh.write(json.dumps(r, sort_keys=True) + "\n")
                fh.flush()
                n_done += 1
                n_err += r["error"] is not None
                show(n_done, n_err)

            if client is None:
                for c in todo:
                    record(fly_case(c, opts))
            else:
                _on_dask(client, todo, opts, record)
    wanted = {c.case_id: i for i, c in enumerate(cases)}
    records = sorted(
        (r for r in read_records(results) if r["case"] in wanted), key=lambda r: wanted[r["case"]]
    )
    recovery = (
        f"every vehicle within {spec.recovery_tol_m:g} m of its slot from "
        f"{spec.recovery_window_s:g} s after the last push on"
    )
    table, timing = render_tables(
        spec.name, records, spec.rule_tol_m, recovery, TWO_L_M, spec.recovery_tol_m, total
    )
    (out / "table.md").write_text(table)
    (out / "timing.md").write_text(timing)
    if plots and records:
        plot_records(records, out, spec.rule_tol_m)
    return records


def _markers(name: str) -> tuple[str, str]:
    return f"<!-- sweep {name} -->", f"<!-- /sweep {name} -->"


def check_doc(path: Path, name: str) -> None:
    """SweepError unless ``path`` holds the sweep's markers, in order."""
    begin, end = _markers(name)
    try:
        text = path.read_text()
    except OSError as exc:
        raise SweepError(f"--doc {path}: cannot read it: {exc}") from None
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < i:
        raise SweepError(f"--doc {path}: needs the lines {begin!r} and then {end!r}")


def write_doc(path: Path, name: str, table: str, timing: str) -> None:
    """The sweep's tables between its markers in ``path`` (everything else kept)."""
    check_doc(path, name)
    begin, end = _markers(name)
    text = path.read_text()
    i, j = text.find(begin) + len(begin), text.find(end)
    path.write_text(text[:i] + "\n\n" + table + "\n" + timing + "\n" + text[j:])


def _on_dask(
    client: Any, todo: list[Case], opts: FlyOptions, record: Callable[[dict[str, Any]], None]
) -> None:
    futures = client.map(fly_case, todo, opts=opts, pure=False)
    for fut in importlib.import_module("distributed").as_completed(futures):
        record(fut.result())


def main(args: Any) -> int:
    """The CLI's ``sweep`` subcommand (arguments from mavformation/cli/main.py)."""
    try:
        spec = load_sweep_spec(args.spec)
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 2
    if args.workers is not None and args.workers < 0:
        print("error: --workers: must be >= 0 (0: fly in this process)", file=sys.stderr)
        return 2
    if args.scheduler is not None and not args.scheduler.startswith(("tcp://", "tls://")):
        print(f"error: --scheduler {args.scheduler}: must be tcp://HOST:PORT", file=sys.stderr)
        return 2
    doc = None if args.doc is None else Path(args.doc)
    try:
        if doc is not None:
            check_doc(doc, spec.name)
        records = run_sweep(
            spec, Path(args.out), scheduler=args.scheduler, workers=args.workers,
            keep_runs=args.keep_runs, limit=args.limit, plots=not args.no_plots,
            fly=not args.table_only,
        )  # fmt: skip
    except SweepError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    table = (Path(args.out) / "table.md").read_text()
    if doc is not None:
        write_doc(doc, spec.name, table, (Path(args.out) / "timing.md").read_text())
    print(table)
    errors = sum(r["error"] is not None for r in records)
    print(f"{len(records)} cases, {errors} errors: {args.out}/table.md")
    return 0
