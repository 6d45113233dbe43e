# Two entry points for a fresh machine: `make demo` and `make test`.
# Both create (or update) the local virtual environment in .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench lint venv clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	# MAVProxy, a stock client the SITL is tested against (tests/test_stock_clients.py),
	# without its GUI dependencies (pyproject.toml says why).
	$(BIN)/pip install --quiet --no-deps 'MAVProxy>=1.8.70'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/albatross mission --strategy informed --out runs/demo

# lint-imports holds the package boundaries of pyproject's [tool.importlinter] (companion and
# groundstation never import sitl, no import cycles); it exits non-zero on a broken contract.
# No cache: the check takes under a second, and a cache folder would litter the tree.
# The slowest tests are listed at the end of every run: the suite must stay well inside
# 20 minutes on 2 cores, and the list says where its time goes.
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports --no-cache
	$(BIN)/python -m pytest --durations=25

bench: $(STAMP)
	@for b in bench/*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports --no-cache

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
