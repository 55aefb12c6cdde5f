#!/usr/bin/env bash
# The project's test command: lint, then the test suite, in the project's venv.
set -euo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
ruff check krot_colmap tests scripts
python -m pytest -q
