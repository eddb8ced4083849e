# Two-command set-up: `make test` builds .venv on first use (or when pyproject.toml
# is newer than the last install) and runs lint, types and the test suite.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test lint fuzz bench demo demo-corners demo-mavlink docs-picture clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy realm_swarm agents sim_server

test: lint
	$(BIN)/pytest

# Nightly-size fuzzing: every fuzz test at 10,000 examples (tests/fuzz.py); about an hour on 2 cores.
fuzz: $(STAMP)
	HYPOTHESIS_PROFILE=nightly $(BIN)/pytest -p no:cacheprovider --timeout 0 -k fuzz \
		tests/unit/test_fuzz_decoders.py tests/unit/test_fuzz_agent_inputs.py tests/unit/test_messages.py \
		tests/unit/test_robot_messages.py

bench: $(STAMP)
	$(BIN)/realm bench

# Exploration of the built-in office: sim + 4 robot processes, lockstep, headless (about 3 min).
demo: $(STAMP)
	$(BIN)/realm demo explore

# The paper's navigation demo on the built-in office: robot 0 round 5 goals, the others keep LoS.
demo-corners: $(STAMP)
	$(BIN)/realm demo corners

# The README's picture: the corners demo's map, trajectories and connectivity graph (runs it if needed).
docs-picture: $(STAMP)
	test -f runs/demo-corners/metrics.jsonl || $(MAKE) demo-corners
	$(BIN)/realm plot runs/demo-corners --picture docs/demo-map.png
# The same demo with every robot flying a simulated MAVLink vehicle (UDP 14560..14563).
demo-mavlink: $(STAMP)
	$(BIN)/realm launch configs/demo.toml --lockstep --mavlink 14560 --out runs/demo-mavlink

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
