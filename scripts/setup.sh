#!/usr/bin/env bash
# Set up a virtual environment with the project and what its tests need (dev and docs extras).
#
#   VENV         where to create it                     (default: .venv)
#   PYTHON       the interpreter to build it from       (default: python3)
#   TORCH_SPEC   the torch requirement installed first  (default: torch==2.13.0, the CPU wheel
#                on the project's machines; elsewhere e.g. TORCH_SPEC=torch and
#                TORCH_PIP_ARGS="--index-url <your CPU or CUDA wheel index>")
#   EXTRAS       the optional dependency groups         (default: dev,docs,notebooks,bayes,ray:
#                the tests, the tutorials (with Jupyter's widgets), the documentation site,
#                ArviZ and Ray (the test run drives a small sweep on a local Ray instance);
#                the package itself needs none)
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}
TORCH_SPEC=${TORCH_SPEC:-torch==2.13.0}
EXTRAS=${EXTRAS:-dev,docs,notebooks,bayes,ray}
if [ ! -x "$VENV/bin/python" ]; then
    "$PYTHON" -m venv "$VENV"
fi
# torch first and explicitly: an unpinned torch would pull a multi-GB CUDA build
# shellcheck disable=SC2086
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check ${TORCH_PIP_ARGS:-} "$TORCH_SPEC"
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check -e ".[${EXTRAS}]"
# compile the engine's numba kernels now (cached on disk), not on the first log-likelihood
"$VENV/bin/python" -c "import pgm.kernels; pgm.kernels.warm_up()"
if ! command -v dot >/dev/null 2>&1; then
    echo "note: Graphviz's 'dot' is not installed; 'pgm render' to PNG/SVG and the rendering" \
         "tests need it (Debian/Ubuntu: apt-get install graphviz)" >&2
fi
