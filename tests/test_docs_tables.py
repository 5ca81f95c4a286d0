"""README's generated sections equal what ``make docs-tables`` writes (tools/docs_tables.py).

The paper table comes from the same reproducible offline runs as tests/test_paper_figures.py
(the session's ``paper_runs``), the layout from the tree."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def test_paper_table_is_what_the_runs_give(paper_runs, docs_tables: ModuleType) -> None:  # type: ignore[no-untyped-def]
    committed = docs_tables.section(README.read_text(), "paper")
    assert committed == docs_tables.paper_table(paper_runs), "run `make docs-tables`"


def test_bench_table_is_the_committed_bench_json(docs_tables: ModuleType) -> None:
    committed = docs_tables.section(README.read_text(), "bench")
    assert committed == docs_tables.bench_table(), "run `make docs-tables`"


def test_layout_is_the_tree(docs_tables: ModuleType) -> None:
    committed = docs_tables.section(README.read_text(), "layout")
    assert committed == docs_tables.layout_table(), "run `make docs-tables`"


def test_sections_are_replaced_between_their_markers(docs_tables: ModuleType) -> None:
    text = "a\n<!-- docs-tables:x begin -->\nold\n<!-- docs-tables:x end -->\nb\n"
    new = docs_tables.replace_section(text, "x", "new\n")
    assert new == "a\n<!-- docs-tables:x begin -->\nnew\n<!-- docs-tables:x end -->\nb\n"
    assert docs_tables.section(new, "x") == "new\n"
    with pytest.raises(ValueError, match="docs-tables:y begin"):
        docs_tables.replace_section(text, "y", "")
