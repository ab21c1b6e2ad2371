# dualstage: `make run` runs the default scenario, `make test` runs the tests. Both set up the
# environment first (tools/bootstrap.sh: .venv, pinned wheels, colcon build of ros2_ws), which
# takes seconds when nothing changed.

SHELL := /bin/bash
.SHELLFLAGS := -eo pipefail -c
.DEFAULT_GOAL := help

PARAMS ?= config/default.yaml
OUT ?= out
PYTEST_ARGS ?=
BENCH_ARGS ?=
ENV := source ./env.sh

.PHONY: help bootstrap rebuild run simulate test test-fast bench lock clean distclean

help:
	@echo 'make run        default scenario through the ROS 2 graph (bringup), in $(OUT)/runs/latest/'
	@echo 'make simulate   the same scenario without ROS (one process), in $(OUT)/simulate/'
	@echo 'make test       bootstrap, then pytest over tests/ (everything)'
	@echo 'make test-fast  the core tests only (no ROS, no processes, not slow; fewer'
	@echo '                hypothesis examples): the edit loop, under a minute'
	@echo 'make bench      bootstrap, then bench/run_all.py: every bench section, written to'
	@echo '                bench/results.{json,md} (BENCH_ARGS="--quick" or "--only NAME ...")'
	@echo 'make bootstrap  .venv from requirements.lock + colcon build of ros2_ws (idempotent)'
	@echo 'make rebuild    bootstrap --force: reinstall every pin, rebuild every package'
	@echo 'make lock       re-resolve requirements.in into requirements.lock'
	@echo 'make clean      remove ros2_ws/{build,install,log} and $(OUT)/; distclean: also .venv'

bootstrap:
	@tools/bootstrap.sh

rebuild:
	@tools/bootstrap.sh --force

# each bringup run writes its own folder under $(OUT)/runs ($(OUT)/runs/latest); simulate
# writes under $(OUT)/simulate: the two never share a file
run: bootstrap
	@$(ENV) && ros2run dualstage_bringup bringup --params $(PARAMS) --out $(OUT)/runs

simulate: bootstrap
	@$(ENV) && mkdir -p $(OUT)/simulate && ros2run dualstage_sim simulate --params $(PARAMS) \
		--out $(OUT)/simulate

# pytest-xdist workers (TEST_WORKERS=0: one process); --dist loadgroup keeps the tests of a
# module-scoped fixture on one worker; --no-loadscope-reorder hands the work units out in
# conftest's order, longest first (tests/conftest.py, tests/test_costs.json)
# 4 on 2 cores: the process tests spend part of their time waiting on children (the domain
# probe's discovery wait, process start-up), which a fourth worker fills (fresh clone, idle:
# pytest 321 s with 3 workers, 301 s with 4)
TEST_WORKERS ?= 4
XDIST = -n $(TEST_WORKERS) --dist loadgroup --no-loadscope-reorder

# One OpenBLAS/OpenMP thread per test process and its children (nodes, bringup): the
# matrices are small, and on 2 busy cores the BLAS threads' spin-waits cost more CPU than
# they save (tests/test_zoh_inverse.py: 32 s of CPU with the default, 3 s with one; the
# results are the same). An OPENBLAS_NUM_THREADS of the caller is kept.
BLAS_ENV = OPENBLAS_NUM_THREADS=$${OPENBLAS_NUM_THREADS:-1} OMP_NUM_THREADS=$${OMP_NUM_THREADS:-1}

test: bootstrap
	@$(ENV) && $(BLAS_ENV) DUALSTAGE_REQUIRE_ROS=1 python -m pytest $(XDIST) $(PYTEST_ARGS) tests

# markers in pytest.ini; DUALSTAGE_TEST_FAST=1: tests/budget.py's smaller example counts.
# The core tests are CPU-bound: one worker per core (FAST_WORKERS=0: one process)
FAST_WORKERS ?= auto

test-fast: bootstrap
	@$(ENV) && $(BLAS_ENV) DUALSTAGE_TEST_FAST=1 python -m pytest -n $(FAST_WORKERS) \
		--dist loadgroup --no-loadscope-reorder -m 'not ros and not slow and not process' \
		$(PYTEST_ARGS) tests

bench: bootstrap
	@$(ENV) && python bench/run_all.py $(BENCH_ARGS)

lock:
	python3 tools/lock.py

clean:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log $(OUT) .pytest_cache .hypothesis
	find . -name __pycache__ -type d -not -path './.venv/*' -prune -exec rm -rf {} +

distclean: clean
	rm -rf .venv
