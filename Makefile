# `make demo` and `make test` each do all set-up on a fresh Debian machine, fetch the sample data where it is
# missing (`retarget data fetch`: from each file's origin, or RETARGET_DATA_MIRROR), then run.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
# What the demo and every user-facing verb need: open3d needs libusb; moderngl's headless EGL needs Mesa; node and
# npm install the viewer's three.js and three-vrm (app/web/package-lock.json), copied into app/avatars/viewer-lib;
# the OpenCV build mediapipe asks for links libGL and GLib.
DEBS := libusb-1.0-0 libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libglib2.0-0 nodejs
# What only the tests add: the picker's and viewer's tests drive Debian's chromium (Playwright never downloads a
# browser here); the window's test runs on Xvfb; the tests import a baked performance with Blender's own glTF
# importer (which needs Debian's numpy); npm's development dependency is the Khronos glTF validator.
TEST_DEBS := chromium xvfb blender python3-numpy
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
RETARGET_DATA ?= $(if $(wildcard ../shared/data),$(abspath ../shared/data),)
export RETARGET_DATA
export DEPTHAI_TELEMETRY := 0
export DEPTHAI_PROTOCOL := usb

.PHONY: setup test-setup data test demo bench clean

# Debian packages $(1) not yet installed, installed
define debs
	@missing=$$(for p in $(1); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages: $$missing"; \
	  $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $$missing; \
	fi
	@mkdir -p $(VENV) && touch $@
endef

# npm ci $(1) from the lock file, then the files the pages load into app/avatars/viewer-lib
define web
	@command -v npm >/dev/null || { $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq npm; }
	cd app/web && npm ci $(1) --no-audit --no-fund --loglevel=error
	python3 app/web/libraries.py
	@touch $@
endef

setup: $(VENV)/.installed $(VENV)/.web
test-setup: setup $(VENV)/.test-installed $(VENV)/.web-dev

$(VENV)/.debs:
	$(call debs,$(DEBS))

$(VENV)/.test-debs:
	$(call debs,$(TEST_DEBS))

$(VENV)/.installed: pyproject.toml setup.py $(VENV)/.debs
	@[ -x $(PY) ] || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	@# an older checkout's headless OpenCV shares cv2/ with the build that replaces it: both go, the new one comes back
	@if $(PY) -m pip show -q opencv-contrib-python-headless 2>/dev/null; then \
	  $(PY) -m pip uninstall -y -q opencv-contrib-python-headless opencv-contrib-python; fi
	$(PY) -m pip install -q -e '.[cluster]'
	@touch $@

$(VENV)/.test-installed: $(VENV)/.installed $(VENV)/.test-debs
	$(PY) -m pip install -q -e '.[test,cluster]'
	@touch $@

WEB_FILES := app/web/package.json app/web/package-lock.json app/web/libraries.py app/avatars/viewer.html

$(VENV)/.web: $(WEB_FILES) $(VENV)/.debs
	$(call web,--omit=dev)

$(VENV)/.web-dev: $(WEB_FILES) $(VENV)/.web
	$(call web,)

# the sample data in RETARGET_DATA (else the user data folder), every file checked against app/manifest.json
data: setup
	$(VENV)/bin/retarget data fetch

test: test-setup data
	$(PY) -m pytest

demo: setup data
	$(VENV)/bin/retarget demo

bench: test-setup
	for b in benchmarks/*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) demo-output .pytest_cache
