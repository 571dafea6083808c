#!/usr/bin/env bash
# Install (into .venv) and run the whole test suite: lint (ruff, the import layers), then pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh test,tools
.venv/bin/ruff check .
.venv/bin/lint-imports --no-cache  # the layers contract in pyproject.toml
exec .venv/bin/python -m pytest "$@"
