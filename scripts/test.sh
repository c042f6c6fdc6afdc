#!/usr/bin/env bash
# The whole test suite: everything on Blender 5.0 (.venv), then the Blender tests again on 4.5 LTS
# (.venv-blender45) and 4.2 LTS (.venv-blender42).
# pytest exits 5 when it collects no tests; `set -e` turns that into a failure too.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup_env.sh
echo "== test suite on Blender 5.0 (.venv)"
.venv/bin/python -m pytest tests -q -p no:cacheprovider "$@"
echo "== Blender tests on Blender 4.5 LTS (.venv-blender45)"
.venv-blender45/bin/python -m pytest tests/blender -q -p no:cacheprovider "$@"
echo "== Blender tests on Blender 4.2 LTS (.venv-blender42)"
.venv-blender42/bin/python -m pytest tests/blender -q -p no:cacheprovider "$@"
echo "== all tests passed on Blender 5.0, 4.5 LTS and 4.2 LTS"
