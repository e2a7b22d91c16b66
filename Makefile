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

# Until the planning stage lands, the demo collects a small dataset and draws the tasks.
demo: out/demo/blocks/metadata.json out/demo/tasks.png
	@echo "demo: dataset in out/demo/blocks, task picture in out/demo/tasks.png"

out/demo/blocks/metadata.json: $(STAMP)
	$(VENV)/bin/gap collect blocks --episodes 40 --steps 50 --workers 2 --seed 0 --out out/demo/blocks --force

out/demo/tasks.png: $(STAMP)
	$(VENV)/bin/gap show --out out/demo/tasks.png

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests bench
	$(VENV)/bin/ruff format --check src tests bench

test: lint
	$(PY) -m pytest

clean:
	rm -rf $(VENV) out
