"""A stopped sweep's partial tables (`--table-only`) and tables written into a doc (`--doc`):
the counts say how many of the sweep's cases were flown; a doc without the sweep's markers is
refused before anything runs. Cases that fail at once (a refused --set value) keep it fast."""

from __future__ import annotations

from pathlib import Path

from mavformation.cli.main import main as cli_main

REPO = Path(__file__).resolve().parent.parent


def _spec(tmp_path: Path) -> Path:
    p = tmp_path / "g.toml"
    paper = REPO / "tools/scenarios/paper_fig8.toml"
    p.write_text(
        f'name = "g"\n[[grid]]\nscenario = "{paper}"\n'
        '[grid.set]\n"controller.eta" = [-1.0, -2.0, -3.0]\n'
    )
    return p


def test_partial_tables_say_how_many_cases_of_how_many(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    spec, out = _spec(tmp_path), tmp_path / "out"
    assert (
        cli_main(
            ["sweep", str(spec), "--out", str(out), "--workers", "0", "--limit", "2", "--no-plots"]
        )
        == 0
    )
    assert "# Sweep g: 2 of 3 cases (partial)" in (out / "table.md").read_text()
    doc = tmp_path / "doc.md"
    doc.write_text("intro\n<!-- sweep g -->\nold\n<!-- /sweep g -->\nafter\n")
    assert cli_main(["sweep", str(spec), "--out", str(out), "--table-only", "--doc", str(doc)]) == 0
    text = doc.read_text()
    assert text.startswith("intro\n<!-- sweep g -->\n") and text.endswith(
        "<!-- /sweep g -->\nafter\n"
    )
    assert "old" not in text and "2 of 3 cases (partial)" in text and "CPU per case" in text
    assert len((out / "results.jsonl").read_text().splitlines()) == 2  # --table-only flew nothing


def test_a_doc_without_the_markers_is_refused_before_anything_runs(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    spec, out = _spec(tmp_path), tmp_path / "out"
    doc = tmp_path / "doc.md"
    doc.write_text("no markers\n")
    assert (
        cli_main(["sweep", str(spec), "--out", str(out), "--workers", "0", "--doc", str(doc)]) == 2
    )
    assert "<!-- sweep g -->" in capsys.readouterr().err
    assert not out.exists()
