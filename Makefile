# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# The CPU wheel of torch lies on disk; an unpinned torch would pull a multi-GB CUDA build.
TORCH_PIN := torch==2.13.0
STAMP := $(VENV)/.installed

.PHONY: install test demo lint clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install -q $(TORCH_PIN)
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# Two test processes, one thread each: the suite is mostly single-threaded work, so this uses both
# cores of a 2-core machine without the two processes' thread pools competing.
test: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	OMP_NUM_THREADS=1 $(BIN)/python -m pytest -q -n 2

# Each example with the defaults: the shipped weights (weights/secad-f360.pt), fine-tuned where the
# refined proposal needs it.
demo: $(STAMP)
	@made=0; for mesh in examples/*.ply; do \
	  name=$$(basename $$mesh .ply); \
	  $(BIN)/secad reconstruct $$mesh -o out/$$name && made=$$((made + 1)); \
	done; \
	echo "$$made of $$(ls examples/*.ply | wc -l) parts reconstructed; outputs in out/<name>/" \
	  "(model.step, program.py, sketches/, report.html)"; test $$made -gt 0

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks

clean:
	rm -rf out build *.egg-info src/*.egg-info
