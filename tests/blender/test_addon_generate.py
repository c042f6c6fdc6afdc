"""Generate from a sound strip onto real rigs (Rigify meta-rig, ZEGGS/Bandai/Mixamo BVH imports)."""
import importlib

import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import addon_helpers as h  # noqa: E402
from addon_helpers import shared_path  # noqa: E402


def _curves(addon, obj):
    return h.generated_curves(obj)


def _mapped(addon, obj):
    gen = importlib.import_module(f"{addon.__name__}.gesture_addon.generate")
    rig = importlib.import_module(f"{addon.__name__}.gesture_addon.rig")
    return rig.mapping_for(obj, gen.model_skeleton())


def _check_generated(addon, obj, strip, expect_bones=4):
    action = h.generated_action(obj)
    assert action is not None and action.name.startswith(strip.name)
    curves = _curves(addon, obj)
    mapping = _mapped(addon, obj)
    assert len(mapping) >= expect_bones
    keyed = {c.data_path.split('"')[1] for c in curves}
    assert set(mapping.values()) <= keyed  # every mapped bone has F-curves
    first, last = strip.frame_final_start, strip.frame_final_end - 1
    for curve in curves:
        co = np.zeros(2 * len(curve.keyframe_points))
        curve.keyframe_points.foreach_get("co", co)
        frames, values = co[0::2], co[1::2]
        assert frames[0] == first and frames[-1] == last and len(frames) <= last - first + 1
        assert np.isfinite(values).all()
    moving = [c for c in curves if np.ptp(h.played(c, first, last)) > 1e-3]
    assert len(moving) >= len(mapping)
    # groups: one per bone
    assert all(c.group is not None and c.group.name == c.data_path.split('"')[1] for c in curves)
    return curves


def test_rigify_metarig_from_sound_strip(scene, addon, monkeypatch, tmp_path):
    h.needs_audaspace()
    h.use_double(monkeypatch, addon)
    rig = h.rigify_metarig()
    wav = h.write_wav(tmp_path / "speech.wav", seconds=2.5)
    strip = h.add_sound_strip(scene, wav, frame_start=7)
    strip.frame_offset_start = 5
    strip.frame_offset_end = 3
    scene.gesture.body_parts = "ALL"
    result = bpy.ops.anim.gesture_generate(armature=rig.name)
    assert result == {"FINISHED"}
    curves = _check_generated(addon, rig, strip)
    # the meta-rig's bones are quaternion: four channels each
    paths = {c.data_path for c in curves}
    assert 'pose.bones["upper_arm.L"].rotation_quaternion' in paths
    assert 'pose.bones["spine"].rotation_quaternion' in paths
    q = np.array([h.played(c, strip.frame_final_start, strip.frame_final_end - 1) for c in curves
                  if c.data_path == 'pose.bones["forearm.R"].rotation_quaternion'])
    dots = np.sum(q[:, 1:] * q[:, :-1], axis=0)
    assert (dots > 0).all()  # hemisphere-continuous quaternions


