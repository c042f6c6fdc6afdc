"""Keys written through the compat layer on every Blender version (no sound strip needed, so these
also run on the 4.2 wheel without Audaspace): rotation modes, takes on NLA."""
import importlib
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent))
import addon_helpers as h  # noqa: E402


def _mods(addon):
    get = lambda name: importlib.import_module(f"{addon.__name__}.gesture_addon.{name}")  # noqa: E731
    return get("job"), get("keyframes"), get("compat")


def _world_rotations(obj, names, frame):
    bpy.context.scene.frame_set(frame)
    out = []
    for name in names:
        m = np.array(obj.matrix_world) @ np.array(obj.pose.bones[name].matrix)
        u, _, vt = np.linalg.svd(m[:3, :3])
        out.append(u @ vt)
    return np.array(out)


@pytest.mark.parametrize("mode", ["QUATERNION", "XYZ", "ZXY", "AXIS_ANGLE"])
def test_rotation_modes_give_the_same_pose(scene, addon, monkeypatch, mode):
    """Whatever each bone's rotation mode, the evaluated pose is the same."""
    double = h.use_double(monkeypatch, addon)
    jobs, keyframes, _compat = _mods(addon)
    rig = h.rigify_metarig()
    rig.rotation_euler = (0.0, 0.0, 0.7)  # a turned object: the world transform is part of the maths
    results = jobs.run_job(h.make_job(addon, rig))
    _replace(keyframes, rig, "ref", results)
    names = list(results[0].channels)
    reference = [_world_rotations(rig, names, f) for f in (5, 20, 40)]
    for bone in rig.pose.bones:
        bone.rotation_mode = mode
    results = jobs.run_job(h.make_job(addon, rig))
    _replace(keyframes, rig, "other", results)
    # Euler channels close to gimbal lock are smoothed within gesture_addon.curves.EULER_SLACK_DEG of the
    # rotation (by design; the relaxed thumbs of the body model turn 84 degrees about y in XYZ)
    curves = importlib.import_module(f"{addon.__name__}.gesture_addon.curves")
    tolerance = np.radians(curves.EULER_SLACK_DEG) + 1e-4 if mode in curves.EULER_MODES else 1e-4
    for n, f in enumerate((5, 20, 40)):
        got = _world_rotations(rig, names, f)
        err = Rotation.from_matrix(np.einsum("bji,bjk->bik", got, reference[n])).magnitude().max()
        assert err < tolerance
    assert double.calls


def _replace(keyframes, rig, strip, results):
    """Replace placement, a key on every frame (the add-on's earlier behaviour), from frame 5."""
    options = keyframes.WriteOptions(placement="REPLACE", keys="EVERY_FRAME")
    labels = [f"take {n + 1}" for n in range(len(results))]
    return keyframes.write_result(rig, strip, 5, 24.0, results, labels, options).actions


def test_takes_go_to_nla_and_previous_action_is_kept(scene, addon, monkeypatch):
    h.use_double(monkeypatch, addon)
    jobs, keyframes, compat = _mods(addon)
    rig = h.rigify_metarig()
    rig.pose.bones["hand.L"].keyframe_insert("rotation_quaternion", frame=1)
    old = rig.animation_data.action
    results = jobs.run_job(h.make_job(addon, rig, takes=3))
    assert len(results) == 3
    actions = _replace(keyframes, rig, "speech", results)
    assert [a.name for a in actions] == ["speech take 1", "speech take 2", "speech take 3"]
    anim = rig.animation_data
    assert anim.action == actions[0]
    strips = {s.action.name: t for t in anim.nla_tracks for s in t.strips}
    assert set(strips) == {old.name, "speech take 2", "speech take 3"}
    assert all(t.mute for t in strips.values()) and old.use_fake_user
    # each take is a different sample
    a, b = (np.array([k.co[1] for k in compat.action_fcurves(x)[3].keyframe_points]) for x in actions[:2])
    assert not np.allclose(a, b)


@pytest.mark.parametrize("handles", ["AUTO_CLAMPED", "FREE"])
def test_what_a_curve_plays_is_read_from_its_keys_as_blender_evaluates_it(scene, addon, handles):
    """Regenerate Range reads the take's curves between keys from the keys themselves
    (keyframes._played): Bezier, linear and constant segments, and free handles long enough
    to overlap the next key (which Blender shortens), play what FCurve.evaluate plays."""
    keyframes = importlib.import_module(f"{addon.__name__}.gesture_addon.keyframes")
    obj = bpy.data.objects.new("holder", None)
    scene.collection.objects.link(obj)
    obj.keyframe_insert("location", index=0, frame=1)
    curve = keyframes.compat.action_fcurves(obj.animation_data.action)[0]
    rng = np.random.default_rng(1)
    points = curve.keyframe_points
    points.clear()
    frames = np.array([1.0, 4.0, 11.0, 13.0, 20.0, 30.0, 31.0])
    points.add(len(frames))
    points.foreach_set("co", np.stack([frames, rng.normal(size=len(frames))], 1).astype(np.float32).ravel())
    kinds = ["BEZIER", "BEZIER", "LINEAR", "BEZIER", "CONSTANT", "BEZIER", "BEZIER"]
    for point, kind in zip(points, kinds):
        point.interpolation = kind
        point.handle_left_type = point.handle_right_type = handles
    curve.update()
    if handles == "FREE":   # handles past the neighbouring keys: Blender shortens them when it plays
        for point in points:
            x, y = point.co
            point.handle_left = (x - 6.0, y + rng.normal())
            point.handle_right = (x + 6.0, y + rng.normal())
    at = np.linspace(1.0, 31.0, 241)
    keyed = keyframes._key_arrays(curve)
    played = keyframes._played([curve, curve], [keyed, keyed], [at, at[::7]])   # curves read at once
    expected = np.array([curve.evaluate(float(f)) for f in at])
    assert np.abs(played[0] - expected).max() < 1e-4 and np.array_equal(played[1], played[0][::7])
