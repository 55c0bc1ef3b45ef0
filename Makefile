# Quick start: `make score` (score the baselines, print the leaderboard) and `make test`.
# Each target builds .venv from this repository's own files on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
EXTRAS ?= rl,render,test,zoo,tune,ray,report,data,clients,spatial

.PHONY: score test lint reproduce bench mutate clean-venv

$(BIN)/.installed: pyproject.toml constraints.txt
	@echo "building $(VENV) from pyproject.toml and constraints.txt (once: a few minutes)"
	@start=$$(date +%s) && \
	$(PYTHON) -m venv $(VENV) && \
	$(BIN)/python -m pip install --quiet --upgrade pip && \
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[$(EXTRAS)]" && \
	touch $@ && \
	echo "built $(VENV) in $$(( $$(date +%s) - start )) s"

score: $(BIN)/.installed  ## score every baseline on the suite, print the leaderboard
	$(BIN)/ffarm score $(ARGS)

test: $(BIN)/.installed lint  ## make lint, then the whole test suite
	$(BIN)/python -m pytest -n 2 --dist loadgroup $(ARGS)

lint: $(BIN)/.installed  ## ruff's linter and formatter check, mypy on src/, the import layers (config: pyproject.toml)
	$(BIN)/ruff check src tests scripts examples
	$(BIN)/ruff format --check src tests scripts examples
	$(BIN)/mypy src/ffarm
	$(BIN)/lint-imports

reproduce: $(BIN)/.installed  ## the paper's Section 5: figures and report
	$(BIN)/ffarm reproduce $(ARGS)

bench: $(BIN)/.installed  ## speed against Pendulum, Reacher (MuJoCo) and CartPole
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[$(EXTRAS),bench]"
	$(BIN)/ffarm bench $(ARGS)

mutate: $(BIN)/.installed  ## term-level mutation run of the DSC's (4)-(9), (12)-(13) and the plant's (1), (3); about 3-7 min
	$(BIN)/python scripts/mutate.py --jobs 2 $(ARGS)

clean-venv:
	rm -rf $(VENV)
