"""Failure cases: a clear error, {'CANCELLED'}, and the scene exactly as before."""
import sys
from pathlib import Path

import bpy
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import addon_helpers as h  # noqa: E402


@pytest.fixture
def keyed_rig(scene):
    """A Rigify meta-rig that already has an Action (which must survive failures untouched)."""
    rig = h.rigify_metarig()
    rig.pose.bones["upper_arm.L"].rotation_quaternion = (0.9, 0.1, 0.2, 0.0)
    rig.pose.bones["upper_arm.L"].keyframe_insert("rotation_quaternion", frame=1)
    return rig


def _fails(match, **kwargs):
    scene = bpy.context.scene
    before = h.scene_state(scene)
    with pytest.raises(RuntimeError, match=match):
        bpy.ops.anim.gesture_generate(**kwargs)
    assert h.scene_state(scene) == before


def test_no_strip(keyed_rig, monkeypatch, addon):
    h.use_double(monkeypatch, addon)
    _fails("no sound strip.*Add > Sound", armature=keyed_rig.name)


def test_unknown_strip_name(keyed_rig, monkeypatch, addon):
    h.use_double(monkeypatch, addon)
    _fails("sound strip 'nope' not found", armature=keyed_rig.name, strip="nope")


def test_no_armature(scene, monkeypatch, addon):
    h.use_double(monkeypatch, addon)
    _fails("no armature: select the rig")


def test_unknown_armature(scene, monkeypatch, addon):
    _fails("armature 'Ghost' not found", armature="Ghost")


def test_muted_strip(keyed_rig, monkeypatch, addon, tmp_path):
    h.needs_audaspace()
    h.use_double(monkeypatch, addon)
    strip = h.add_sound_strip(bpy.context.scene, h.write_wav(tmp_path / "s.wav", 1.0))
    strip.mute = True
    _fails("every sound strip is muted", armature=keyed_rig.name)
    _fails("is muted; unmute it", armature=keyed_rig.name, strip=strip.name)


def test_missing_sound_file(keyed_rig, monkeypatch, addon, tmp_path):
    h.needs_audaspace()
    h.use_double(monkeypatch, addon)
    wav = h.write_wav(tmp_path / "s.wav", 1.0)
    h.add_sound_strip(bpy.context.scene, wav)
    wav.unlink()
    _fails("sound file of .* is missing.*Find Missing Files", armature=keyed_rig.name)


def test_corrupt_audio(keyed_rig, monkeypatch, addon, tmp_path):
    h.needs_audaspace()
    h.use_double(monkeypatch, addon)
    wav = h.write_wav(tmp_path / "s.wav", 1.0)
    h.add_sound_strip(bpy.context.scene, wav)
    wav.write_bytes(b"RIFF\x00\x00\x00\x00WAVEjunk" + bytes(range(256)) * 4)
    _fails("cannot read the speech", armature=keyed_rig.name)


def test_rig_without_mappable_bones(scene, monkeypatch, addon, tmp_path):
    h.needs_audaspace()
    h.use_double(monkeypatch, addon)
    bpy.ops.object.armature_add()
    rig = bpy.context.active_object
    h.add_sound_strip(scene, h.write_wav(tmp_path / "s.wav", 1.0))
    _fails("no bone of .* could be matched.*bone mapping", armature=rig.name)


def test_broken_checkpoint(keyed_rig, addon, tmp_path):
    """The real loader on a damaged file (no test double)."""
    h.needs_audaspace()
    h.add_sound_strip(bpy.context.scene, h.write_wav(tmp_path / "s.wav", 1.0))
    broken = tmp_path / "model.safetensors"
    broken.write_bytes(b"not a checkpoint at all")
    _fails("cannot read checkpoint|damaged", armature=keyed_rig.name, checkpoint=str(broken))


def test_missing_checkpoint(keyed_rig, addon, tmp_path):
    h.needs_audaspace()
    h.add_sound_strip(bpy.context.scene, h.write_wav(tmp_path / "s.wav", 1.0))
    _fails("checkpoint not found", armature=keyed_rig.name, checkpoint=str(tmp_path / "none.safetensors"))


def test_failure_while_writing_removes_everything(keyed_rig, monkeypatch, addon, tmp_path):
    """An error in the middle of writing keys leaves no half-written Action behind."""
    h.needs_audaspace()
    import importlib

    h.use_double(monkeypatch, addon)
    h.add_sound_strip(bpy.context.scene, h.write_wav(tmp_path / "s.wav", 1.0))
    keyframes = importlib.import_module(f"{addon.__name__}.gesture_addon.keyframes")
    calls = {"n": 0}
    original = keyframes.write_curves

    def flaky(*args):   # the third bone's channel
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("disk full")
        original(*args)

    monkeypatch.setattr(keyframes, "write_curves", flaky)
    before = h.scene_state(bpy.context.scene)
    with pytest.raises(RuntimeError, match="disk full"):
        bpy.ops.anim.gesture_generate(armature=keyed_rig.name)
    assert h.scene_state(bpy.context.scene) == before
