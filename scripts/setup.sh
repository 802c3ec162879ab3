#!/usr/bin/env bash
# Create .venv and install torchik with its test, benchmark, Ray, GP-baseline, numba, viewer and docs extras (the Ray
# study backend's tests run on a real local Ray instance; GPyTorch fits the GP baseline; tests/test_docs.py
# builds the documentation site with MkDocs; tests/test_viz_browser.py drives the system's Chromium through
# Playwright, which is told never to download browsers of its own).
# The CPU build of torch is installed first so that the permissive torch range in
# pyproject.toml is already satisfied and no multi-GB CUDA build is downloaded.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet "torch==${TORCH_VERSION:-2.13.0}"
PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 .venv/bin/python -m pip install --quiet -e ".[test,bench,ray,gp,fast,viz,docs]"
