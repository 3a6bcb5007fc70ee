#!/usr/bin/env bash
# Create .venv and install the package with its test, bench and docs extras.
# The CPU torch build is installed first and pinned (constraints.txt): a plain `torch`
# requirement with no torch installed would pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
fi
. .venv/bin/activate
python -m pip install -q --upgrade pip
python -m pip install -q -c constraints.txt torch
python -m pip install -q -c constraints.txt -e ".[test,bench,docs]"
