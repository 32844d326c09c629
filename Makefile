# Two commands set everything up on a fresh Debian machine (as root) and run:
#   make demo   - the main job on the example scene
#   make test   - the whole test suite (a line per test file as it runs, then what was skipped or failed)
#   make test-quick - the tests that run in-process on arrays and files (minutes): run them first
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-quick setup clean

setup: $(STAMP)

$(STAMP): requirements.txt requirements-dev.txt setup.cfg pyproject.toml Makefile
	@# OSMesa for the thumbnails; Slurm for the farm tests (a one-node test cluster).
	@if ! ldconfig -p | grep -q libOSMesa || ! command -v sbatch >/dev/null; then \
		apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends libosmesa6 \
			slurm-wlm munge; \
	fi
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements-dev.txt
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	@# The lab (matfuse_lab/) is not installed with the plug-in: this checkout's .venv finds it here.
	$(BIN)/python -c "import site, pathlib; pathlib.Path(site.getsitepackages()[0], 'matfuse-lab-checkout.pth').write_text('$(CURDIR)\n')"
	@# Khronos' glTF-Validator for the tests (npm's registry); without npm those tests say so and skip.
	@if command -v npm >/dev/null; then \
		npm install --silent --no-audit --no-fund --prefix $(VENV)/node gltf-validator@2.0.0-dev.3.10; \
	else echo "npm not found: the glTF-Validator tests will be skipped"; fi
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/matfuse-usd requests examples/scene.usda
	$(BIN)/matfuse-usd generate examples/scene.usda --out out/demo
	$(BIN)/matfuse-usd preview out/demo/scene.usda --out out/demo/preview.png
	@echo "open out/demo/scene.usda in any USD reader; thumbnail: out/demo/scene_thumbnail.png, sheet: out/demo/preview.png"

test: $(STAMP)
	$(BIN)/python -m pytest -ra --durations=15 tests

test-quick: $(STAMP)
	$(BIN)/python -m pytest -ra -m "not end_to_end" tests

clean:
	rm -rf $(VENV) out build *.egg-info
