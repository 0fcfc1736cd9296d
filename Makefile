# vcskill: `make demo` (set-up + main job), `make test` (set-up + tests), `make bench`.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed

.PHONY: setup demo test bench lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q -c constraints.txt -e '.[dev,ray]'
	touch $(STAMP)

# a fresh run each time: `vcskill train` never overwrites a run folder
demo: $(STAMP)
	rm -rf runs/demo
	$(VENV)/bin/vcskill train --method mge --episodes 110 --seed 0 --out runs/demo
	@echo "deterministic success inside the training range (±3°), both signs of tilt:"
	$(VENV)/bin/vcskill evaluate runs/demo --angles 0:3 --trials 5

test: $(STAMP)
	$(PY) -m pytest

bench: $(STAMP)
	$(PY) benchmarks/run_all.py

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks

clean:
	rm -rf $(VENV) runs build *.egg-info
