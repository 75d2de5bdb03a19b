# phenofuse — `make help` lists the targets.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.setup-stamp
DEMO_DIR ?= demo

.DEFAULT_GOAL := help

help: ## Show this help
	@grep -hE '^[a-z][a-zA-Z_-]+:.*## ' $(MAKEFILE_LIST) | \
	  awk 'BEGIN {FS = ":.*## "}; {printf "  make %-9s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP) ## Create .venv and install phenofuse with its dev extras (idempotent)

browser: ## Install Debian's headless Chromium + ChromeDriver (report tests) if missing
	@command -v chromium >/dev/null && command -v chromedriver >/dev/null || { \
	  echo "installing chromium and chromium-driver (Debian packages)"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	    chromium chromium-driver >/dev/null) || \
	  { echo "could not install chromium: install the Debian packages chromium and chromium-driver"; exit 1; }; }

demo: setup ## Make a small example campaign, run the pipeline on it, say where results are
	$(BIN)/python -m phenofuse.demo $(DEMO_DIR)

test: setup browser ## Run the whole test suite, slow tests included (10-20 min on 2 cores)
	$(BIN)/python -m pytest

test-fast: setup ## Run the tests not marked slow (< 2 min: no full-resolution render, no browser)
	$(BIN)/python -m pytest -m "not slow"

bench: setup ## Run the benchmarks (speed ratios measured in one run)
	@for b in benchmarks/*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

lint: setup ## Lint and check formatting with ruff
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

clean: ## Remove the virtual environment, caches and demo output
	rm -rf $(VENV) .venv-isatab $(DEMO_DIR) .pytest_cache .ruff_cache

.PHONY: help setup browser demo test test-fast bench lint clean
