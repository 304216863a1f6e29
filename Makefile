# Video & Animation Studio: `make test` sets up what is missing and runs every test on both
# supported Blender lines; `make demo` films, solves and renders the sample walk; `make demo-footage`
# solves the shipped real walk.
SHELL := /bin/bash
.DEFAULT_GOAL := test

PYENV_ROOT ?= $(shell pyenv root 2>/dev/null || echo $(HOME)/.pyenv)
# The first interpreter that really runs that version wins: PATH first (a pyenv shim on PATH may
# point at another version, so each candidate is tried), then the newest pyenv install.
find_python = $(shell for p in $$(command -v python$(1)) $$(ls -d $(PYENV_ROOT)/versions/$(1).*/bin/python$(1) 2>/dev/null | sort -rV); do \
  "$$p" -c 'import sys; assert sys.version_info[:2] == ($(subst .,$(comma),$(1)))' >/dev/null 2>&1 && { echo "$$p"; break; }; done)
comma := ,
PY313 ?= $(call find_python,3.13)
PY311 ?= $(call find_python,3.11)

VENV := .venv
VENV45 := .venv-4.5
STAMP := .installed
BLENDER_TESTS := $(wildcard tests/addon tests/e2e)

.PHONY: test test-solver test-blender-5.2 test-blender-4.5 dist bench demo demo-footage venvs clean

# pip install -r the requirements and the project (editable) when the venv is missing or a requirement changed.
define make_venv
	@if [ -z "$(2)" ]; then \
	  echo "error: $(4) needs Python $(3) ($(5)). Install it (for example 'pyenv install $(3)') or put python$(3) on PATH." >&2; exit 1; fi
	@echo "==> setting up $(1) with $(2)"
	@[ -x $(1)/bin/python ] || $(2) -m venv $(1)
	@$(1)/bin/python -m pip install --quiet --disable-pip-version-check -r $(6) 2>&1 | grep -v "^WARNING: Location" || true
	@$(1)/bin/python -m pip install --quiet --disable-pip-version-check -e . 2>&1 | grep -v "^WARNING: Location" || true
	@$(1)/bin/python -c "import bpy, numpy, cv2, pytest, video_animation_studio.solver" && touch $(1)/$(STAMP)
endef

$(VENV)/$(STAMP): requirements/blender-5.2.txt pyproject.toml
	$(call make_venv,$(VENV),$(PY313),3.13,.venv,bpy 5.2 LTS is built for Python 3.13 only,requirements/blender-5.2.txt)

$(VENV45)/$(STAMP): requirements/blender-4.5.txt pyproject.toml
	$(call make_venv,$(VENV45),$(PY311),3.11,.venv-4.5,bpy 4.5 LTS is built for Python 3.11 only,requirements/blender-4.5.txt)

venvs: $(VENV)/$(STAMP) $(VENV45)/$(STAMP)

# Every part runs even when an earlier one fails; the target fails if any did.
test: venvs
	@status=0; \
	$(MAKE) --no-print-directory test-solver || status=1; \
	$(MAKE) --no-print-directory test-blender-5.2 || status=1; \
	$(MAKE) --no-print-directory test-blender-4.5 || status=1; \
	if [ $$status -ne 0 ]; then echo "==> make test: FAILED (see above)"; else echo "==> make test: all passed"; fi; \
	exit $$status

# The solver tests run with bpy and mathutils blocked (tests/solver/conftest.py), on both numpy lines.
test-solver: venvs
	@echo "==> solver tests (numpy only, bpy blocked), numpy 2.x / Python 3.13"
	$(VENV)/bin/python -m pytest tests/solver -q
	@echo "==> solver tests (numpy only, bpy blocked), numpy 1.26 / Python 3.11"
	$(VENV45)/bin/python -m pytest tests/solver -q

test-blender-5.2: $(VENV)/$(STAMP)
	@echo "==> Blender tests on $$($(VENV)/bin/python -c 'import bpy; print("Blender", bpy.app.version_string)' 2>/dev/null)"
	$(VENV)/bin/python -m pytest $(BLENDER_TESTS) -q

test-blender-4.5: $(VENV45)/$(STAMP)
	@echo "==> Blender tests on $$($(VENV45)/bin/python -c 'import bpy; print("Blender", bpy.app.version_string)' 2>/dev/null)"
	$(VENV45)/bin/python -m pytest $(BLENDER_TESTS) -q

dist: $(VENV)/$(STAMP)
	$(VENV)/bin/python tools/build_dist.py --output-dir dist

bench: venvs
	@missed=""; for bench in tests/bench/*_bench.py; do echo "==> $$bench"; $(VENV)/bin/python $$bench || missed="$$missed $$bench"; done; \
	if [ -n "$$missed" ]; then echo "==> make bench: a target was missed or a benchmark failed in:$$missed"; exit 1; fi

demo: $(VENV)/$(STAMP)
	$(VENV)/bin/python -m video_animation_studio demo --output output/demo

# The real walk (tests/data/footage/): solved from its key-frame lines, drawn over the clip.
demo-footage: $(VENV)/$(STAMP)
	$(VENV)/bin/python -m video_animation_studio demo --footage --output output/demo-footage

clean:
	rm -rf dist build output .pytest_cache
