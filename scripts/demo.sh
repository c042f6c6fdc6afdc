#!/usr/bin/env bash
# The main job on bundled defaults: build a rig, load the bundled speech sample into a sound strip,
# generate gestures with the shipped model, save out/demo.blend and render out/demo_preview.mp4.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup_env.sh
echo "== running the demo (Blender 5.0 as a Python module)"
.venv/bin/python scripts/demo.py "$@"