def test_zeggs_rig_world_orientations_match_generator_fk(scene, addon, monkeypatch, tmp_path):
    h.needs_audaspace()
    double = h.use_double(monkeypatch, addon)
    rig = h.import_bvh(shared_path("zeggs", "067_Speech_2_x_1_0.bvh"), frame_start=1, use_fps_scale=False,
                       update_scene_fps=False, update_scene_duration=False)
    previous = rig.animation_data.action
    scene.render.fps, scene.render.fps_base = 20, 1.0
    wav = h.write_wav(tmp_path / "speech.wav", seconds=3.0)
    strip = h.add_sound_strip(scene, wav, frame_start=1)
    scene.gesture.body_parts = "ALL"
    scene.gesture.pause_calm, scene.gesture.emphasis = 0.25, 0.75
    scene.gesture.follow_keys = False   # the imported clip is the rig's own motion, not poses to pass through
    pipeline = importlib.import_module(f"{addon.__name__}.core.pipeline.generate")
    rhythms = []
    rhythm_map = pipeline.rhythm_map
    monkeypatch.setattr(pipeline, "rhythm_map", lambda *a, **k: rhythms.append(a[3:5]) or rhythm_map(*a, **k))
    assert bpy.ops.anim.gesture_generate(armature=rig.name, seed=3) == {"FINISHED"}
    assert rhythms[-1] == (0.25, 0.75)  # the panel's rhythm
    assert rig.animation_data.action is not previous
    assert previous.name in {s.action.name for t in rig.animation_data.nla_tracks for s in t.strips}
    _check_generated(addon, rig, strip)
    assert double.calls[-1]["seed"] == 3
    # generator output after FK, converted to Blender's z-up world. Compared as rotation since the
    # first compared frame: the model's rest (identity rotations, arms along +y) and the rig's rest
    # (T-pose) differ by the rest alignment, which cancels in P(t) P(t0)^-1 = A G(t) G(t0)^-1 A^T.
    core_skeleton = importlib.import_module(f"{addon.__name__}.core.motion.skeleton")
    rc = importlib.import_module(f"{addon.__name__}.gesture_addon.rig_channels")
    audio = importlib.import_module(f"{addon.__name__}.gesture_addon.sound").SoundStripAudio.from_strip(scene, strip).audio
    motion = pipeline.generate(double, audio, seed=3, pause_calm=0.25, emphasis=0.75)[0]
    _, g = core_skeleton.fk(motion)
    from scipy.spatial.transform import Rotation
    a = rc.Y_UP_TO_Z_UP
    # inside the full-strength part of the strip (it blends in and out over 0.5 s at its edges, and
    # the hips ease from the rig's pose over 0.5 s more: core.rig.legs.settle_hips)
    frames = [20, 25, 30, 35, motion.num_frames - 21]
    worst = 0.0
    for name in motion.skeleton.names:
        j = motion.skeleton.names.index(name)
        world = []
        for k in frames:
            scene.frame_set(strip.frame_final_start + k)
            m = np.array(rig.matrix_world) @ np.array(rig.pose.bones[name].matrix)
            u, _, vt = np.linalg.svd(m[:3, :3])
            world.append(u @ vt)
        for n, k in enumerate(frames[1:], start=1):
            got = world[n] @ world[0].T
            want = a @ Rotation.from_quat(g[k, j]).as_matrix() @ Rotation.from_quat(g[frames[0], j]).as_matrix().T @ a.T
            worst = max(worst, Rotation.from_matrix(got.T @ want).magnitude())
    # reduced keys (default): each bone within 0.5 degrees, two poses compared, chains of <= 5 bones
    assert np.degrees(worst) < 2 * 5 * 0.5


@pytest.mark.parametrize("clip, expect", [
    (("bandai", "dataset-1_bye_normal_001.bvh"), {"LeftArm": "UpperArm_L", "Spine3": "Chest"}),
    (("retarget", "Joe", "Walk-In-Circle.bvh"), {"LeftArm": "mixamorig7:LeftArm", "Spine3": "mixamorig7:Spine2"}),
])
def test_bvh_rigs(scene, addon, monkeypatch, tmp_path, clip, expect):
    h.needs_audaspace()
    h.use_double(monkeypatch, addon)
    rig = h.import_bvh(shared_path(*clip), frame_start=1, update_scene_fps=False, update_scene_duration=False)
    for name, bone in expect.items():
        assert _mapped(addon, rig)[name] == bone
    wav = h.write_wav(tmp_path / "speech.wav", seconds=2.0)
    strip = h.add_sound_strip(scene, wav, frame_start=30)
    assert bpy.ops.anim.gesture_generate(armature=rig.name) == {"FINISHED"}
    curves = _check_generated(addon, rig, strip)
    assert any("rotation_euler" in c.data_path for c in curves)  # BVH import keeps native euler orders


def test_generated_rigify_rig_moves_its_deform_bones(scene, addon, monkeypatch, tmp_path):
    """A rig generated by Rigify: FK controls are keyed, the arms are switched to FK in the new
    Action (IK_FK = 1), and the deform bones the mesh follows actually move."""
    h.needs_audaspace()
    h.use_double(monkeypatch, addon)
    h.rigify_metarig()
    bpy.ops.pose.rigify_generate()
    rig = bpy.context.active_object
    mapping = _mapped(addon, rig)
    assert mapping["LeftArm"] == "upper_arm_fk.L" and mapping["Spine3"] == "spine_fk.003"
    assert mapping["Hips"] == "torso"
    strip = h.add_sound_strip(scene, h.write_wav(tmp_path / "s.wav", 1.5), frame_start=1)
    assert bpy.ops.anim.gesture_generate(armature=rig.name) == {"FINISHED"}
    curves = {c.data_path: c for c in _curves(addon, rig)}
    assert curves['pose.bones["upper_arm_parent.L"]["IK_FK"]'].evaluate(5) == 1.0
    positions = []
    for f in (strip.frame_final_start, strip.frame_final_start + 12, strip.frame_final_start + 24):
        scene.frame_set(f)
        positions.append(np.array(rig.pose.bones["DEF-forearm.L"].matrix.translation))
    assert np.ptp(np.array(positions), axis=0).max() > 1e-3
