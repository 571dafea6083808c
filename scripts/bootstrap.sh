#!/usr/bin/env bash
# Create .venv (once) and install compliant-dmp into it, editable, with the extras named in $@.
# Re-runs are cheap: pip is only called again when pyproject.toml changed.
set -euo pipefail
cd "$(dirname "$0")/.."
extras="${1:-test}"
py="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
    "$py" -m venv .venv
    .venv/bin/python -m pip install --quiet --upgrade pip
fi
stamp=".venv/.installed-$(sha1sum pyproject.toml | cut -c1-12)-${extras//,/_}"
if [ ! -f "$stamp" ]; then
    .venv/bin/python -m pip install --quiet -e ".[${extras}]"
    touch "$stamp"
fi
