# Each target bootstraps its own virtual environment from the package registries.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
PX4_TESTS ?= tests_px4

.PHONY: demo test test-px4 bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	$(PY) -c 'import groundstation.estimation.kernel, groundstation.control.position, groundstation.identification.flight_id, sim_bridge.kernel'  # numba compiles the estimator's steps, the position law, the identification's fits and the simulator's inner loop into its cache once
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/groundstation demo $(ARGS)

test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile $(ARGS)

# PX4 SITL for real (tests_px4/, never part of `make test`): PX4_BUILD_DIR names a PX4 build folder.
# Not under nice: the ground station is a 100 Hz loop, and at nice 10 on a busy machine it stalled
# 100-150 ms (its mocap-loss failsafe fired); PX4 runs SCHED_FIFO whatever nice says.
test-px4: $(STAMP)
	$(if $(PX4_BUILD_DIR),,$(error test-px4: PX4_BUILD_DIR is not set (a PX4 SITL build folder: PX4-Autopilot/build/px4_sitl_default, docs/px4.md)))
	mkdir -p logs  # pytest makes --basetemp itself, but not its parent (a fresh clone has no logs/)
	PX4_BUILD_DIR="$(PX4_BUILD_DIR)" $(PY) -m pytest $(PX4_TESTS) -q -n 0 --basetemp=logs/tests_px4 $(ARGS)

bench: $(STAMP)
	$(VENV)/bin/groundstation bench $(ARGS)

clean:
	rm -rf $(VENV) logs .pytest_cache
