import pytest

bpy = pytest.importorskip("bpy", reason="Blender tests need the bpy module (.venv or .venv-blender42)")


@pytest.fixture
def empty_scene():
    """A fresh empty file for each test: nothing leaks between tests."""
    bpy.ops.wm.read_homefile(use_empty=True)
    yield bpy.context.scene
