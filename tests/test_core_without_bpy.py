"""core must import and run in a plain interpreter where bpy cannot be imported."""
import subprocess
import sys

from conftest import REPO

# Importing every core module with bpy made unimportable proves none of them needs Blender.
SCRIPT = r"""
import importlib, pkgutil, sys
class BlockBpy:
    def find_spec(self, name, path=None, target=None):
        if name == "bpy" or name.startswith(("bpy.", "bmesh", "mathutils")):
            raise ImportError("bpy is blocked in this test")
sys.meta_path.insert(0, BlockBpy())
import core
names = [m.name for m in pkgutil.walk_packages(core.__path__, "core.") if not m.name.endswith("__main__")]
for name in names:
    importlib.import_module(name)
assert "bpy" not in sys.modules
print(len(names))
"""


def test_every_core_module_imports_without_bpy():
    result = subprocess.run([sys.executable, "-c", SCRIPT], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert int(result.stdout.strip()) >= 4


def test_cli_help_runs_without_bpy():
    result = subprocess.run([sys.executable, "-m", "core", "--help"], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0 and "generate" in result.stdout
