# The two quick-start commands: `make demo` (the paper reproduction) and `make test`.
# Both create or reuse the virtual environment in .venv and install the package into it.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.adaptive-ctrl-installed

.PHONY: demo test lint typecheck pytest bench clean-venv

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/adaptive-ctrl reproduce

test: lint typecheck pytest

lint: $(STAMP)
	$(BIN)/ruff check adaptive_ctrl tests benchmarks
	$(BIN)/ruff format --check adaptive_ctrl tests benchmarks

typecheck: $(STAMP)
	$(BIN)/mypy

pytest: $(STAMP)
	$(BIN)/adaptive-ctrl warmup
	$(BIN)/python -m pytest

bench: $(STAMP)
	for f in benchmarks/bench_*.py; do $(BIN)/python $$f || exit 1; done

clean-venv:
	rm -rf $(VENV)
