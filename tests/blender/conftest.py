import sys
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy", reason="Blender tests need the bpy module (.venv or .venv-blender42)")

sys.path.insert(0, str(Path(__file__).resolve().parent))
import addon_helpers  # noqa: E402


@pytest.fixture(scope="module")
def addon():
    """The working tree installed and enabled as an extension (see addon_helpers)."""
    return addon_helpers.enable_addon()


@pytest.fixture
def scene(addon):
    """A fresh empty file for each test: nothing leaks between tests."""
    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy.context.scene
