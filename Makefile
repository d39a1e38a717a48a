# Two commands on a fresh machine: `make up` (set up, run the system) and `make test` (set up, test).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# The Debian packages the ROS and browser tests need (python3-venv too), checked or installed first,
# again only when their list changes.
SYSTEM := $(VENV)/.system-packages
# torch: the CPU wheel, installed first so that nothing pulls in the CUDA one (requirements.lock pins it
# too). This project's machines find it; elsewhere: make test TORCH_INDEX=https://download.pytorch.org/whl/cpu
TORCH := torch==2.13.0+cpu
TORCH_INDEX ?=

.PHONY: up test test-all setup clean

# The exact pins of requirements.lock for every extra (pyproject.toml has the ranges).
$(STAMP): pyproject.toml requirements.lock
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q $(if $(TORCH_INDEX),--extra-index-url $(TORCH_INDEX)) $(TORCH)
	$(BIN)/pip install -q -c requirements.lock -e '.[all,test]'
	touch $(STAMP)

$(SYSTEM): .ci/system-packages.txt .ci/system-packages
	.ci/system-packages
	mkdir -p $(VENV) && touch $(SYSTEM)

setup: $(STAMP)

up: $(STAMP)
	$(BIN)/rlnav up

# RLNAV_REQUIRE_SYSTEM: a ROS or browser test that skips fails instead (its packages were promised).
test: $(SYSTEM) $(STAMP)
	RLNAV_REQUIRE_SYSTEM=1 $(BIN)/python -m pytest -q

# The long tests too (training, soak, faults), as CI runs them.
test-all: $(SYSTEM) $(STAMP)
	RLNAV_REQUIRE_SYSTEM=1 $(BIN)/python -m pytest -q -m ''

clean:
	rm -rf $(VENV)
