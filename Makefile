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
	OMP_NUM_THREADS=1 $(BIN)/python -m pytest -q -n 2 --dist worksteal

# Every example with the defaults (the shipped weights, src/secad/weights/secad-f360.pt, fine-tuned where the
# refined proposal needs it; the picture through the shipped image encoder, secad-f360-image.pt), as one batch
# on two workers: the two cores reconstruct two parts at once.
# out/ is the demo's own folder, made afresh (a batch would resume from the folders already there).
demo: $(STAMP)
	rm -rf out
	$(BIN)/secad reconstruct examples/*.ply examples/*.png -o out --workers 2
	@echo "outputs in out/<name>/ (model.step, program.py, sketches/, report.html); out/summary.csv lists them"

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks

clean:
	rm -rf out build *.egg-info src/*.egg-info
