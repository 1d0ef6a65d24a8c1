# Physeme — the two commands a user needs:
#   make demo   runs the main job end to end (sets everything up first)
#   make test   runs every test: C++ (ctest) and Python (pytest)
# Both call deploy/setup.sh, which installs what is missing and is quick when
# nothing changed.

.PHONY: all setup build demo test test-cpp test-python lint clean

all: build

setup:
	deploy/setup.sh

build: setup

demo: setup
	.venv/bin/physeme demo

test: setup
	tests/run.sh

test-cpp: setup
	tests/run.sh cpp

test-python: setup
	tests/run.sh python

lint: setup
	.venv/bin/ruff check orchestrator/src tests
	cd orchestrator && ../.venv/bin/python -m mypy src/physeme

clean:
	rm -rf build out
