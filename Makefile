# Build and test entry points of the Furuta stack.
#
#   make setup      create .venv (python3 -m venv), install the pinned requirements, the
#                   eight packages and the example compensator plugin (examples/) in editable
#                   mode; a no-op while nothing it depends on changed
#   make test       setup, then ruff, mypy (strict, every package) and pytest (the tests
#                   without a whole graph on PYTEST_WORKERS workers, then the whole-graph
#                   tests one at a time); fails if any fails
#   make test-under-load
#                   make test with BUSY_LOOPS (default 2: one per core here) CPU-bound
#                   processes beside it, stopped however it ends; prints the wall time
#   make lint       ruff check
#   make typecheck  mypy --strict on every package and the example plugin
#   make pytest     pytest only (PYTEST_ARGS='-m slow -x' etc. to narrow)
#   make demo       run the paper's experiment (.venv/bin/furuta paper)
#   make colcon     colcon build of the eight packages into ./build, ./install, ./log
#   make lock       regenerate constraints.txt (the full resolved set) from requirements.txt
#   make clean      remove build artefacts and caches (keeps .venv)
#   make distclean  clean, and remove .venv

SHELL := /bin/bash
.DEFAULT_GOAL := test

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
PY := $(BIN)/python
STAMP := $(VENV)/.setup.stamp
LOCK := constraints.txt

# colcon package roots: src/ holds the ROS-free core furuta_core.
PKG_DIRS := src furuta_ros furuta_control furuta_sim furuta_friction furuta_hw furuta_bringup \
	furuta_bench
PKG_META := $(foreach d,$(PKG_DIRS),$(d)/setup.py $(d)/setup.cfg $(d)/package.xml)
# Plugin packages installed beside them (not colcon packages: examples/ has COLCON_IGNORE);
# the tests run the example compensator plugin through the graph (docs/compensators.md).
PLUGIN_DIRS := examples/furuta_viscous_compensator
PLUGIN_META := $(foreach d,$(PLUGIN_DIRS),$(d)/pyproject.toml)

PIP := $(PY) -m pip --disable-pip-version-check
PIP_INSTALL := $(PIP) install --progress-bar off
PYTEST_ARGS ?=
# When set, the pytest exit code is written there (.ci/run uses it to catch exit 5).
PYTEST_RC_FILE ?=

# ROS environment (tests/conftest.py also sets these, plus a per-run ROS_DOMAIN_ID).
export RMW_IMPLEMENTATION ?= rmw_fastrtps_cpp
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
# numpy's BLAS threads spin for work: on two shared cores one thread is faster (tests/conftest.py)
export OPENBLAS_NUM_THREADS ?= 1

.PHONY: load-test setup test test-under-load lint typecheck pytest demo colcon lock clean distclean

setup: $(STAMP)

$(STAMP): Makefile requirements.txt $(wildcard $(LOCK)) $(PKG_META) $(PLUGIN_META)
	@test -x $(PY) || { echo '$(PYTHON) -m venv $(VENV)'; $(PYTHON) -m venv $(VENV); }
	@touch $(VENV)/COLCON_IGNORE
	$(PIP_INSTALL) -r requirements.txt $(if $(wildcard $(LOCK)),-c $(LOCK))
	$(PIP_INSTALL) --no-deps --no-build-isolation --use-pep517 $(foreach d,$(PKG_DIRS) $(PLUGIN_DIRS),-e $(d))
	@touch $@

