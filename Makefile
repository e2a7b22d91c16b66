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

# The quick reproduction: data, GAP and Standard on both scenes, the theorem study,
# Experiments 1 and 2, `gap diagnose` on Tasks 1-4, then reproduce/quick/report.md
# (Experiment 3, the video models, is left to `gap reproduce --preset quick`: 25 min more).
# Resumes where it stopped.
demo: $(STAMP)
	$(VENV)/bin/gap reproduce --preset quick --no-video --out reproduce/quick

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests bench scripts
	$(VENV)/bin/ruff format --check src tests bench scripts

test: lint
	$(PY) -m pytest

clean:
	rm -rf $(VENV) out
