# One entry point: `make demo` runs the main job, `make test` the test suite.
# Both set up .venv first; set-up reruns only when its inputs change.
SHELL := /bin/bash
VENV := .venv
STAMP := $(VENV)/.setup-done
SETUP_INPUTS := pyproject.toml $(wildcard scripts/*.sh) $(wildcard msgs_schema/*.* msgs_schema/msg/*.msg)
PYTEST_ARGS ?=

.PHONY: setup test demo clean

setup: $(STAMP)

$(STAMP): $(SETUP_INPUTS)
	bash scripts/setup.sh
	touch $@

test: setup
	$(VENV)/bin/python -m pytest $(PYTEST_ARGS)

demo: setup
	$(VENV)/bin/trainer gym --env Pendulum-v1 --steps 15000 --eval-every 2500 --eval-episodes 5 \
		--seed 0 --out runs/demo --overwrite

clean:
	rm -rf $(VENV) build runs
