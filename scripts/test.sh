#!/usr/bin/env bash
# Set up (scripts/setup.sh), then run the unit tests and execute every chapter of the book.
# Extra arguments go to the notebook run (CI passes --overwrite to keep the executed chapters
# for the book build, so each chapter runs once).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
VENV=${EKM_VENV:-.venv}
"$VENV/bin/python" -m pytest
"$VENV/bin/python" -m pytest --nbmake book/ "$@"
