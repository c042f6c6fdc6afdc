"""Generated takes layered over the user's own animation, regenerate without pile-up, takes,
reduced keys and gimbal-safe Euler curves, all checked through the evaluated pose (no sound
strip needed: these run on the 4.2 wheel too)."""
import importlib
import sys
from pathlib import Path
from types import SimpleNamespace

import bpy
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent))
import addon_helpers as h  # noqa: E402

START, SECONDS, FPS = 60, 2.0, 24.0


def _mod(addon, name):
    return importlib.import_module(f"{addon.__name__}.{name}")


def _takes(addon, obj, takes=1, seed=0, legs="UNTOUCHED"):
    # legs untouched: the user's hand-keyed shin must keep playing (Planted legs would drive it)
    compute, rig, gen = (_mod(addon, f"gesture_addon.{n}") for n in ("job", "rig", "generate"))
    rest = rig.export_rest(obj)
    audio = (0.1 * np.random.default_rng(0).standard_normal(int(SECONDS * 16000))).astype(np.float32)
    job = compute.Job(audio=audio, frame_start=START, frame_count=int(SECONDS * FPS), scene_fps=FPS, rig=rest,
                      rotation_modes=rig.rotation_modes(obj, rest.names),
                      mapping=rig.mapping_for(obj, gen.model_skeleton()), takes=takes, seed=seed, legs=legs)
    return compute.run_job(job)


def _write(addon, obj, results, strip="speech", **options):
    keyframes = _mod(addon, "gesture_addon.keyframes")
    labels = [f"seed {n}" for n in range(len(results))]
    return keyframes.write_result(obj, strip, START, FPS, results, labels, keyframes.WriteOptions(**options))


def _pose(obj, frame):
    """Evaluated armature-space matrices of every pose bone at `frame`."""
    bpy.context.scene.frame_set(frame)
    return {b.name: np.array(b.matrix) for b in obj.pose.bones}


def _angle_deg(a, b):
    def rot(m):
        u, _, vt = np.linalg.svd(m[:3, :3])
        return Rotation.from_matrix(u @ vt)
    return float(np.degrees((rot(a) * rot(b).inv()).magnitude()))


def _user_animated_rig(scene):
    """A meta-rig an animator has keyed: a leg, the left arm (driven by the gestures too), a custom
    property and a constraint's influence, over the scene range 1-250."""
    scene.render.fps, scene.render.fps_base = int(FPS), 1.0
    scene.frame_start, scene.frame_end = 1, 250
    rig = h.rigify_metarig()
    shin, arm = rig.pose.bones["shin.L"], rig.pose.bones["upper_arm.L"]
    rig["mood"] = 0.0
    constraint = rig.pose.bones["hand.R"].constraints.new("COPY_ROTATION")
    constraint.target = rig
    constraint.subtarget = "shin.L"
    for frame, angle in zip((20, 60, 100, 150, 250), (0.2, 0.5, 1.0, 0.5, 0.0)):
        shin.rotation_quaternion = Rotation.from_rotvec([angle, 0, 0]).as_quat()[[3, 0, 1, 2]]
        shin.keyframe_insert("rotation_quaternion", frame=frame)
        arm.rotation_quaternion = Rotation.from_rotvec([0, 0.8 * angle, 0.3]).as_quat()[[3, 0, 1, 2]]
        arm.keyframe_insert("rotation_quaternion", frame=frame)
        rig["mood"] = angle
        rig.keyframe_insert('["mood"]', frame=frame)
        constraint.influence = angle
        constraint.keyframe_insert("influence", frame=frame)
    return rig


def _keys(addon, action):
    return sorted((c.data_path, c.array_index, [tuple(k.co) for k in c.keyframe_points])
                  for c in _mod(addon, "gesture_addon.compat").action_fcurves(action))


def _driven(results):
    return set(results[0].channels)


