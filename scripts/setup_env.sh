#!/usr/bin/env bash
# Create (or reuse) the three pinned environments:
#   .venv            Blender 5.0 as a Python module + torch: the main environment
#   .venv-blender42  Blender 4.2 LTS as a Python module: the compatibility run
#   .venv-blender45  Blender 4.5 LTS as a Python module: the compatibility run
# An environment is rebuilt only when its requirements files change.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON="${PYTHON:-}"
if [[ -z "$PYTHON" ]]; then
  for candidate in python3.11 python3; do
    if command -v "$candidate" >/dev/null && "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
      PYTHON="$candidate"; break
    fi
  done
fi
if [[ -z "$PYTHON" ]]; then
  echo "error: Python 3.11 is required (the bpy wheels exist only for 3.11). Set PYTHON=/path/to/python3.11." >&2
  exit 1
fi

ensure_env() {  # ensure_env DIR REQUIREMENTS
  local dir="$1" req="$2" stamp="$1/.requirements-stamp"
  local want
  # the files this environment installs from (not the platform-zip pins, which no venv uses)
  want="$(cat "$req" requirements/common.txt requirements/wavlm.txt | sha256sum | cut -d" " -f1)"
  if [[ -f "$stamp" && "$(cat "$stamp")" == "$want" ]]; then
    echo "== $dir is up to date ($req)"
    return
  fi
  echo "== installing $req into $dir (the first run downloads Blender as a Python module, ~400 MB)"
  [[ -x "$dir/bin/python" ]] || "$PYTHON" -m venv "$dir"
  "$dir/bin/python" -m pip install --quiet -r "$req"
  echo "$want" > "$stamp"
  echo "== $dir ready: $("$dir/bin/python" -c 'import bpy, torch; print("Blender", bpy.app.version_string, "| torch", torch.__version__)' 2>/dev/null | tail -1)"
}

ensure_env .venv requirements/blender50.txt
ensure_env .venv-blender42 requirements/blender42.txt
ensure_env .venv-blender45 requirements/blender45.txt
