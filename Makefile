# vicesbook: the two commands of README.md. Each creates the virtual environment if it is missing.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.vicesbook-installed
export MUJOCO_GL ?= egl

.PHONY: run test bench bench-tasks clean-venv

$(STAMP): environment.txt pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch first, pinned (an unpinned torch would fetch a multi-GB CUDA build). On a machine
	# without a local CPU wheel: make test TORCH_INDEX=https://download.pytorch.org/whl/cpu
	$(PY) -m pip install --quiet torch==2.13.0 $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX))
	$(PY) -m pip install --quiet -r environment.txt
	# Robot meshes only (Panda, Sawyer, ...): no dependencies, never imported.
	$(PY) -m pip install --quiet --no-deps robosuite==1.5.2
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

# VICESBOOK_QUICK=1: the notebooks' quick mode (small budgets), as in CI. -n 2: two pytest
# workers (pytest-xdist); loadgroup keeps each notebook's cells on one worker, in order.
PYTEST_WORKERS ?= 2
test: $(STAMP)
	VICESBOOK_QUICK=1 $(PY) -m pytest -q -n $(PYTEST_WORKERS) --dist loadgroup --durations=15

run: $(STAMP)
	$(PY) -m vicesbook.experiments.render_notebooks $(RUN_ARGS)

bench: $(STAMP)
	$(PY) tests/benchmarks/bench_action_spaces.py
	$(PY) tests/benchmarks/bench_task_loop.py

# robosuite 1.5.2 as a yardstick, in its own venv (it needs mujoco 3.3.7); benchmarks only.
.venv-robosuite/bin/python:
	python3 -m venv .venv-robosuite
	.venv-robosuite/bin/pip install --quiet robosuite==1.5.2 mujoco==3.3.7

bench-tasks: $(STAMP) .venv-robosuite/bin/python
	$(PY) tests/benchmarks/bench_tasks.py

clean-venv:
	rm -rf $(VENV)
