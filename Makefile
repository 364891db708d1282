# Brachiation for Blender: developer entry points.
#   make demo   set up, build the demo scene, bake a brachiation, write out/demo.*
#   make test   set up, lint, run the whole suite (bpy 5.0, 4.5 LTS and 4.2 LTS), the release check
#   make bench  print the benchmark ratios
#   make build  download platform wheels and build the extension zips into dist/
PYTHON ?= python3
VENV := .venv
VENV42 := .venv42
VENV45 := .venv45
PY := $(VENV)/bin/python
PY42 := $(VENV42)/bin/python
PY45 := $(VENV45)/bin/python

.PHONY: setup setup42 setup45 lint release-check test test-physics test-blender test-blender42 test-blender45 bench demo experiment build clean

setup: $(VENV)/.stamp
setup42: $(VENV42)/.stamp
setup45: $(VENV45)/.stamp

# One venv per Blender version: $(1) the folder, $(2) its pinned requirements.
define venv_rule
$(1)/.stamp: $(2)
	$(PYTHON) -m venv $(1)
	$(1)/bin/python -m pip install -q --upgrade pip
	$(1)/bin/python -m pip install -q -r $(2)
	$(1)/bin/python tools/dev_link.py $(1)
	touch $$@
endef
$(eval $(call venv_rule,$(VENV),requirements.txt))
$(eval $(call venv_rule,$(VENV42),requirements-blender42.txt))
$(eval $(call venv_rule,$(VENV45),requirements-blender45.txt))

# The linter (ruff.toml): pyflakes and pycodestyle errors.
lint: setup
	$(PY) -m ruff check .

test: setup setup42 setup45 lint
	bash tools/parallel_tests.sh $(VENV):tests/physics $(VENV):tests/blender
	bash tools/parallel_tests.sh $(VENV42):tests/blender $(VENV45):tests/blender
	$(MAKE) release-check

# The built linux zip installed with Blender's Install from Disk into a bpy environment without
# mujoco and scipy, enabled, and baking the demo row with the mid level (tools/release_check.py).
release-check: build
	$(PY) tools/release_check.py $(VENV) dist/brachiation-$$(sed -n 's/^version = "\(.*\)"/\1/p' blender_manifest.toml)-linux_x64.zip

test-physics: setup
	$(PY) -m pytest -q tests/physics

test-blender: setup
	$(PY) -m pytest -q tests/blender

test-blender42: setup42
	$(PY42) -m pytest -q tests/blender

test-blender45: setup45
	$(PY45) -m pytest -q tests/blender

bench: setup
	$(PY) bench/run.py

# Headless bake of the shipped demo spec (README, "Command line"): the mid-level continuous gait
# across eight holders; prints a short summary.  demo/demo_spec.json is the default gait's traverse
# of six holders from a swinging start, demo/low_spec.json the low-level demo (--controller low).
demo: setup
	$(PY) -m brachiation bake --spec demo/gait_spec.json --controller mid \
	  --out out/demo.blend --report out/demo_report.json --render out/demo.png

# The paper's experiment (README, "The paper's experiment"): Table 2's six rows (FS, L, M, H,
# H-L, M-L) on one swing-and-grasp scene; out/experiment/table2.json, table2.md, fig4_<ROW>.png.
experiment: setup
	$(PY) -m brachiation experiment --spec demo/experiment_spec.json --out out/experiment

# Extension zips (one per platform) with the bundled wheels the manifest lists.
BL_EXT_SCRIPTS := $(VENV)/lib/python3.11/site-packages/bpy/5.0/scripts
BL_EXT := $(PY) $(BL_EXT_SCRIPTS)/addons_core/bl_pkg/cli/blender_ext.py
BL_EXT_TAGS := --valid-tags $(BL_EXT_SCRIPTS)/modules/_bpy_internal/extensions/tags.py
WHEEL_PINS := mujoco-core==4.0.1 scipy==1.15.3
WHEEL_PLATFORMS := \
	"--platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64" \
	"--platform win_amd64" \
	"--platform macosx_11_0_arm64 --platform macosx_12_0_arm64"

build: setup
	mkdir -p wheels dist
	for plat in $(WHEEL_PLATFORMS); do \
	  $(PY) -m pip download -q --no-deps --only-binary=:all: --python-version=3.11 \
	    --implementation=cp $$plat --dest wheels $(WHEEL_PINS) || exit 1; \
	done
	grep -o '"\./wheels/[^"]*"' blender_manifest.toml | tr -d '"' | while read -r w; do \
	  test -f "$$w" || { echo "missing $$w (listed in blender_manifest.toml)"; exit 1; }; done
	$(BL_EXT) validate $(BL_EXT_TAGS) .
	rm -f dist/brachiation-*.zip
	$(BL_EXT) build --source-dir . --output-dir dist --split-platforms
	for z in dist/brachiation-*.zip; do $(BL_EXT) validate $(BL_EXT_TAGS) $$z || exit 1; done
	ls -l dist

clean:
	rm -rf out dist wheels .pytest_cache
