"""Build and validate the extension zip with the Blender extension tooling inside the bpy wheel."""
import importlib.util
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def blender_ext_cli() -> Path:
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("the bpy module is not installed in this interpreter")
    root = Path(list(spec.submodule_search_locations)[0])
    found = sorted(root.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise RuntimeError(f"blender_ext.py not found under {root}")
    return found[0]


def run_cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(blender_ext_cli()), *args],
                          capture_output=True, text=True, cwd=REPO)


def build_zip(output_dir: Path) -> Path:
    output_dir.mkdir(parents=True, exist_ok=True)
    result = run_cli("build", "--source-dir", str(REPO), "--output-dir", str(output_dir))
    if result.returncode != 0:
        raise RuntimeError(f"extension build failed:\n{result.stdout}\n{result.stderr}")
    zips = list(output_dir.glob("gesture_addon-*.zip"))
    assert len(zips) == 1, zips
    return zips[0]
