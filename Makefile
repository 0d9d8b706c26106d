# HOI Animator. Quick start: `make demo`, then `make test`.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.setup-stamp
# node packages for the independent MCAP check (tests/ts), pinned in package-lock.json
NPM_STAMP := node_modules/.setup-stamp
# Debian packages: libusb for open3d's library, assimp-utils to check FBX files in tests
APT_PACKAGES := libusb-1.0-0 assimp-utils

.PHONY: setup test test-core test-blender test-extension demo bench extension lock clean

setup: $(STAMP) $(NPM_STAMP)

# npm ci when node_modules is missing or package-lock.json is newer than the last install
$(NPM_STAMP): package-lock.json
	@command -v npm >/dev/null || { echo "setup: node 20 and npm are needed (Foxglove's @mcap/core checks the recordings in tests/ts)"; exit 1; }
	@echo "setup: installing node packages into node_modules (pinned in package-lock.json)"
	@npm ci --no-audit --no-fund
	@touch $(NPM_STAMP)

$(STAMP): requirements.lock Makefile
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "setup: installing Debian packages:$$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	  else \
	    echo "setup: please install the Debian packages:$$missing"; \
	    echo "       sudo apt-get install$$missing"; exit 1; \
	  fi; \
	fi
	@command -v $(PYTHON) >/dev/null || { echo "setup: $(PYTHON) is needed (bpy 5.0 is built for Python 3.11)"; exit 1; }
	@[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	@$(PY) -m pip install -q --upgrade pip >/dev/null
	@echo "setup: installing Python packages into $(VENV) (pinned in requirements.lock)"
	@$(PY) -m pip install -q -r requirements.lock
	@printf '#!/bin/sh\n# The hoi command line of HOI Animator (written by make setup).\nPYTHONPATH="%s$${PYTHONPATH:+:$$PYTHONPATH}" exec "%s" -m core.cli "$$@"\n' \
	  "$(CURDIR)" "$(CURDIR)/$(PY)" > $(VENV)/bin/hoi && chmod +x $(VENV)/bin/hoi
	@touch $(STAMP)
	@echo "setup: done ($(VENV), $(VENV)/bin/hoi)"

# PYTHONHASHSEED fixed so that every run of the suite sees the same set orders (the synthesis is
# reproducible without it since its iterative stages settle their inputs: docs/animation.md)
TEST_ENV := PYTHONHASHSEED=0

test: setup
	$(TEST_ENV) $(PY) -m pytest tests

test-core: setup
	$(TEST_ENV) $(PY) -m pytest tests/core

test-blender: setup
	$(TEST_ENV) $(PY) -m pytest tests/blender

test-extension: setup
	$(TEST_ENV) $(PY) -m pytest tests/extension

demo: setup
	$(PY) sample_scenes/demo.py --out out/demo

bench: setup
	$(PY) benchmarks/run_all.py

extension: setup
	$(PY) .ci/build_extension.py --out dist

lock:
	rm -rf /tmp/hoi-lock-venv && $(PYTHON) -m venv /tmp/hoi-lock-venv
	/tmp/hoi-lock-venv/bin/pip install -q -r requirements.in
	{ head -2 requirements.lock; /tmp/hoi-lock-venv/bin/pip freeze; } > requirements.lock.new && mv requirements.lock.new requirements.lock

clean:
	rm -rf out dist build .pytest_cache
