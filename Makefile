# One entry point: `make demo` runs the main job, `make test` the test suite.
# Both set up .venv first; set-up reruns only when its inputs change.
SHELL := /bin/bash
VENV := .venv
STAMP := $(VENV)/.setup-done
SETUP_INPUTS := pyproject.toml $(wildcard scripts/*.sh) $(wildcard ddpg_ros_msgs/*.* ddpg_ros_msgs/msg/*.msg)
PYTEST_ARGS ?=

.PHONY: setup test demo clean

# The ament layout (links to the console scripts and launch files) is redone every time: it
# takes milliseconds, and a launch file added since the last set-up is then installed too.
setup: $(STAMP)
	@bash scripts/install_ament.sh

$(STAMP): $(SETUP_INPUTS)
	bash scripts/setup.sh
	touch $@

test: setup
	$(VENV)/bin/python -m pytest $(PYTEST_ARGS)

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
