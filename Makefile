# The only two commands a newcomer needs: `make train` and `make test`.
# The first target run creates .venv and installs the project into it.

PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

ENV ?= cartpole_swingup
AGENT ?= sac
SEED ?= 0
SEEDS ?= 4
PRESET ?= cpu
STEPS ?=
RUN_DIR ?=
ARGS ?=
# make test: one pytest-xdist worker per core; TEST_WORKERS=0 runs the suite in one process.
TEST_WORKERS ?= auto

STEPS_FLAG := $(if $(STEPS),--total-steps $(STEPS),)
RUN_DIR_FLAG := $(if $(RUN_DIR),--run-dir $(RUN_DIR),)

.PHONY: install train resume sweep eval bench bench-peers bench-scaling test lint clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

train: $(STAMP)
	$(BIN)/jaxrl-stack train --env $(ENV) --agent $(AGENT) --seed $(SEED) --preset $(PRESET) $(STEPS_FLAG) $(RUN_DIR_FLAG) $(ARGS)

resume: $(STAMP)
	$(BIN)/jaxrl-stack train --resume $(RUN_DIR) $(ARGS)

sweep: $(STAMP)
	$(BIN)/jaxrl-stack sweep --seeds $(SEEDS) --env $(ENV) --agent $(AGENT) --seed $(SEED) --preset $(PRESET) $(STEPS_FLAG) $(RUN_DIR_FLAG) $(ARGS)

eval: $(STAMP)
	$(BIN)/jaxrl-stack eval --run-dir $(RUN_DIR) $(ARGS)

bench: $(STAMP)
	$(BIN)/python experiments/bench_loop.py $(ARGS)

bench-peers: $(STAMP)
	$(BIN)/python experiments/bench_peers.py $(ARGS)

bench-scaling: $(STAMP)
	$(BIN)/python experiments/bench_scaling.py --env $(ENV) --agent $(AGENT) --preset $(PRESET) $(ARGS)

test: $(STAMP)
	$(BIN)/python -m pytest tests -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder $(ARGS)

lint: $(STAMP)
	$(BIN)/python -m compileall -q jaxrl_stack envs experiments tests lab

clean:
	rm -rf $(VENV) runs .pytest_cache
