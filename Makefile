# Two entry points: `make demo` and `make test`. Both set up everything first.
PYTHON ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup demo test bench clean-venv

# Debian packages: libusb-1.0-0 (open3d imports it), libgomp1 (numba OpenMP threads), mesa-vulkan-drivers (headless rerun screenshots).
setup: $(STAMP)

$(STAMP): pyproject.toml
	@bash tools/setup_system.sh
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[test]"
	@touch $(STAMP)

demo: setup
	$(BIN)/sgm-odometry demo

test: setup
	$(BIN)/python -m pytest -q

clean-venv:
	rm -rf $(VENV)