# pytest runs in two phases. First the tests that start no whole graph (core, analysis,
# node tests in a private Context, the board protocol: CPU-bound and independent), on
# PYTEST_WORKERS pytest-xdist workers, each on a ROS domain of its own (tests/conftest.py):
# 932 tests in 90 s here instead of ~170 s. Then the whole-graph tests one at a time, so
# each finds the machine as a user's run would (beside the busy loops, under load).
# PYTEST_ARGS goes to both (narrow with -k; -m replaces the phase's marker: use make pytest).
PYTEST_WORKERS ?= 2
test: setup
	@rc=0; \
	echo '== ruff check'; $(BIN)/ruff check . || rc=1; \
	echo '== mypy'; $(BIN)/mypy || rc=1; \
	echo '== pytest 1/2: tests without a whole graph, $(PYTEST_WORKERS) workers'; \
	$(PY) -m pytest -n $(PYTEST_WORKERS) -m 'not graph and not load' $(PYTEST_ARGS); p1=$$?; \
	echo '== pytest 2/2: whole-graph tests, one at a time'; \
	$(PY) -m pytest -m 'graph and not load' $(PYTEST_ARGS); p2=$$?; \
	if [ $$p1 -eq 5 ] && [ $$p2 -eq 5 ]; then prc=5; \
	elif [ $$p1 -ne 0 ] && [ $$p1 -ne 5 ]; then prc=$$p1; \
	elif [ $$p2 -ne 0 ] && [ $$p2 -ne 5 ]; then prc=$$p2; \
	else prc=0; fi; \
	echo "make test: pytest exit codes $$p1 (without a graph), $$p2 (whole graph)"; \
	if [ -n '$(PYTEST_RC_FILE)' ]; then echo $$prc > '$(PYTEST_RC_FILE)'; fi; \
	if [ $$prc -eq 5 ]; then echo 'make test: pytest ran no tests (exit 5)' >&2; rc=1; \
	elif [ $$prc -ne 0 ]; then rc=1; fi; \
	if [ $$rc -ne 0 ]; then echo 'make test: FAILED (see above)' >&2; fi; \
	exit $$rc

# The suite must pass on a machine that is doing other things: `python3 -c 'while True:
# pass'` per core beside it. The trap stops the loops on any exit, Ctrl-C included.
BUSY_LOOPS ?= 2
test-under-load: setup
	@pids=''; trap 'kill $$pids 2>/dev/null; wait $$pids 2>/dev/null' EXIT; \
	trap 'exit 130' INT TERM; \
	for i in $$(seq $(BUSY_LOOPS)); do $(PYTHON) -c 'while True: pass' & pids="$$pids $$!"; done; \
	echo "== $(BUSY_LOOPS) busy loops beside the suite (pids$$pids)"; \
	start=$$(date +%s); rc=0; $(MAKE) --no-print-directory test || rc=$$?; \
	echo "make test-under-load: exit $$rc after $$(( $$(date +%s) - start )) s ($$(uptime))"; \
	exit $$rc

lint: setup
	$(BIN)/ruff check .

typecheck: setup
	$(BIN)/mypy

pytest: setup
	$(PY) -m pytest $(PYTEST_ARGS)

demo: setup
	$(BIN)/furuta paper

colcon: setup
	$(BIN)/colcon build --base-paths $(PKG_DIRS)

# Resolve requirements.txt in a scratch venv and freeze the full set. The ROS wheels
# also ship a stray 'rclpy' egg-info (pip freeze shows rclpy==7.1.5): drop it.
lock:
	rm -rf $(VENV).lock
	$(PYTHON) -m venv $(VENV).lock
	$(VENV).lock/bin/python -m pip install --disable-pip-version-check --progress-bar off \
		-r requirements.txt
	{ echo '# Full resolved set for requirements.txt (make lock). Python 3.11, Linux x86_64.'; \
	  $(VENV).lock/bin/python -m pip freeze --all --exclude-editable \
		| grep -v -i -E '^(rclpy|pip)=='; } > $(LOCK)
	rm -rf $(VENV).lock

clean:
	rm -rf build install log .mypy_cache .ruff_cache .pytest_cache .hypothesis
	find . -path ./$(VENV) -prune -o \( -name __pycache__ -o -name '*.egg-info' \) \
		-prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV) $(VENV).lock

# The opt-in 10-minute realtime load test (not part of make test).
load-test: setup
	$(PY) -m pytest tests/load -m load -s $(PYTEST_ARGS)
