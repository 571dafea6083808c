#!/usr/bin/env bash
# Install (into .venv) and run the headless end-to-end demo.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh test,tools
exec .venv/bin/cdmp demo "$@"
