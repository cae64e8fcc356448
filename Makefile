# One entry point: `make demo` runs the main job, `make test` the test suite.
# Both set up .venv first; set-up reruns only when its inputs change.
SHELL := /bin/bash
VENV := .venv
STAMP := $(VENV)/.setup-done
SETUP_INPUTS := pyproject.toml $(wildcard scripts/*.sh) $(wildcard msgs_schema/ddpg_ros_msgs/*.* msgs_schema/ddpg_ros_msgs/msg/*.msg)
PYTEST_ARGS ?=
# Three pytest-xdist workers on two cores: most of a ROS test is waiting for processes. The whole
# suite took 17.3 min in one process and 5.3 min in three here (AMD EPYC, 2 cores); a test file
# stays on one worker (--dist loadfile), so its module fixtures run once.
TEST_WORKERS ?= 3

.PHONY: setup test test-quick demo clean

# The ament layout (links to the console scripts and launch files) is redone every time: it
# takes milliseconds, and a launch file added since the last set-up is then installed too.
setup: $(STAMP)
	@bash scripts/install_ament.sh

$(STAMP): $(SETUP_INPUTS)
	bash scripts/setup.sh
	touch $@

test: setup
	$(VENV)/bin/python -m pytest -n $(TEST_WORKERS) --dist loadfile $(PYTEST_ARGS)

# The edit-test loop: everything but the learning runs and the tests that start node processes
# (the markers are set in tests/conftest.py).
test-quick: setup
	$(VENV)/bin/python -m pytest -n $(TEST_WORKERS) --dist loadfile -m "not slow and not ros" $(PYTEST_ARGS)

# The closed loop: sim_node (lockstep) -> policy_node (exploring, hot-reloading) -> recorder
# -> trainer bags --watch -> a new actor every few hundred updates. ENV picks the env,
# ROBOTS=N makes it a fleet (N loops in /robot1 .. /robotN, one recorder, one trainer),
# DEMO_ARGS passes more options to demo/run.py (e.g. DEMO_ARGS="--time-limit 600").
ENV ?= Pendulum-v1
ROBOTS ?=
DEMO_ARGS ?=
demo: setup
	$(VENV)/bin/python -m demo --env $(ENV) $(if $(ROBOTS),--robots $(ROBOTS)) $(DEMO_ARGS)

clean:
	rm -rf $(VENV) build runs
