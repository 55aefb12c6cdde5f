#!/usr/bin/env bash
# The project's test command: lint, then the test suite (run inside the venv).
set -euo pipefail
cd "$(dirname "$0")/.."
ruff check krot_colmap tests scripts
python -m pytest -q
