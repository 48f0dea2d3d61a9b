# physflow's single entry point. Every target installs what a fresh machine lacks, idempotently.
#   make demo      set everything up, then run the demo task (the rope task with the Panda in ManiSkill)
#   make test      set everything up, then run the test suite
#   make sim-demo  the simulator alone: the reference rope dragged across a table
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
STAMP  := $(VENV)/.physflow-installed
# A CPU build of torch that lies on this machine's disk keeps the install small; elsewhere
# pip's normal choice of torch is used.
TORCH_CPU_WHEEL := $(firstword $(wildcard /opt/wheels/torch-2.13.0+cpu-*.whl))
DEMO_ARGS ?=
TEST_ARGS ?=

.PHONY: setup system demo sim-demo test bench clean

setup: system $(STAMP)

system:
	@bash scripts/install_system.sh

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip setuptools wheel
ifneq ($(TORCH_CPU_WHEEL),)
	$(PIP) install -q "$(TORCH_CPU_WHEEL)"
endif
	$(PIP) install -q -e ".[test]"
	@touch $(STAMP)

DEMO_CONFIG ?= tasks/configs/straighten_rope_panda.yaml

demo: setup
	$(VENV)/bin/physflow run $(DEMO_CONFIG) $(DEMO_ARGS)

sim-demo: setup
	$(VENV)/bin/physflow demo

test: setup
	@PHYSFLOW_WITH_BROWSER=1 bash scripts/install_system.sh
	$(PY) -m pytest -n 2 --timeout 900 $(TEST_ARGS)

bench: setup
	$(PY) benchmarks/sim_throughput.py --device cpu --backends warp,warp-gather,taichi,newton --batch 1,16 \
		--json benchmarks/results/sim_throughput_cpu.json

clean:
	rm -rf $(VENV) build *.egg-info