def test_layer_keeps_the_users_animation_inside_and_outside_the_strip(scene, addon, monkeypatch):
    h.use_double(monkeypatch, addon)
    rig = _user_animated_rig(scene)
    user_action = rig.animation_data.action
    user_curves = _keys(addon, user_action)
    frames = range(1, 262)
    before = {f: (_pose(rig, f), rig["mood"], rig.pose.bones["hand.R"].constraints[0].influence) for f in frames}
    results = _takes(addon, rig)
    written = _write(addon, rig, results)
    end = START + int(SECONDS * FPS) - 1
    driven = _driven(results)
    assert "upper_arm.L" in driven and "shin.L" not in driven
    moved = 0.0
    for f in frames:
        pose, mood, influence = before[f]
        now = _pose(rig, f)
        assert rig["mood"] == pytest.approx(mood, abs=1e-6)
        assert rig.pose.bones["hand.R"].constraints[0].influence == pytest.approx(influence, abs=1e-6)
        for name, matrix in pose.items():
            if f < START or f > end or name not in driven and name != "hand.R" and not _below(rig, name, driven):
                assert _angle_deg(now[name], matrix) <= 0.5, (f, name)
            if START + 12 <= f <= end - 12 and name == "upper_arm.L":
                moved = max(moved, _angle_deg(now[name], matrix))
    assert moved > 5.0  # inside the strip the gestures drive the arm
    # the user's Action is unchanged and still the one that plays their animation
    assert _keys(addon, user_action) == user_curves
    anim = rig.animation_data
    tracks = [t.name for t in anim.nla_tracks]
    # the driven bones the user did not animate hold their pose on "Gestures: pose"
    assert tracks == [user_action.name, "Gestures: pose", "Gestures: speech (seed 0)"] and anim.action is None
    assert written.active.name == "speech seed 0"


def _below(rig, name, driven):
    """Bones whose pose follows a driven bone (children of the arms, spine ...)."""
    bone = rig.pose.bones[name].parent
    while bone is not None:
        if bone.name in driven:
            return True
        bone = bone.parent
    return False


def test_blend_in_and_out_reach_the_users_pose_at_the_edges(scene, addon, monkeypatch):
    h.use_double(monkeypatch, addon)
    rig = _user_animated_rig(scene)
    before = {f: _pose(rig, f)["upper_arm.L"] for f in (START, START + 6, START + 12, START + 30)}
    _write(addon, rig, _takes(addon, rig), blend_in=0.5, blend_out=0.5)
    assert _angle_deg(_pose(rig, START)["upper_arm.L"], before[START]) < 0.01  # influence 0 at the edge
    halfway = _angle_deg(_pose(rig, START + 6)["upper_arm.L"], before[START + 6])
    full = _angle_deg(_pose(rig, START + 30)["upper_arm.L"], before[START + 30])
    assert 0.0 < halfway and full > 1.0


def test_posed_rig_without_animation_keeps_its_pose_outside_the_strip(scene, addon, monkeypatch):
    h.use_double(monkeypatch, addon)
    scene.frame_start, scene.frame_end = 1, 200
    rig = h.rigify_metarig()
    rig.pose.bones["upper_arm.L"].rotation_quaternion = Rotation.from_rotvec([0.2, 0.5, 0.4]).as_quat()[[3, 0, 1, 2]]
    own = _pose(rig, 1)
    results = _takes(addon, rig)
    for _ in range(2):  # the second Generate keeps the pose the user set, not the first result's
        _write(addon, rig, results, blend_in=0.0, blend_out=0.0)
    assert [t.name for t in rig.animation_data.nla_tracks] == ["Gestures: pose", "Gestures: speech (seed 0)"]
    for f in (1, START - 1, START + 60, 200):
        pose = _pose(rig, f)
        assert max(_angle_deg(pose[n], own[n]) for n in own) < 0.01, f
    assert _angle_deg(_pose(rig, START + 20)["upper_arm.L"], own["upper_arm.L"]) > 1.0


