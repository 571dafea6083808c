#!/usr/bin/env bash
# Install (into .venv) and run the whole test suite: lint, then pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh test,tools
.venv/bin/ruff check .
exec .venv/bin/python -m pytest "$@"
