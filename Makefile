# The two commands of the README: `make demo` and `make test`. Both set everything up first.
PY := .venv/bin/python
export PYOPENGL_PLATFORM ?= osmesa

.PHONY: demo test lint setup bench

setup:
	@scripts/setup.sh dev

demo: setup
	$(PY) -m stack.policy.launch --episodes 10

lint: setup
	$(PY) -m ruff check stack bench tests
	$(PY) -m ruff format --check stack bench tests
	$(PY) -m mypy
	$(PY) -m stack.robot.urdf --check

test: lint
	$(PY) -m pytest

bench:
	@scripts/setup.sh dev,bench
	$(PY) bench/ik.py
	$(PY) bench/render.py
	$(PY) bench/env.py
	$(PY) bench/rollout.py
	$(PY) bench/observation.py
	$(PY) bench/exploration.py
	$(PY) bench/bus.py
	$(PY) bench/train.py
	$(PY) bench/rsi.py
