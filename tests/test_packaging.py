"""The extension zip is built and validated by Blender's own tooling and contains no dev files."""
import sys
import zipfile
from pathlib import Path

import pytest

pytest.importorskip("bpy", reason="the extension tooling ships inside the bpy wheel")

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "scripts"))
import build_extension  # noqa: E402


def test_manifest_validates():
    build_extension.blender_ext("validate", REPO)  # raises BuildError with the tool's messages


def test_zip_has_the_add_on_and_no_dev_files(tmp_path):
    (zip_path,) = build_extension.build([], tmp_path, lean=True)
    names = zipfile.ZipFile(zip_path).namelist()
    for required in ("blender_manifest.toml", "__init__.py", "gesture_addon/__init__.py", "core/__init__.py"):
        assert required in names
    forbidden_prefixes = ("tests/", "scripts/", "docs/", ".git/", ".ci/", ".venv", "dist/", "out/")
    leaked = [n for n in names if n.startswith(forbidden_prefixes) or "__pycache__" in n or n.endswith(".pyc")]
    assert not leaked, leaked
    # the bundled models travel with the add-on; training state and evaluation-only models do not
    assert "checkpoints/diffusion/model.safetensors" in names and "checkpoints/flow/model.safetensors" in names
    assert "checkpoints/body/body_model.json" in names     # neck, head, clavicles, fingers (core.rig.body)
    assert not [n for n in names if "resume." in n or n.startswith("checkpoints/fgd/")]
    assert all(not n.startswith("/") and ".." not in n.split("/") for n in names)
    # the built zip must itself pass validation (what a user installs)
    build_extension.blender_ext("validate", zip_path)
