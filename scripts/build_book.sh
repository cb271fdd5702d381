#!/usr/bin/env bash
# Set up (scripts/setup.sh), then execute and build the book into book/_build/html.
# Open book/_build/html/index.html in a browser; it works offline.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
VENV=${EKM_VENV:-.venv}
"$VENV/bin/jupyter-book" build -W -n --keep-going book/ "$@"
echo "book: $(pwd)/book/_build/html/index.html"
