# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
# Any python3 that satisfies requires-python (>= 3.11); override with `make PYTHON=python3.12 ...`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

# The development tools and every package the suite runs with are pinned in $(LOCK) (constraints, so the
# library's own dependencies stay ranges for its users); `make lock` refreshes it from the newest releases.
LOCK := requirements-lock.txt

.PHONY: demo test bench lock clean

$(BIN)/python:
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "pkmcal needs Python >= 3.11, $(PYTHON) is " + sys.version.split()[0] + ": run make PYTHON=python3.11 (or newer)")'
	$(PYTHON) -m venv $(VENV)

$(VENV)/.installed: $(BIN)/python pyproject.toml $(LOCK)
	$(BIN)/python -m pip install -c $(LOCK) -e .
	touch $@

$(VENV)/.installed-test: $(BIN)/python pyproject.toml $(LOCK)
	$(BIN)/python -m pip install -c $(LOCK) -e '.[test]'
	touch $@

demo: $(VENV)/.installed
	$(BIN)/pkmcal reproduce planar --out out/planar
	$(BIN)/pkmcal reproduce delta --out out/delta
	$(BIN)/pkmcal reproduce hexa --out out/hexa
	$(BIN)/pkmcal reproduce linear-delta --out out/linear-delta
	$(BIN)/pkmcal reproduce printer --out out/printer

test: $(VENV)/.installed-test
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/python -m pytest -m "not benchmark" -n 2 --dist loadfile

bench: $(VENV)/.installed-test
	bench/run

# A fresh virtual environment with the newest releases that pyproject.toml allows, frozen into $(LOCK);
# then run `make clean test` to check that the suite passes with them before committing the new lock.
lock:
	rm -rf .venv-lock
	$(PYTHON) -m venv .venv-lock
	.venv-lock/bin/python -m pip install --no-cache-dir -e '.[test]'
	{ sed -n '1,2p' $(LOCK); .venv-lock/bin/python -m pip freeze --exclude-editable; } > $(LOCK).new
	mv $(LOCK).new $(LOCK)
	rm -rf .venv-lock

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
