# Common tasks. `make demo` and `make test` work on a fresh machine: they create .venv,
# install the project (torch pinned to the CPU build) and run.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test lint format bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e ".[test]"
	touch $(STAMP)

install: $(STAMP)

# The main job: build the tiny dataset and a preview video of one scene.
demo: $(STAMP)
	$(BIN)/smoke-video build-dataset --preset tiny --out data/tiny --workers 2
	$(BIN)/smoke-video simulate --size 64 --frames 120 --seed 0 --out outputs/preview

test: $(STAMP)
	HF_HUB_OFFLINE=1 $(BIN)/python -m pytest -q
	$(BIN)/ruff check .

lint: $(STAMP)
	$(BIN)/ruff check .

format: $(STAMP)
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

# All benchmarks (about 10 minutes on 2 cores; the SD1.5-sized video step alone takes 2-4 min).
# Output goes into BENCHMARKS.md by hand, with the machine and date.
bench: $(STAMP)
	$(BIN)/python benchmarks/bench_sim.py
	$(BIN)/python benchmarks/bench_dataset.py --scenes 4 --workers 2
	$(BIN)/python benchmarks/bench_video.py --threads 1 --repeats 7
	$(BIN)/python benchmarks/bench_eval.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
