# Amodal Harvest: `make demo` runs the main job, `make test` runs what CI runs.
VENV ?= .venv
PY := $(VENV)/bin/python
HARVEST := $(VENV)/bin/harvest
BUF := tools/buf/node_modules/.bin/buf
# The contract as last released; `buf breaking` compares schemas/ with it (see CHANGELOG.md).
PROTO_RELEASE := schemas/releases/harvest-v1-0.2.0.binpb
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
export YOLO_OFFLINE := 1
export YOLO_AUTOINSTALL := False

.PHONY: setup setup-runtime check test lint format demo bench proto clean help

help:  ## list targets
	@grep -E '^[a-z-]+:.*##' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  %-14s %s\n", $$1, $$2}'

SETUP_INPUTS := scripts/setup.sh $(wildcard requirements/*.txt) $(wildcard services/*/pyproject.toml)

# runtime: the services and every harvest command but training (no torch, no dev tools): what `make demo` needs
$(VENV)/.setup-runtime: $(SETUP_INPUTS)
	VENV=$(VENV) bash scripts/setup.sh runtime
	touch $@

# full: runtime + training on a CPU-sized torch + lint and test tools: what `make test` (CI) needs
$(VENV)/.setup-done: $(SETUP_INPUTS)
	VENV=$(VENV) bash scripts/setup.sh full
	touch $@ $(VENV)/.setup-runtime

setup-runtime: $(VENV)/.setup-runtime  ## create .venv with the services only (make demo runs this)
setup: $(VENV)/.setup-done  ## create .venv with everything: services, training, dev tools (apt packages too when root)

lint: setup  ## ruff, mypy (every package under services/), buf lint + buf breaking against the last release
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy
	@test -x $(BUF) || { echo "buf missing: npm ci --prefix tools/buf (make setup does it when npm exists)"; exit 1; }
	$(BUF) lint
	$(BUF) breaking --against $(PROTO_RELEASE)

format: setup  ## apply ruff fixes and formatting
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

# The fast tier: what a change should pass before it is pushed (under 3 minutes on 2 cores). Tests marked
# `slow` (rendering, training, subprocesses) or `integration` (several processes over Zenoh) wait for `make test`.
check: setup  ## ruff, mypy, and the unit tests (not slow, not integration): the fast tier
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy
	$(PY) -m pytest -q -m "not slow and not integration" -p no:cacheprovider

test: setup lint  ## lint, then the whole test suite (unit + integration across processes); what CI runs
	$(PY) -m pytest --durations=25

# The harvester picks a whole tree wider than one view: 12 fruits, the scan home, left, right (docs/demo.md).
# DEMO_ARGS adds or overrides run-tree flags, e.g. `make demo DEMO_ARGS="--views 3 --seed 4"`.
DEMO_ARGS ?=
demo: setup-runtime  ## the harvester picks a whole simulated tree, services as separate processes on loopback
	$(HARVEST) run-tree --trees 1 --fruits 12 --fruit-box wide --scan home,left,right --out runs/demo $(DEMO_ARGS)

bench: setup  ## benchmarks (ratios to a baseline measured in the same run)
	@$(PY) -m harvest_core.cpu
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

.PHONY: results
results: setup-runtime  ## write docs/results.md and the README's Measured table from the committed results in lab/
	$(PY) -m harvest_bringup.results_page

proto: setup  ## regenerate harvest.v1 python code from schemas/
	$(PY) -m grpc_tools.protoc -I schemas --python_out=services/core --pyi_out=services/core schemas/harvest/v1/*.proto

clean:  ## remove the venv and caches (keeps data/ and runs/)
	rm -rf $(VENV) .pytest_cache .ruff_cache
