# The two commands: `make demo` (the main job on the built-in simulated flight) and
# `make test` (the test suite). Each creates .venv and installs the package first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench clean

$(STAMP): pyproject.toml Makefile
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "Python >= 3.11 is required, found " + sys.version.split()[0])'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@# MAVProxy routes in one socket test. Without its dependencies: they would pull vtk and
	@# opencv-python, which overwrites our opencv-python-headless; as a headless router it
	@# needs only pymavlink and pyserial (a test extra).
	$(BIN)/python -m pip install --quiet --no-deps 'MAVProxy==1.8.75'
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/companion

test: $(STAMP)
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) build *.egg-info
