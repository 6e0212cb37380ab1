# structctl_ros — the two commands a newcomer needs:
#   make demo   closed-loop demo on the embedded simulated plant (live ROS 2 nodes)
#   make test   the whole test suite
# Both create .venv and install every pinned dependency when it is missing.

PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.structctl-installed
OUT    := out

export AMENT_PREFIX_PATH := $(abspath $(VENV))
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export MPLBACKEND := Agg
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: demo test bench bench-smoke setup clean

setup: $(STAMP)

$(STAMP): requirements.txt constraints.txt setup.py package.xml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt -c constraints.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	@touch $(STAMP)

demo: $(STAMP)
	@mkdir -p $(OUT)
	$(VENV)/bin/structctl run config/ten_story_el_centro.yaml --realtime-priority 50 --plot $(OUT)/demo_response.png

test: $(STAMP)
	$(PY) -m pytest

bench: $(STAMP)
	$(PY) -m bench.run_all

bench-smoke: $(STAMP)
	$(PY) -m bench.run_all --smoke

clean:
	rm -rf build install log $(OUT) .pytest_cache
