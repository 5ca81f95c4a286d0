# The two commands of the README: `make swarm` and `make test`. Each sets itself up.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup test lint swarm scenario bench bench-sil soak soak-test fault-sweep fuzz docs-tables browser-test view-screenshot clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check mavformation sim_vehicles mavlink_common tools tests
	$(BIN)/ruff format --check mavformation sim_vehicles mavlink_common tools tests
	$(BIN)/mypy mavformation sim_vehicles mavlink_common

# PARALLEL=1: two pytest-xdist workers, the real-time tests one at a time on one, the offline
# ones beside them at a lower priority (tests/conftest.py). Opt-in: not yet shown stable on a
# loaded 2-core machine (its real-time tests failed in both trial runs, at load 10-19).
test: lint
	$(BIN)/python -m pytest -q --durations=25 $(if $(PARALLEL),-n 2 --dist loadgroup) tests

# The main job: the paper's Fig 9(b) through the real SIL stack (MAVLink + Zenoh), in real time.
# A GCS (QGroundControl, MAVProxy) listening on UDP 14550 sees the three vehicles.
swarm: $(STAMP)
	$(BIN)/mavformation swarm tools/scenarios/paper_fig9b.toml --profile px4 --out runs/paper_fig9b_sil

scenario: $(STAMP)
	$(BIN)/mavformation scenario run $(FILE) --out $(OUT)

# Writes docs/bench.json, from which `make docs-tables` writes README's benchmark targets table.
# INSTR_BASE=DIR: also count the agent step's instructions of another tree (tools/bench_instr.py).
bench: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[bench]'
	$(BIN)/python tools/bench.py --out docs/bench.json $(if $(INSTR_BASE),--instr-base $(INSTR_BASE))

# SIL capacity (real processes, real time): missed control steps and latency per swarm size.
bench-sil: $(STAMP)
	$(BIN)/python tools/bench_sil.py --sizes 3 6 10 15 20 --seconds 12

# A 10-vehicle, 120 s real-time soak: missed steps and every process's memory over time.
soak: $(STAMP)
	$(BIN)/python tools/bench_sil.py --soak 120 --sizes 10 --out soak.json

# The same soak as a test with its bounds (opt-in: tests/integration/test_soak.py).
soak-test: $(STAMP)
	MAVFORMATION_SOAK=1 $(BIN)/python -m pytest -q tests/integration/test_soak.py

# The served web viewer in headless Chromium (opt-in: tests/view/test_browser.py; docs/view.md),
# and the Fig 11 replay screenshot of docs/figures. Both need Debian's chromium.
browser-test: $(STAMP)
	MAVFORMATION_BROWSER=1 $(BIN)/python -m pytest -q tests/view/test_browser.py

view-screenshot: $(STAMP)
	$(BIN)/python tools/view_screenshot.py

# Fig 10 in real time under issue 5's faults, over seeds, with each neighbour prediction.
fault-sweep: $(STAMP)
	$(BIN)/python tools/fault_sweep.py --seeds $(or $(SEEDS),1 2 3 4) --out fault_sweep.json

# A longer fuzzing run than the CI share in tests/fuzz (MINUTES=10 by default).
fuzz: $(STAMP)
	$(BIN)/python tools/fuzz.py --minutes $(or $(MINUTES),10)

# README's generated sections (paper table from reproducible offline runs, layout from the tree);
# tests/test_docs_tables.py checks that the committed ones are what this writes.
docs-tables: $(STAMP)
	$(BIN)/python tools/docs_tables.py

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
