#!/usr/bin/env bash
# Set up (venv + install) and run the default test suite (slow tests excluded).
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh
.venv/bin/python -m ruff check amb_env detectors agents scripts tests
.venv/bin/python -m mypy
exec .venv/bin/python -m pytest -m "not slow" -q "$@"
