# physflow's single entry point. Every target installs what a fresh machine lacks, idempotently.
#   make demo      set everything up, then run the demo task (the rope task with the Panda in ManiSkill)
#   make test      set everything up (the docs tool too: a test renders the API reference), then run the test suite
#   make sim-demo  the simulator alone: the reference rope dragged across a table
#   make docs      the API reference, HTML from the docstrings (pdoc), in build/api/index.html
# Optional variables:
#   TORCH=<torch wheel file or requirement>   install this torch first, e.g. a CPU-only wheel on disk
#                  or "torch==2.13.0" where pip's configured sources hold a CPU build of it (a much
#                  smaller install than the CUDA one)
#   TORCH_INDEX=<package index URL>             or take torch from this index (PyTorch's CPU index)
#   Without either, pip's normal choice of torch is used.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
STAMP  := $(VENV)/.physflow-installed
TORCH ?=
TORCH_INDEX ?=
DOCS_STAMP := $(VENV)/.physflow-docs-installed
DEMO_ARGS ?=
TEST_ARGS ?=

.PHONY: setup system demo sim-demo test docs bench clean

setup: system $(STAMP)

system:
	@bash scripts/install_system.sh

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip setuptools wheel
ifneq ($(TORCH),)
	$(PIP) install -q "$(TORCH)"
else ifneq ($(TORCH_INDEX),)
	$(PIP) install -q torch --index-url "$(TORCH_INDEX)"
endif
	$(PIP) install -q -e ".[test]"
	@touch $(STAMP)

DEMO_CONFIG ?= tasks/configs/straighten_rope_panda.yaml

# --force: the demo replaces its own earlier run folder (never a folder physflow did not write)
demo: setup
	$(VENV)/bin/physflow run $(DEMO_CONFIG) --force $(DEMO_ARGS)

sim-demo: setup
	$(VENV)/bin/physflow demo

test: setup $(DOCS_STAMP)
	@PHYSFLOW_WITH_BROWSER=1 bash scripts/install_system.sh
	$(PY) -m pytest -n 2 --timeout 900 $(TEST_ARGS)

$(DOCS_STAMP): $(STAMP)
	$(PIP) install -q -e ".[docs]"
	@touch $(DOCS_STAMP)

docs: setup $(DOCS_STAMP)
	$(PY) scripts/api_docs.py --out build/api

bench: setup
	$(PY) benchmarks/sim_throughput.py --device cpu --backends warp,warp-gather,taichi,newton --batch 1,16 \
		--json benchmarks/results/sim_throughput_cpu.json

clean:
	rm -rf $(VENV) build *.egg-info
