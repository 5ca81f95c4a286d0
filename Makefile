# The two commands of the README: `make swarm` and `make test`. Each sets itself up.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup test lint swarm scenario bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check mavformation sim_vehicles tools tests
	$(BIN)/ruff format --check mavformation sim_vehicles tools tests
	$(BIN)/mypy mavformation sim_vehicles

test: lint
	$(BIN)/python -m pytest -q tests

# Until the SIL swarm lands, the main job is the offline reproduction of the paper's Fig 9(b).
swarm: $(STAMP)
	$(BIN)/mavformation scenario run tools/scenarios/paper_fig9b.toml --out runs/paper_fig9b

scenario: $(STAMP)
	$(BIN)/mavformation scenario run $(FILE) --out $(OUT)

bench: $(STAMP)
	$(BIN)/python tools/bench.py

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
