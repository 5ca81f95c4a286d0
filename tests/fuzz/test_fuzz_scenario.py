"""Target 4: the scenario loader. Generated and mutated TOML (the shipped scenario files mutated
at the byte/text level, and at the parsed-dict level then written back as TOML) gives either a
Scenario or a ConfigError naming the source, never another exception; and
``mavformation scenario run BAD.toml`` exits 2 with a one-line message.
Not a repeat of tests/test_config.py's line edits of one base file: here bytes are flipped,
files spliced, and any value anywhere in the tree is replaced, deleted, retyped or wrapped."""

from __future__ import annotations

import copy
import datetime as dt
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavformation.scenario.load import ConfigError, Scenario, load_scenario, loads_scenario

from . import F64, MIN_CI_INPUTS, Tally, budget_s, fuzz_settings, mutate_bytes, run_rounds, to_toml
from .conftest import REPO

SRC = "fuzz.toml"
# The corpus: the shipped scenario files. A CI round (no budget) leaves out the generated
# formations over 64 kB (grid_250, grid_1000: tools/make_formation.py's output, the keys of
# grid_100 with more slots): the loader takes ~4 ms per vehicle, so a draw of grid_1000 costs
# what ~400 draws of a paper file cost, for no key or rule the smaller grids lack (ids above 254:
# the value mutations 256, 2**63 - 1, 10**40). A budgeted run (`make fuzz`) fuzzes every file.
ALL_FILES = sorted((REPO / "tools" / "scenarios").glob("*.toml"))
CI_MAX_BYTES = 64_000
FILES = [f for f in ALL_FILES if budget_s() > 0 or f.stat().st_size < CI_MAX_BYTES]
TEXTS = [f.read_bytes() for f in FILES]
DOCS = [tomllib.loads(t.decode()) for t in TEXTS]
BATCH = 10

SCALARS = st.one_of(
    F64,
    st.sampled_from([0, -1, 1, 2, 254, 255, 256, 2**63 - 1, -(2**63), 10**40, True, False]),
    st.text(max_size=12),
    st.sampled_from(["air", "ground", "step", "ramp", "gust", "quad_x", ""]),
    st.just(dt.datetime(1979, 5, 27, 7, 32, tzinfo=dt.UTC)),
    st.just(dt.date(1979, 5, 27)),
    st.just(dt.time(7, 32)),
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=6,
)


def check(text: str, source: str = SRC) -> None:
    try:
        s = loads_scenario(text, source)
    except ConfigError as err:
        # err.key may be empty: see test_empty_toml_key_is_named_in_the_message (a finding)
        assert str(err).startswith(f"{source}: ") and err.rule, str(err)
    else:
        assert isinstance(s, Scenario)


@st.composite
def text_mutation(draw: st.DrawFn) -> str:
    data = draw(st.sampled_from(TEXTS))
    for _ in range(draw(st.integers(1, 4))):
        data = mutate_bytes(draw, data, TEXTS)
    return data.decode("utf-8", errors=draw(st.sampled_from(["replace", "ignore"])))


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix]
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*prefix, i))
    return out


@st.composite
def dict_mutation(draw: st.DrawFn) -> str:
    doc = copy.deepcopy(draw(st.sampled_from(DOCS)))
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)[1:]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = doc
        for p in path[:-1]:
            parent = parent[p]
        last = path[-1]
        op = draw(st.sampled_from(["replace", "replace", "delete", "add", "wrap", "dup",
                                   "scale"]))  # fmt: skip
        if op == "replace":
            parent[last] = draw(VALUES)
        elif op == "delete":
            del parent[last]
        elif op == "add" and isinstance(parent, dict):
            parent[draw(st.sampled_from(["x", "vehicle_id", "params", "kind", "d_m", ""]))] = draw(
                VALUES
            )
        elif op == "wrap":
            parent[last] = [parent[last]]
        elif op == "dup" and isinstance(parent, list):
            parent.append(copy.deepcopy(parent[last]))
        elif op == "scale":
            v = parent[last]
            if isinstance(v, int | float) and not isinstance(v, bool):
                parent[last] = v * draw(st.sampled_from([-1, 0, 1e-9, 1e9, 1e308]))
    return to_toml(doc)


def test_loader_gives_a_scenario_or_a_config_error() -> None:
    tally = Tally()

    @fuzz_settings(110)
    @given(st.lists(st.one_of(text_mutation(), dict_mutation()), min_size=BATCH, max_size=BATCH))
    def one_round(batch: list[str]) -> None:
        for text in batch:
            check(text)
        tally.add(len(batch))

    run_rounds(one_round)
    print(f"\nscenario fuzz: {tally.n} documents")
    if budget_s() == 0:
        assert tally.n >= MIN_CI_INPUTS


def test_empty_toml_key_is_named_in_the_message() -> None:
    with pytest.raises(ConfigError) as info:
        loads_scenario('"" = 1\n' + TEXTS[0].decode(), SRC)
    assert info.value.key, str(info.value)


def test_load_scenario_on_undecodable_bytes(tmp_path: Path) -> None:
    """The file path: invalid UTF-8 and binary junk are ConfigErrors too."""
    for i, data in enumerate([b"\xff\xfe\x00", TEXTS[0][:50] + b"\xc3\x28", b"\x00" * 10]):
        p = tmp_path / f"bad{i}.toml"
        p.write_bytes(data)
        with pytest.raises(ConfigError, match=str(p)):
            load_scenario(p)


BAD_FILES = {
    "not_toml": "name = [\n",
    "nan": TEXTS[0].decode().replace("duration_s = ", "duration_s = nan #", 1),
    "type": 'name = "x"\nvehicles = 3\n',
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_cli_exits_2_with_one_line(case: str, tmp_path: Path) -> None:
    bad = tmp_path / f"{case}.toml"
    bad.write_text(BAD_FILES[case])
    proc = subprocess.run(
        [sys.executable, "-m", "mavformation.cli", "scenario", "run", str(bad), "--out",
         str(tmp_path / "out"), "--quiet"],
        cwd=REPO, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {bad}: "), proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "out").exists()
