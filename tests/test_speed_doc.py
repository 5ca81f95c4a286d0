"""docs/speed.md's generated figures are those of the committed docs/bench.json (written by
``make docs-tables``, tools/docs_tables.py), as README's benchmark table is."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

SPEED_MD = Path(__file__).resolve().parent.parent / "docs" / "speed.md"


def test_speed_figures_are_the_committed_bench_json(docs_tables: ModuleType) -> None:
    committed = docs_tables.section(SPEED_MD.read_text(), "speed")
    assert committed == docs_tables.speed_table(), "run `make docs-tables`"
