# apc_controller: quick start is `make demo` then `make test` on a fresh clone.
# Every process started from here stays on this host (LOCALHOST discovery) on a private domain,
# whatever the caller's environment says.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID := 57
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export ROS_LOG_DIR := $(abspath runs/ros_log)
export MPLBACKEND := Agg
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: venv browser demo test stress lint bench soak sweep colcon clean

venv: $(STAMP)

$(STAMP): setup.py pyproject.toml package.xml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[ros,qp,sweep,optimal,test]'
	touch $(STAMP)

# Debian's chromium: the headless browser that test/apc_controller/test_report_page.py opens the
# report page in (file://, no network). Installed once when missing (root here and in CI).
browser:
	@command -v chromium >/dev/null || { \
	  echo "installing chromium (apt) for the report page test"; \
	  SUDO=$$([ "$$(id -u)" = 0 ] || echo sudo); \
	  $$SUDO apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq chromium >/dev/null; }

demo: $(STAMP)
	$(VENV)/bin/apc_bringup config/paper_squat.yaml --compare --overwrite --output runs/paper
	$(VENV)/bin/apc_bringup config/strong_pushes.yaml --compare --overwrite --output runs/strong
	@echo "the pages comparing id and apc: $(abspath runs/paper/report.html)" \
	  "$(abspath runs/strong/report.html)"

test: $(STAMP) browser
	$(PY) -m ruff check .
	$(PY) -m pytest -q

# Many runs under load (20 short bringup runs, every stop order of the nodes): not in make test.
stress: $(STAMP)
	$(PY) -m pytest -q -m stress

lint: $(STAMP)
	$(PY) -m ruff check .

bench: $(STAMP)
	$(PY) -m benchmarks.run --output runs/bench

soak: $(STAMP)
	$(PY) -m benchmarks.soak --minutes 10 --output runs/soak

sweep: $(STAMP)
	$(VENV)/bin/apc_sweep --output runs/sweep

# Optional check that the package builds as ROS expects (colcon from PyPI).
colcon: $(STAMP)
	$(PY) -m pip install --quiet colcon-common-extensions
	rm -rf /tmp/apc_ws && mkdir -p /tmp/apc_ws/src && ln -s $(CURDIR) /tmp/apc_ws/src/apc_controller
	cd /tmp/apc_ws && $(abspath $(VENV))/bin/colcon build --symlink-install
	ls /tmp/apc_ws/install/apc_controller/lib/apc_controller

clean:
	rm -rf $(VENV) runs build install log *.egg-info
