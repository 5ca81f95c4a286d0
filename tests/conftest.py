"""Session fixtures shared by the top-level tests, and how ``make test PARALLEL=1`` splits the
suite over two pytest-xdist workers (``-n 2 --dist loadgroup``; opt-in, see the Makefile).

Every test that opens a socket, starts a process or runs on the wall clock is in one group,
``realtime``, so those tests run one at a time on one worker, first, as they do without xdist:
their port blocks (tests/support/ports.py) never meet and no two real-time flights share the
CPU. The offline tests (pure computation: ``OFFLINE`` below) run on the other worker, one group
per module so module and session fixtures run once (the paper runs are one group for the three
modules that share them), at a lower priority (``os.nice``) so that they take only the CPU the
real-time tests leave. A new test module is real-time until it is listed here.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parents[1]


def _docs_tables() -> ModuleType:
    name = "docs_tables"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, REPO / "tools" / "docs_tables.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


@pytest.fixture(scope="session")
def docs_tables() -> ModuleType:
    """tools/docs_tables.py (the generated README sections)."""
    return _docs_tables()


@pytest.fixture(scope="session")
def paper_runs(tmp_path_factory: pytest.TempPathFactory, docs_tables: ModuleType):  # type: ignore[no-untyped-def]
    """Scenario name -> its reproducible offline run directory, each scenario run once per
    session (the paper-figure tests and the README's generated table share them)."""
    return docs_tables.offline_runs(tmp_path_factory.mktemp("paper"))


# Test modules (or folders, ending in "/") that open no socket, start no long-lived process and
# assert nothing about wall-clock time; relative to tests/.
OFFLINE = (
    "core/", "mission/", "launch/test_plan.py", "identify/test_identify_fit.py",
    "adapters/test_wire.py", "shared/test_url.py", "fuzz/test_fuzz_scenario.py",
    "simulator/test_physics_", "simulator/test_spec.py",
    "real_autopilots/test_cases_logic.py",
    "test_config", "test_rooms.py", "test_large_formations.py", "test_faulty_medium.py",
    "test_sweep.py", "test_plot_worker.py", "test_cli_bench.py",
)  # fmt: skip
PAPER_RUNS = ("test_paper_figures.py", "test_docs_tables.py", "test_telemetry_digests.py")
REALTIME = "realtime"
OFFLINE_NICE = 10


def xdist_group_of(rel_path: str) -> str:
    """The xdist group of the test module at ``rel_path`` (relative to tests/)."""
    if rel_path in PAPER_RUNS:
        return "paper_runs"
    if any(rel_path.startswith(p) for p in OFFLINE):
        return rel_path
    return REALTIME


@pytest.hookimpl(tryfirst=True)  # before xdist appends the group to the node ids
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    tests_dir = Path(__file__).resolve().parent
    groups = {}
    for item in items:
        rel = Path(item.path).resolve().relative_to(tests_dir).as_posix()
        groups[item.nodeid] = xdist_group_of(rel)
        item.add_marker(pytest.mark.xdist_group(groups[item.nodeid]))
    # the real-time group first: the worker that takes it runs it before anything else
    items.sort(key=lambda it: groups[it.nodeid] != REALTIME)


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    """Under xdist, a worker lowers its priority at its first offline test (it runs no real-time
    test after it: the real-time group runs first, on one worker)."""
    if os.environ.get("PYTEST_XDIST_WORKER") is None or _NICED:
        return
    if any(m.args and m.args[0] == REALTIME for m in item.iter_markers("xdist_group")):
        return
    os.nice(OFFLINE_NICE)
    _NICED.append(True)


_NICED: list[bool] = []
