# The two quick-start commands: `make demo` (the paper reproduction) and `make test`.
# Both create or reuse the virtual environment in .venv and install the package into it: `demo`
# with its core dependencies and the viewer (for the HTML replays) only, `test` with the dev
# tools and the documentation's. `make docs` builds the documentation site into site/ (open
# site/index.html), warnings as errors; `make test` ends with it, so a docs warning fails it.
# They install with uv (put into the environment by pip first, much faster than pip at
# resolving and unpacking), or with pip where uv cannot be installed.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
DEMO := $(VENV)/.adaptive-ctrl-demo
DEV := $(VENV)/.adaptive-ctrl-dev
DOCS := $(VENV)/.adaptive-ctrl-docs
# $(call install,SPEC): pip install SPEC, by uv when the environment has it.
install = if $(BIN)/python -m uv --version >/dev/null 2>&1; then \
	$(BIN)/python -m uv pip install --quiet --python $(BIN)/python $(1); \
	else $(BIN)/python -m pip install --quiet $(1); fi

.PHONY: demo test lint typecheck pytest docs bench clean-venv

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet uv || echo "uv not installed: installing with pip"

$(DEMO): pyproject.toml | $(BIN)/python
	$(call install,-e ".[viewer]")
	touch $(DEMO)

$(DEV): pyproject.toml | $(BIN)/python
	$(call install,-e ".[dev]")
	touch $(DEV) $(DEMO)

$(DOCS): pyproject.toml | $(BIN)/python
	$(call install,-e ".[docs]")
	touch $(DOCS)

demo: $(DEMO)
	$(BIN)/adaptive-ctrl reproduce

test: lint typecheck pytest docs

lint: $(DEV)
	$(BIN)/ruff check adaptive_ctrl tests benchmarks docs/hooks
	$(BIN)/ruff format --check adaptive_ctrl tests benchmarks docs/hooks

typecheck: $(DEV)
	$(BIN)/mypy

pytest: $(DEV)
	$(BIN)/adaptive-ctrl warmup
	$(BIN)/python -m pytest

# The site, from mkdocs.yml and docs/: warnings are errors.
docs: $(DOCS)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

bench: $(DEV)
	for f in benchmarks/bench_*.py; do $(BIN)/python $$f || exit 1; done

clean-venv:
	rm -rf $(VENV)
