#!/usr/bin/env bash
# An environment for bench/plan_latency.py --mbrl only: mbrl-lib 0.2.0 pins gymnasium 0.26 and
# hydra 1.0, so it is installed with --no-deps beside the project's own packages (a .pth file
# adds .venv's site-packages), with just the modules its planner imports.
set -euo pipefail
cd "$(dirname "$0")/.."
[ -x .venv/bin/python ] || { echo "run 'make test' or 'make demo' first (needs .venv)"; exit 1; }
python3 -m venv bench/.venv-mbrl
site=$(.venv/bin/python -c "import site; print(site.getsitepackages()[0])")
echo "import site; site.addsitedir('$site')" > "$(bench/.venv-mbrl/bin/python -c "import site; print(site.getsitepackages()[0])")/gap-main.pth"
bench/.venv-mbrl/bin/pip install -q --no-deps mbrl==0.2.0 hydra-core==1.3.2 omegaconf==2.3.0 \
    antlr4-python3-runtime==4.9.3 pyyaml termcolor
echo "bench/.venv-mbrl ready"
