# Common tasks. `make demo` and `make test` work on a fresh machine: they create .venv,
# install the project (torch pinned to the CPU build) and run. `make test` also needs chromium for the
# studio's browser tests: as root it installs Debian's package; otherwise it stops and says so.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo train reproduce test chromium lint format bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e ".[test]"
	# an editable install leaves our own modules uncompiled; compiled once here, a command's start-up skips it
	$(BIN)/python -m compileall -q cli eval pipelines sim studio train smoke_video
	# the simulator's numba kernels, compiled once into their disk cache (a first generate would take 30 s more)
	$(BIN)/python -m smoke_video.sim.compile_kernels
	touch $(STAMP)

install: $(STAMP)

# The main job: a bundled example sketch + prompt -> a smoke video with the shipped trained pipeline,
# plus a contact sheet (sketch | psi image | first frame | frames).
demo: $(STAMP)
	$(BIN)/smoke-video generate --example swirl --contact-sheet --out outputs/demo/swirl
	$(BIN)/smoke-video generate --example plume --contact-sheet --out outputs/demo/plume

# The CPU training recipe (resumable): 1.5 h in one run on a fast 2-core VM, about 4 h on a slower one; the shipped
# pipeline is one run of it (BENCHMARKS.md "The shipped model from one recipe run").
train: $(STAMP)
	$(BIN)/smoke-video train --recipe cpu --data data/cpu --out runs/cpu

# Tables 7.1 / 7.2 on our data from the recipe's run (trains what is missing first).
reproduce: $(STAMP)
	$(BIN)/smoke-video reproduce --data data/cpu --runs runs/cpu --out outputs/reproduce

# The browser tests drive this chromium (Playwright cannot download its own browser here).
CHROMIUM ?= $(or $(SMOKE_VIDEO_CHROMIUM),/usr/bin/chromium)
CHROMIUM_MISSING = make test: the studio's browser tests need chromium at $(CHROMIUM): \
	run 'sudo apt-get install -y chromium' (or set SMOKE_VIDEO_CHROMIUM to a chromium binary) and rerun
PYTEST_ARGS ?=

chromium:
ifeq ($(wildcard $(CHROMIUM)),)
	$(if $(and $(filter 0,$(shell id -u)),$(filter /usr/bin/chromium,$(CHROMIUM))),,$(error $(CHROMIUM_MISSING)))
	DEBIAN_FRONTEND=noninteractive apt-get update -qq
	DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium > /dev/null
endif

# pytest exits 5 when it collects no tests, and make stops on it: an empty run is a failure, not a pass.
test: chromium $(STAMP)
	HF_HUB_OFFLINE=1 SMOKE_VIDEO_CHROMIUM=$(CHROMIUM) $(BIN)/python -m pytest -q $(PYTEST_ARGS)
	$(BIN)/ruff check .

lint: $(STAMP)
	$(BIN)/ruff check .

format: $(STAMP)
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

# All benchmarks (about 15 minutes on 2 cores; the SD1.5-sized video step alone takes 2-4 min).
# Output goes into BENCHMARKS.md by hand, with the machine and date.
bench: $(STAMP)
	$(BIN)/python benchmarks/bench_sim.py
	$(BIN)/python benchmarks/bench_dataset.py --scenes 4 --workers 2
	$(BIN)/python benchmarks/bench_video.py --threads 1 --repeats 7
	$(BIN)/python benchmarks/bench_eval.py
	$(BIN)/python benchmarks/bench_train.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
