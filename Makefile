# fusionrl: the two commands of the quick start are `make run` and `make test`.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed

.PHONY: run test test-unit test-integration cluster-image cluster-test swarm-test bench lint clean

# torch first where PyPI would give a CPU-only machine its multi-GB CUDA build: scripts/torch-index.py
# prints the arguments of a torch-only install from PyTorch's CPU index, or nothing (a GPU, a local
# wheel of the pin, torch installed, not Linux; FUSION_TORCH_INDEX=pypi|URL decides instead), and
# its reason in one line (docs/developers.md, Installing)
$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	@torch_args="$$($(BIN)/python scripts/torch-index.py)" || exit 1; \
	if [ -n "$$torch_args" ]; then \
	  echo "$(BIN)/pip install --quiet $$torch_args"; \
	  $(BIN)/pip install --quiet $$torch_args || exit 1; \
	fi
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

## make run: the main job on the embedded default (one machine, every process local)
run: $(STAMP)
	$(BIN)/fusion train

## make test: the whole suite (unit + integration over loopback zenoh)
test: $(STAMP)
	$(BIN)/pytest -q

test-unit: $(STAMP)
	$(BIN)/pytest -q -m "not integration and not netns and not cluster and not swarm"

test-integration: $(STAMP)
	$(BIN)/pytest -q -m "integration or netns"

## make cluster-image: the fusionrl:cpu image where no registry is reachable (deploy/build-image.sh)
cluster-image: $(STAMP)
	bash deploy/engine.sh
	bash deploy/build-image.sh

## make cluster-test: docker-compose.yml on a real engine: up, scale, faults, resume, the budget's
## end, cleanup (tests/cluster; installs and starts the engine when needed)
cluster-test: cluster-image
	$(BIN)/pytest -q -s -m cluster -p no:cacheprovider --timeout 1500 tests/cluster

## make swarm-test: deploy/stack.yml on a Docker Swarm of three machines made here (a network
## namespace and a dockerd each): deploy, scale, a node lost and back, the budget's end, teardown
## (tests/swarm; needs root)
swarm-test: cluster-image
	$(BIN)/pytest -q -s -m swarm -p no:cacheprovider --timeout 1800 tests/swarm

## make bench: every benchmark, figures printed
bench: $(STAMP)
	$(BIN)/fusion bench env
	$(BIN)/fusion bench learner
	$(BIN)/fusion bench replay
	$(BIN)/fusion bench wire

## make lint: ruff check and ruff format --check over the whole tree, mypy over fusionrl/ (.ci/run
## runs it before make test)
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy fusionrl

clean:
	rm -rf $(VENV) build *.egg-info
