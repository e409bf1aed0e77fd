# Two entry points (see README): `make demo` and `make test`. Both install into .venv first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
RECORDING := recordings/tabletop_default
# The lock: every package `make install` puts in .venv (and the editable build's setuptools
# and wheel), pinned to the versions the tests pass with. Made by pip-tools; see `make lock`.
LOCK := constraints.txt
EXTRAS := dev,truth,cluster
PIP_VERSION := 26.3.1
PIP_TOOLS_VERSION := 7.7.0
LOCK_VENV := .venv-lock

.PHONY: install demo live test lint recordings clean lock lock-upgrade

$(STAMP): pyproject.toml $(LOCK) Makefile
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet pip==$(PIP_VERSION)
	$(BIN)/python -m pip install --quiet -c $(LOCK) --build-constraint $(LOCK) -e '.[$(EXTRAS)]'
	touch $(STAMP)

install: $(STAMP)

# Refresh the lock deliberately (README, "Installs and the lock"). `make lock` resolves again
# after pyproject.toml changed, keeping every pin that still fits; `make lock-upgrade` moves
# every package to its newest release. Then run `make test` and commit constraints.txt.
lock lock-upgrade:
	$(PYTHON) -m venv $(LOCK_VENV)
	$(LOCK_VENV)/bin/python -m pip install --quiet pip==$(PIP_VERSION) pip-tools==$(PIP_TOOLS_VERSION)
	CUSTOM_COMPILE_COMMAND='make lock' $(LOCK_VENV)/bin/pip-compile --quiet \
	    $(if $(filter lock-upgrade,$@),--upgrade) --extra $(EXTRAS) \
	    --build-deps-for editable --allow-unsafe --strip-extras --no-emit-options \
	    --output-file $(LOCK) pyproject.toml

# The main job on the bundled recording: calibrate both cameras from their ChArUco images,
# capture the room's light, relight the demo object, then replay the whole session (track,
# relight at each probe sequence, render, composite with the shadow) into out/replay/.
demo: install
	@mkdir -p out
	$(BIN)/ar-relight calibrate $(RECORDING) --camera ar --out out/ar_camera.yml
	$(BIN)/ar-relight calibrate $(RECORDING) --camera probe --dist-model k1k2 --out out/probe_camera.yml
	$(BIN)/ar-relight capture $(RECORDING) --out out/env.exr --preview out/env.png
	$(BIN)/ar-relight relight torus_knot out/env.exr --out out/torus_knot_relit.npz
	$(BIN)/ar-relight replay $(RECORDING) --mesh torus_knot --out out/replay

# The live demo on the bundled recording, looped, served at http://127.0.0.1:8080/ (Ctrl-C stops).
live: install
	$(BIN)/ar-relight live --camera $(RECORDING) --probe $(RECORDING) --mesh torus_knot --loop

test: install
	$(BIN)/python -m pytest -q

lint: install
	$(BIN)/ruff check ar_relight tests scripts

# Re-render both bundled recordings and every file under calibration/ (Mitsuba 3; the worlds
# are ar_relight/world/worlds/*.toml; about an hour on 2 cores).
recordings: install
	$(BIN)/ar-relight -v make-recordings --world default --calibration-dir calibration
	$(BIN)/ar-relight -v make-recordings --world second --calibration-dir calibration

clean:
	rm -rf $(VENV) $(LOCK_VENV) out .pytest_cache .ruff_cache