def test_five_generates_leave_one_result_and_keep_previous_keeps_one_more(scene, addon, monkeypatch):
    h.use_double(monkeypatch, addon)
    keyframes = _mod(addon, "gesture_addon.keyframes")
    rig = _user_animated_rig(scene)
    user_action = rig.animation_data.action
    for seed in range(5):
        results = _takes(addon, rig, takes=3, seed=seed)
        _write(addon, rig, results)
    assert sorted(a.name for a in bpy.data.actions) == sorted([user_action.name, f"{rig.name} pose before gestures",
                                                               "speech seed 0", "speech seed 1", "speech seed 2"])
    assert len(rig.animation_data.nla_tracks) == 5
    last = _pose(rig, START + 30)
    _write(addon, rig, _takes(addon, rig, takes=3, seed=7), keep_previous=True)
    assert len(bpy.data.actions) == 8 and len(keyframes.result_takes(rig, "speech")) == 3
    kept = [a for a in bpy.data.actions if a.get(keyframes.TAG_KEPT)]
    assert len(kept) == 3 and all(a.name.endswith("(kept)") for a in kept)
    assert _angle_deg(_pose(rig, START + 30)["upper_arm.L"], last["upper_arm.L"]) > 0.5  # the new one plays
    for _ in range(2):  # kept results are never replaced
        _write(addon, rig, _takes(addon, rig, takes=3, seed=9))
    assert len(bpy.data.actions) == 8
    # a second strip has its own result
    _write(addon, rig, _takes(addon, rig), strip="other")
    assert {t.label for t in keyframes.result_takes(rig, "other")} == {"seed 0"}
    assert len(keyframes.result_takes(rig, "speech")) == 3


def test_takes_are_strips_named_by_seed_one_plays(scene, addon, monkeypatch):
    h.use_double(monkeypatch, addon)
    keyframes = _mod(addon, "gesture_addon.keyframes")
    rig = h.rigify_metarig()
    results = _takes(addon, rig, takes=3)
    _write(addon, rig, results, keys="EVERY_FRAME", blend_in=0, blend_out=0)
    takes = keyframes.result_takes(rig, "speech")
    assert [(t.label, t.active) for t in takes] == [("seed 0", True), ("seed 1", False), ("seed 2", False)]
    strips = {s.name: s.mute for t in rig.animation_data.nla_tracks for s in t.strips if t.name != "Gestures: pose"}
    assert strips == {"seed 0": False, "seed 1": True, "seed 2": True}
    frame = START + 20
    for number in (1, 2, 0):
        keyframes.activate_take(rig, "speech", f"seed {number}")
        assert [t.active for t in keyframes.result_takes(rig, "speech")] == [n == number for n in range(3)]
        bpy.context.scene.frame_set(frame)
        want = results[number].channels["forearm.R"]["rotation_quaternion"][frame - START]
        got = np.array(rig.pose.bones["forearm.R"].rotation_quaternion)
        assert min(np.abs(got - want).max(), np.abs(got + want).max()) < 1e-5


def test_replace_placement_keeps_the_old_behaviour_without_pile_up(scene, addon, monkeypatch):
    h.use_double(monkeypatch, addon)
    keyframes = _mod(addon, "gesture_addon.keyframes")
    rig = _user_animated_rig(scene)
    user_action = rig.animation_data.action
    for seed in range(3):
        written = _write(addon, rig, _takes(addon, rig, takes=2, seed=seed), placement="REPLACE")
    anim = rig.animation_data
    assert anim.action == written.active and anim.action.name == "speech seed 0"
    assert sorted(t.name for t in anim.nla_tracks) == [f"Before gestures: {user_action.name}",
                                                       "Gestures: speech (seed 1)"]
    assert all(t.mute for t in anim.nla_tracks) and user_action.use_fake_user
    assert len(bpy.data.actions) == 3
    keyframes.activate_take(rig, "speech", "seed 1")
    assert anim.action.name == "speech seed 1" and len(bpy.data.actions) == 3
    # Layer for the same strip replaces the Replace result (the user's Action stays as it was: muted)
    _write(addon, rig, _takes(addon, rig))
    assert len(bpy.data.actions) == 3 and anim.action is None
    assert len(keyframes.result_takes(rig, "speech")) == 1


