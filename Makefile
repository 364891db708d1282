# Brachiation for Blender: developer entry points.
#   make demo   set up, build the demo scene, bake a brachiation, write out/demo.*
#   make test   set up, run the whole suite (bpy 5.0 and bpy 4.2 LTS)
#   make bench  print the benchmark ratios
#   make build  download platform wheels and build the extension zips into dist/
PYTHON ?= python3
VENV := .venv
VENV42 := .venv42
PY := $(VENV)/bin/python
PY42 := $(VENV42)/bin/python

.PHONY: setup setup42 test test-physics test-blender test-blender42 bench demo build clean

setup: $(VENV)/.stamp
setup42: $(VENV42)/.stamp

$(VENV)/.stamp: requirements.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt
	$(PY) tools/dev_link.py $(VENV)
	touch $@

$(VENV42)/.stamp: requirements-blender42.txt
	$(PYTHON) -m venv $(VENV42)
	$(PY42) -m pip install -q --upgrade pip
	$(PY42) -m pip install -q -r requirements-blender42.txt
	$(PY42) tools/dev_link.py $(VENV42)
	touch $@

test: setup setup42
	$(PY) -m pytest -q tests
	$(PY42) -m pytest -q tests/blender

test-physics: setup
	$(PY) -m pytest -q tests/physics

test-blender: setup
	$(PY) -m pytest -q tests/blender

test-blender42: setup42
	$(PY42) -m pytest -q tests/blender

bench: setup
	$(PY) bench/run.py

clean:
	rm -rf out dist wheels .pytest_cache
