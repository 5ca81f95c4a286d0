"""Session fixtures shared by the top-level tests."""

from __future__ import annotations

import importlib.util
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
