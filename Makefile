# Set-up on a fresh machine is part of every target: .venv is created and the project installed on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench report lint clean

$(STAMP): pyproject.toml
	test -d $(VENV) || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# CPU build of torch first (it lies on this disk); a looser request would pull a multi-GB CUDA build.
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/vvenv demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q --durations=15

bench: $(STAMP)
	$(BIN)/python bench/run.py

# The published figures (docs/report.md names the commit): records ~960 tests (about 30 min on 2 cores), then
# trains, evaluates, runs the ablations and the online loop (about 20 min); recordings in report_work/ are
# reused when it runs again.
report: $(STAMP)
	$(BIN)/python -m train.report --work report_work --docs docs

lint: $(STAMP)
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

clean:
	rm -rf $(VENV) bench/out .pytest_cache
