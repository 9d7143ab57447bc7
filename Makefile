# `make demo` and `make test` each do all set-up on a fresh Debian machine, then run.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
# System libraries: open3d needs libusb; moderngl's headless EGL needs Mesa; the picker page's test drives
# Debian's chromium (Playwright never downloads a browser here); the window's test runs on Xvfb; node and npm install
# the viewer's three.js and three-vrm and the Khronos glTF validator (app/web/package-lock.json); the tests import a
# baked performance with Blender's own glTF importer (which needs Debian's numpy).
DEBS := libusb-1.0-0 libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 chromium xvfb nodejs blender python3-numpy
WEB := app/web/node_modules/.installed
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
RETARGET_DATA ?= $(if $(wildcard ../shared/data),$(abspath ../shared/data),)
export RETARGET_DATA
export DEPTHAI_TELEMETRY := 0
export DEPTHAI_PROTOCOL := usb

.PHONY: setup test demo bench clean

setup: $(VENV)/.installed $(WEB)

$(VENV)/.debs:
	@missing=$$(for p in $(DEBS); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages: $$missing"; \
	  $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $$missing; \
	fi
	@mkdir -p $(VENV) && touch $@

$(VENV)/.installed: pyproject.toml $(VENV)/.debs
	@[ -x $(PY) ] || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,cluster]'
	@touch $@

$(WEB): app/web/package.json app/web/package-lock.json $(VENV)/.debs
	@command -v npm >/dev/null || { $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq npm; }
	cd app/web && npm ci --no-audit --no-fund --loglevel=error
	@touch $@

test: setup
	$(PY) -m pytest

demo: setup
	$(VENV)/bin/retarget demo

bench: setup
	for b in benchmarks/*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) demo-output .pytest_cache
