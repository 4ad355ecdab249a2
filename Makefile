# FADM: `make demo` runs the paper's experiment in simulation; `make test` runs every check.
# Both work from a fresh clone: they create .venv, install the pinned dependencies and build
# the colcon workspace, each step only when its inputs changed.

SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
WS := ros2_ws
PACKAGES := fadm_core fadm_control fadm_sim fadm_drivers
PACKAGE_FILES := $(foreach p,$(PACKAGES),$(p)/package.xml $(p)/setup.py $(p)/setup.cfg) $(wildcard fadm_control/launch/*.launch.py)
# The interface packages (ament_cmake, rosidl): their generated code is built, not linked.
INTERFACES := fadm_msgs
INTERFACE_FILES := $(foreach p,$(INTERFACES),$(p)/package.xml $(p)/CMakeLists.txt $(wildcard $(p)/msg/*.msg $(p)/srv/*.srv))
SOURCES := $(PACKAGES) tests bench $(WS)/check_workspace.py
RUN := . ./env.sh &&

.PHONY: all demo test lint typecheck unit build bench bench-smoke hil bench-hil clean fuzz soak docs conveyor conveyor-campaign

all: build

$(BIN)/activate:
	$(PYTHON) -m venv $(VENV)

# Bytecode written as modules are first imported, and kept for every process after: where
# PYTHONDONTWRITEBYTECODE is set (it is on the machines here), every process compiles each module
# it imports again (numpy, rclpy, the messages, pytest's rewritten test modules in every worker),
# and the tests start hundreds of node processes.
unexport PYTHONDONTWRITEBYTECODE
# uv (from PyPI) installs the pins several times faster than pip; it does not read pip's
# configuration, so where it cannot install them, pip does.
PIP_QUIET := --quiet --disable-pip-version-check
$(VENV)/.deps: requirements.in constraints.txt | $(BIN)/activate
	$(BIN)/pip install $(PIP_QUIET) --no-compile uv -c constraints.txt
	$(BIN)/uv pip install --quiet --python $(BIN)/python -r requirements.in -c constraints.txt \
		|| $(BIN)/pip install $(PIP_QUIET) --no-compile -r requirements.in -c constraints.txt
	touch $@

# --symlink-install: Python sources are linked, so editing them needs no rebuild; only the
# package metadata (entry points, data files) does.
# The interfaces are built by CMake against the ROS wheels in the venv: their CMake packages are
# found under the venv's prefix, and the venv's python3 first on PATH. wheel_includes.cmake
# rewrites the include paths of the machine that built the wheels; no tests in them to build.
# --cmake-args reach only the CMake packages.
# The ros2 tools are installed first, never beside the build: their installer replaces the
# lark-parser that rosidl_parser imports with lark (one module, two distributions), and a rosidl
# generator that imports it mid-install fails.
VENV_PREFIX := $(abspath $(VENV))
$(WS)/install/.built: $(VENV)/.deps $(PACKAGE_FILES) $(INTERFACE_FILES) $(WS)/wheel_includes.cmake config/fadm.yaml | $(VENV)/.ros2-tools
	cd $(WS) && PATH="$(VENV_PREFIX)/bin:$$PATH" \
		CMAKE_PREFIX_PATH="$(VENV_PREFIX)$${CMAKE_PREFIX_PATH:+:$$CMAKE_PREFIX_PATH}" \
		AMENT_PREFIX_PATH="$(VENV_PREFIX)$${AMENT_PREFIX_PATH:+:$$AMENT_PREFIX_PATH}" \
		../$(BIN)/colcon --log-base log build --symlink-install --base-paths src \
		--event-handlers console_start_end- \
		--cmake-args -DBUILD_TESTING=OFF -DCMAKE_PROJECT_INCLUDE=$(abspath $(WS)/wheel_includes.cmake)
	@$(BIN)/python $(WS)/check_workspace.py $(WS) $(PACKAGES) --interfaces $(INTERFACES)
	touch $@

build: $(WS)/install/.built

lint: $(VENV)/.deps
	$(BIN)/ruff check $(SOURCES)
	$(BIN)/ruff format --check $(SOURCES)

typecheck: $(VENV)/.deps
	$(BIN)/mypy $(SOURCES)

# Workers: the graph tests lease a ROS domain each, so they run side by side; loadscope keeps a
# module's (or class's) tests on one worker, where its module- and class-scoped graphs start once.
# Two on two cores. With `WORKERS=3` the first two take the tests that keep pace with the wall
# clock (hardware in the loop, graphs paced to real time), which failed beside a CPU burner when
# three or four ran at once, and the third only the others (lockstep runs, unit tests:
# tests/pacing.py), niced, in the CPU the paced tests leave idle while they wait: about 6 minutes
# instead of 7 on an idle machine, but timing tests failed in 2 of 6 such runs (docs/performance.md).
# Runs in lockstep are niced (fadm_control.experiment): they yield to wall-clock work.
WORKERS ?= 2
# The real ros2 command line (ros2cli, launch) that tests/ros2cli run, where the shared installer is.
ROS2_TOOLS := ../shared/ros2-tools/install
$(VENV)/.ros2-tools: $(VENV)/.deps
	@if [ -x $(ROS2_TOOLS) ]; then $(ROS2_TOOLS) $(VENV) && touch $@; \
	else echo "no $(ROS2_TOOLS): tests/ros2cli use a system ros2, or skip (fail under CI=true)"; fi

unit: build $(VENV)/.ros2-tools
	$(RUN) python -m pytest -q -n $(WORKERS) --dist loadscope --no-loadscope-reorder --durations=40

bench-smoke: build
	$(RUN) python bench/run_all.py --smoke --out $(WS)/build/bench-smoke

# The checks run beside the build and the tests, niced: they keep no pace with the wall clock, the
# HIL rigs and the graphs paced to real time do. ruff and mypy need only the venv; the benchmark
# smoke starts once the build is done. Their output, each one's whole, after the tests'.
CHECKS_LOG := $(WS)/log/checks.log
SMOKE_LOG := $(WS)/log/bench-smoke.log
test: $(VENV)/.deps
	@mkdir -p $(WS)/log
	@nice -n 10 $(MAKE) --no-print-directory -j 2 --output-sync=target lint typecheck > $(CHECKS_LOG) 2>&1 & \
	checks=$$!; \
	$(MAKE) --no-print-directory build; built=$$?; smoked=1; tests=1; \
	if [ $$built -eq 0 ]; then \
		nice -n 10 $(MAKE) --no-print-directory bench-smoke > $(SMOKE_LOG) 2>&1 & smoke=$$!; \
		$(MAKE) --no-print-directory unit; tests=$$?; \
		wait $$smoke; smoked=$$?; cat $(SMOKE_LOG); \
	fi; \
	wait $$checks; checked=$$?; \
	cat $(CHECKS_LOG); \
	if [ $$checked -ne 0 ]; then echo "make test: lint or typecheck failed (above)"; fi; \
	if [ $$built -eq 0 ] && [ $$smoked -ne 0 ]; then echo "make test: bench-smoke failed (above)"; fi; \
	[ $$built -eq 0 ] && [ $$tests -eq 0 ] && [ $$checked -eq 0 ] && [ $$smoked -eq 0 ]

# docs/parameters.md from the nodes' parameter schemas and config/fadm.yaml.
docs: build
	$(RUN) python -m fadm_control.parameter_docs > docs/parameters.md

bench: build
	$(RUN) python bench/run_all.py

hil: build
	$(RUN) python -m fadm_control.hil

bench-hil: build
	$(RUN) python bench/hil_latency.py

# The long serial fuzzing campaign (tests run 20,000 frames of it): decoder, boards, bus master.
fuzz: build
	$(RUN) python tests/drivers/fuzz.py --frames 1000000

# One hour of sim time of goal tours, memory and CPU sampled (the fault-tolerance soak).
soak: build
	$(RUN) python bench/soak.py --sim-seconds 3600 --json bench/results/soak.json

demo: build
	$(RUN) python -m fadm_control.experiment

# The cellular conveyor in one process (issue 16): the sorter on a 32x32 table; CONVEYOR_ARGS adds to it.
conveyor: build
	$(RUN) ros2 run fadm_control conveyor --table 32x32 --pitch 0.15 --in-feeds 4 --out-feeds 12 \
		--rate 10000 --seconds 300 --seed 1 --json bench/results/conveyor.json \
		--png bench/results/conveyor.png --gif bench/results/conveyor.gif $(CONVEYOR_ARGS)

# The conveyor's safety campaign: >= 10^4 transits across seeds, with and without dead cells.
conveyor-campaign: build
	$(RUN) python bench/conveyor_campaign.py --transits 10000 --json bench/results/conveyor_campaign.json

clean:
	rm -rf $(WS)/build $(WS)/install $(WS)/log
