# Two commands: `make demo` and `make test`. Both set everything up on first run.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: setup demo test lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/setup.sh
	bash scripts/setup.sh
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/gap collect blocks --episodes 20 --steps 50 --workers 2 --seed 0 --out out/demo/blocks --force
	$(VENV)/bin/gap show --out out/demo/tasks.png
	@echo "demo: wrote out/demo/blocks (dataset) and out/demo/tasks.png"

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests bench
	$(VENV)/bin/ruff format --check src tests bench

test: lint
	$(PY) -m pytest

clean:
	rm -rf $(VENV) out
