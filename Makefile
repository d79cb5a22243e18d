# Two entry points on a fresh machine:  make demo  (the main job)  and  make test.
# Both create .venv the first time and install exactly the versions in requirements.lock
# (every dependency, the test and lint tools included), then crankpress itself, editable.
#   make lock         re-resolve requirements.lock from the ranges in pyproject.toml
#   make test-latest  the suite against the newest versions the ranges allow (.venv-latest)
#   make lint         ruff (lint and import order), then mypy on the installed package's sources
#   make fuzz         the fuzz tests with 1000 mutated files per input kind
#   make figures      the pictures of docs/img/ with crankpress plot (docs/make_figures.sh)
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
LATEST := .venv-latest
UV_VERSION := 0.13.15

.PHONY: demo test test-fast lint bench fuzz lock test-latest clean-venv

# `make` installs ($(INSTALLED)), then writes the bytecode of crankpress's sources (an editable install
# has none, and a read-only checkout could not write it later) and compiles every numba kernel ahead
# (crankpress warm), so that the first run of a command takes as long as the second ($(STAMP)).
# numba keys a cached kernel to its source file's time stamp: after an update that changes a kernel's
# module, `make` (or a target below) runs warm again, without reinstalling.
INSTALLED := $(VENV)/.pip-stamp
KERNEL_SOURCES := $(wildcard acquire/*.py acquire/*/*.py process/*.py model/*.py)
# a checkout installed by an older Makefile has $(STAMP) but no $(INSTALLED): its $(STAMP)'s time stands for it
ifneq ($(wildcard $(STAMP)),)
ifeq ($(wildcard $(INSTALLED)),)
$(shell touch -r $(STAMP) $(INSTALLED))
endif
endif

$(STAMP): $(INSTALLED) $(KERNEL_SOURCES)
	$(BIN)/python -m compileall -q core acquire process model viz
	$(BIN)/crankpress warm
	touch $(STAMP)

$(INSTALLED): pyproject.toml requirements.lock
	rm -rf $(VENV)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --no-deps -r requirements.lock
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	$(BIN)/python -m pip check
	$(BIN)/rerun analytics disable >/dev/null 2>&1 || true
	touch $(INSTALLED)

demo: $(STAMP)
	$(BIN)/crankpress demo

# the suite on one pytest-xdist worker per usable core (-n auto: tests/conftest.py counts the cores this
# process may use, the cgroup's CPU quota included); a file's tests stay on one worker (--dist loadfile), so
# that its module-scoped recordings are made once, the longest files first (tests/conftest.py LONGEST_FIRST).
# Serially: make test WORKERS=0 (or plain `pytest`).
WORKERS ?= auto
PYTEST_PARALLEL := -n $(WORKERS) --dist loadfile --no-loadscope-reorder
test: $(STAMP)
	$(BIN)/python -m pytest $(PYTEST_PARALLEL)

# the quick suite: every test not marked slow (end-to-end commands, demo, study, fuzz, kills)
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow" $(PYTEST_PARALLEL)

# mypy checks the package as it is installed (crankpress.*), not the repository's folder names:
# the package-dir mapping of pyproject.toml is laid out as symlinks in $(VENV)/mypy-src.
MYPY_SRC := $(VENV)/mypy-src
lint: $(INSTALLED)
	$(BIN)/ruff check .
	rm -rf $(MYPY_SRC) && mkdir -p $(MYPY_SRC)/crankpress
	for f in core/*.py core/py.typed core/recording core/cli; do ln -s "$(CURDIR)/$$f" $(MYPY_SRC)/crankpress/; done
	for d in acquire process model viz; do ln -s "$(CURDIR)/$$d" $(MYPY_SRC)/crankpress/$$d; done
	MYPYPATH=$(MYPY_SRC) $(BIN)/mypy -p crankpress

# the fuzz and kill tests of `make test`, longer: 1000 mutated files per input kind
# (tests/cli/test_fuzz.py, tests/recording/test_recover_damage.py) and 20 kills per command (tests/cli/test_kill.py)
fuzz: $(STAMP)
	CRANKPRESS_FUZZ_N=1000 $(BIN)/python -m pytest -q tests/cli/test_fuzz.py tests/recording/test_recover_damage.py -k fuzz
	CRANKPRESS_KILL_N=20 $(BIN)/python -m pytest -q tests/cli/test_kill.py

bench: $(STAMP)
	for b in bench/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

# uv resolves for every Python >= 3.10 at once (markers in the file); pip installs it.
lock:
	rm -rf .venv-lock
	$(PYTHON) -m venv .venv-lock
	.venv-lock/bin/python -m pip install --quiet uv==$(UV_VERSION)
	.venv-lock/bin/uv pip compile pyproject.toml --extra test --extra lint --extra tdms --extra plot --extra dbc --extra batch --extra mdf \
		--universal --python-version 3.10 --custom-compile-command "make lock" --upgrade -o requirements.lock
	rm -rf .venv-lock

test-latest:
	rm -rf $(LATEST)
	$(PYTHON) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install --quiet --upgrade pip
	$(LATEST)/bin/python -m pip install --quiet --upgrade --upgrade-strategy eager -e '.[test,lint,tdms]'
	$(LATEST)/bin/python -m pip list --format=freeze | grep -iE '^(numpy|scipy|numba|llvmlite|mcap|rerun-sdk|protobuf|zstandard|python-can|npTDMS|pytest|hypothesis)=='
	$(LATEST)/bin/rerun analytics disable >/dev/null 2>&1 || true
	$(LATEST)/bin/python -m pytest

clean-venv:
	rm -rf $(VENV) $(LATEST)

# the pictures of docs/img/ (crankpress plot), from the tutorial's recordings, made first when missing
.PHONY: figures
figures: $(STAMP)
	sh docs/make_figures.sh