def test_failure_while_writing_restores_the_animation(scene, addon, monkeypatch):
    h.use_double(monkeypatch, addon)
    keyframes = _mod(addon, "gesture_addon.keyframes")
    rig = _user_animated_rig(scene)
    results = _takes(addon, rig)
    _write(addon, rig, results)
    pose = _pose(rig, START + 20)
    state = h.scene_state(scene)
    original = keyframes._push
    calls = {"n": 0}

    def flaky(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise RuntimeError("out of memory")
        return original(*args, **kwargs)

    monkeypatch.setattr(keyframes, "_push", flaky)
    with pytest.raises(RuntimeError, match="out of memory"):
        _write(addon, rig, _takes(addon, rig, takes=2, seed=4))
    assert h.scene_state(scene) == state
    assert max(_angle_deg(a, b) for a, b in zip(_pose(rig, START + 20).values(), pose.values())) < 1e-6


@pytest.mark.parametrize("mode", ["QUATERNION", "XYZ"])
def test_reduced_keys_stay_within_tolerance_in_the_evaluated_pose(scene, addon, monkeypatch, mode):
    h.use_double(monkeypatch, addon)
    rig = h.rigify_metarig()
    for bone in rig.pose.bones:
        bone.rotation_mode = mode
    results = _takes(addon, rig)
    every = _write(addon, rig, results, keys="EVERY_FRAME", blend_in=0, blend_out=0)
    dense = {f: {n: np.array(b.matrix_basis) for n, b in _posed(rig, f)} for f in range(START, START + 48)}
    reduced = _write(addon, rig, results, keys="REDUCED", tolerance_deg=0.5, blend_in=0, blend_out=0)
    worst = max(_angle_deg(np.array(b.matrix_basis), dense[f][n]) for f in dense for n, b in _posed(rig, f))
    assert worst <= 0.5 + 1e-3
    assert reduced.keys_per_second < 0.5 * every.keys_per_second
    assert every.keys_per_second == pytest.approx(FPS, rel=0.03)
    # between keys Blender interpolates with Bezier curves, not linearly
    curve = next(c for c in _mod(addon, "gesture_addon.compat").action_fcurves(reduced.active)
                 if "forearm.R" in c.data_path)
    assert {k.interpolation for k in curve.keyframe_points} == {"BEZIER"}


def _posed(rig, frame):
    bpy.context.scene.frame_set(frame)
    return [(b.name, b) for b in rig.pose.bones]


def _near_gimbal_lock_take(frames):
    """A ZXY forearm rotation (R = Ry Rx Rz) that passes 0.1 degrees from gimbal lock (x = 90
    degrees) while it turns about world z, the axis the lock leaves undetermined: there the exact
    Euler angles swing round by tens of degrees a frame although the rotation changes by < 2."""
    t = np.linspace(-1.0, 1.0, frames)
    angles = np.zeros((frames, 3))
    angles[:, 1] = np.radians(90.0 - 0.1 - 20.0 * t ** 2)
    lock = Rotation.from_euler("zxy", angles)
    offset = Rotation.from_rotvec(np.radians(8.0) * t[:, None] * [0.0, 0.0, 1.0])
    turn = Rotation.from_rotvec(np.radians(1.5) * np.sin(3 * t)[:, None] * [1.0, 0.0, 0.0])
    return turn * offset * lock


def test_zxy_forearm_curves_do_not_jump_near_gimbal_lock(scene, addon, monkeypatch):
    h.use_double(monkeypatch, addon)
    curves = _mod(addon, "gesture_addon.curves")
    rig_channels = _mod(addon, "gesture_addon.rig_channels")
    rig = h.rigify_metarig()
    for side in ("L", "R"):
        rig.pose.bones[f"forearm.{side}"].rotation_mode = "ZXY"
    results = _takes(addon, rig)
    count = len(results[0].channels["forearm.L"]["rotation_euler"])
    path = _near_gimbal_lock_take(count)
    naive = rig_channels.bone_channels(path.as_rotvec(), "ZXY")  # closest exact triple, frame by frame
    assert curves.largest_jump_deg(naive, "ZXY") > 10.0  # the case is hard: exact angles jump
    results[0].channels["forearm.L"]["rotation_euler"] = naive
    for keys in ("EVERY_FRAME", "REDUCED"):
        written = _write(addon, rig, results, keys=keys, blend_in=0, blend_out=0)
        fcurves = {c.array_index: c for c in _mod(addon, "gesture_addon.compat").action_fcurves(written.active)
                   if c.data_path == 'pose.bones["forearm.L"].rotation_euler'}
        frames = START + np.arange(count)
        played = np.array([[fcurves[i].evaluate(float(f)) for i in range(3)] for f in frames])
        assert curves.largest_jump_deg(played, "ZXY") <= 10.0, keys
        for f in frames[::5]:  # and the pose is the rotation asked for
            bpy.context.scene.frame_set(int(f))
            got = Rotation.from_matrix(np.array(rig.pose.bones["forearm.L"].matrix_basis)[:3, :3])
            assert np.degrees((got * path[int(f) - START].inv()).magnitude()) <= 0.5 + 1e-3
