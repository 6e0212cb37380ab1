# structctl_ros — the two commands a newcomer needs:
#   make demo   closed-loop demo on the embedded simulated plant (live ROS 2 nodes)
#   make test   the whole test suite
# Both create .venv and install every pinned dependency when it is missing.

PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.structctl-installed
OUT    := out
ROS2_CLI ?= ../shared/ros2-cli
ROS2_STAMP := $(VENV)/.ros2-cli-installed
DEMO_ARGS ?=

export AMENT_PREFIX_PATH := $(abspath $(VENV))
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export MPLBACKEND := Agg
export PYTHONDONTWRITEBYTECODE := 1
export PATH := $(abspath $(VENV))/bin:$(PATH)

.PHONY: demo test bench bench-smoke setup ros2-cli clean

setup: $(STAMP)

$(STAMP): requirements.txt constraints.txt setup.py setup.cfg package.xml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt -c constraints.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation --use-pep517 -e .
	@touch $(STAMP)

demo: $(STAMP)
	@mkdir -p $(OUT)
	$(VENV)/bin/structctl run config/ten_story_el_centro.yaml --realtime-priority 50 --plot $(OUT)/demo_response.png $(DEMO_ARGS)

# The real ROS 2 command-line tools for the tests (not a runtime dependency): from
# $(ROS2_CLI) when it exists, else a `ros2` already on PATH, else those tests skip.
ros2-cli: $(STAMP)
	@if [ -f $(ROS2_STAMP) ]; then :; \
	elif [ -f $(ROS2_CLI)/install.sh ]; then \
	  bash $(ROS2_CLI)/install.sh $(PY) && touch $(ROS2_STAMP); \
	elif command -v ros2 >/dev/null 2>&1; then echo "ros2 CLI: using $$(command -v ros2)"; \
	else echo "ros2 CLI: not available (no $(ROS2_CLI), no ros2 on PATH): the tests that drive the real ros2 tools are skipped"; fi

test: $(STAMP) ros2-cli
	$(PY) -m pytest

bench: $(STAMP)
	$(PY) -m bench.run_all

bench-smoke: $(STAMP)
	$(PY) -m bench.run_all --smoke

clean:
	rm -rf build install log $(OUT) .pytest_cache
