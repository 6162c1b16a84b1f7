# Quick start: `make run` (main job) and `make test` (test suite); each sets up .venv first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test test-slow build venv clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	$(BIN)/python -m mrcosim.master.cengine
	touch $(STAMP)

venv: $(STAMP)

# Both flavours: build/fmus/native/ (C, the default the scenarios run) and build/fmus/python/.
build: $(STAMP)
	$(BIN)/mrcosim build --kind all

# The main job builds the native binaries of this machine only, and reuses every binary whose inputs are
# unchanged (`make build` or `mrcosim build` makes all three platforms).
run: $(STAMP)
	$(BIN)/mrcosim build --kind all --platform this
	$(BIN)/mrcosim catalogue
	$(BIN)/mrcosim run scenarios/paper-table4.toml --out out/paper-table4 --plots

# On every core (pytest-xdist; --dist loadscope keeps each module's fixtures on one worker, and
# tests/conftest.py hands out the costliest modules first). Tests marked `alone` (timing-dependent) run
# after, on their own. Both passes share one build of the FMUs (MRCOSIM_TEST_SHARED: a private folder,
# removed at the end). `pytest -q` still runs the whole suite serially.
test: $(STAMP)
	shared=$$(mktemp -d) && trap 'rm -rf "$$shared"' EXIT && \
	MRCOSIM_TEST_SHARED="$$shared" $(BIN)/python -m pytest -q -n auto --dist loadscope -m "not slow and not alone" && \
	MRCOSIM_TEST_SHARED="$$shared" $(BIN)/python -m pytest -q -m "alone and not slow"

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

clean:
	rm -rf build out .pytest_cache

# win64 DLLs of the native FMUs under wine, compared bit for bit with linux64 (not part of `make test`;
# skips with a message where wine is missing)
.PHONY: wine-test
wine-test: $(STAMP)
	$(BIN)/python tools/wine_test.py
