"""Directing a take in Blender, checked through the evaluated pose: Follow My Keys, Regenerate Range
(one undo step back), Energy, and the edge cases a new user meets (an edited take is kept, the
strip's edges, Replace then Layer, a dialogue, the batch run again). The job-level tests need no
sound strip and run on the 4.2 wheel too; the operator tests skip where it has no Audaspace."""
import importlib
import sys
from dataclasses import replace
from pathlib import Path

import bpy
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent))
import addon_helpers as h  # noqa: E402

FPS = 30
START, SECONDS = 1, 4.0
COUNT = int(SECONDS * FPS)
KEYS = {"upper_arm.L": (0.9, 0.0, 0.4), "forearm.L": (0.0, 0.0, 0.9)}
KEY_FRAMES = (40, 80)


def _mod(addon, name):
    return importlib.import_module(f"{addon.__name__}.{name}")


def _rotation(matrix):
    u, _s, vt = np.linalg.svd(np.asarray(matrix)[:3, :3])
    return Rotation.from_matrix(u @ vt)


def _local(bone):
    """The bone's rotation relative to its parent from the evaluated pose matrices."""
    m, rest = np.array(bone.matrix), np.array(bone.bone.matrix_local)
    pm, prest = np.array(bone.parent.matrix), np.array(bone.parent.bone.matrix_local)
    return _rotation(np.linalg.inv(np.linalg.inv(prest) @ rest) @ np.linalg.inv(pm) @ m)


def _poses(rig, frames):
    """{frame: {bone: armature-space matrix}} of the evaluated pose."""
    out = {}
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        out[f] = {b.name: np.array(b.matrix) for b in rig.pose.bones}
    return out


def _locals(rig, name, frames):
    out = []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        out.append(_local(rig.pose.bones[name]).as_quat())
    return np.array(out)


def _steps(q):
    return np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(q[1:] * q[:-1], axis=-1)), 0, 1)))


def _angle(a, b):
    return float(np.degrees((_rotation(a) * _rotation(b).inv()).magnitude()))


def _keyed_rig(scene):
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    rig = h.rigify_metarig()
    for name, rotvec in KEYS.items():
        bone = rig.pose.bones[name]
        bone.rotation_quaternion = Rotation.from_rotvec(rotvec).as_quat()[[3, 0, 1, 2]]
        for frame in KEY_FRAMES:
            bone.keyframe_insert("rotation_quaternion", frame=frame)
    return rig


def _job(addon, rig, seed=0, keys=True, energy=None, **fields):
    """A job as Generate reads it from the scene (no sound strip: speech-like noise)."""
    jobs, rig_module, gen, keyframes = (_mod(addon, f"gesture_addon.{n}") for n in ("job", "rig", "generate", "keyframes"))
    rest = rig_module.export_rest(rig)
    mapping = rig_module.mapping_for(rig, gen.model_skeleton())
    audio = (0.1 * np.random.default_rng(0).standard_normal(int(SECONDS * 16000))).astype(np.float32)
    poses = rig_module.keyed_poses(rig, keyframes.own_action(rig), set(mapping.values()), START, COUNT) if keys else {}
    return jobs.Job(audio=audio, frame_start=START, frame_count=COUNT, scene_fps=FPS, rig=rest,
                    rotation_modes=rig_module.rotation_modes(rig, rest.names), mapping=mapping, seed=seed,
                    legs="UNTOUCHED", keys=poses, energy=energy, **fields)


def _write(addon, rig, results, strip="speech", frame_start=START, **options):
    keyframes = _mod(addon, "gesture_addon.keyframes")
    labels = [f"seed {r.seed}" for r in results]
    options.setdefault("blend_in", 0.0)
    options.setdefault("blend_out", 0.0)
    return keyframes.write_result(rig, strip, frame_start, FPS, results, labels, keyframes.WriteOptions(**options))


# --- Follow My Keys ---------------------------------------------------------------------------

def _check_keys_followed(rig):
    frames = list(range(START, START + COUNT))
    for name, rotvec in KEYS.items():
        q = _locals(rig, name, frames)
        for frame in KEY_FRAMES:   # hit within 5 degrees (the reduced keys' tolerance, in fact)
            assert np.degrees((Rotation.from_quat(q[frame - START]) * Rotation.from_rotvec(rotvec).inv()).magnitude()) < 1.0
        steps = _steps(q)
        p99 = np.percentile(steps, 99)
        for frame in KEY_FRAMES:   # no snap into or out of a key
            k = frame - START
            assert steps[max(k - 10, 0):k + 10].max() <= 1.5 * p99, (name, frame)
        assert steps[100:].mean() > 0.2   # the arm still moves away from the keys


def test_the_take_passes_through_the_rigs_own_keys_without_a_snap(scene, addon, monkeypatch):
    h.use_double(monkeypatch, addon)
    rig = _keyed_rig(scene)
    job = _job(addon, rig)
    assert set(job.keys) == set(KEYS) and all(sorted(p) == [f - START for f in KEY_FRAMES] for p in job.keys.values())
    _write(addon, rig, _mod(addon, "gesture_addon.job").run_job(job))
    _check_keys_followed(rig)
    # without Follow My Keys the take goes its own way
    _write(addon, rig, _mod(addon, "gesture_addon.job").run_job(_job(addon, rig, keys=False)))
    q = _locals(rig, "upper_arm.L", [KEY_FRAMES[0]])[0]
    assert np.degrees((Rotation.from_quat(q) * Rotation.from_rotvec(KEYS["upper_arm.L"]).inv()).magnitude()) > 5.0


def test_the_job_carries_keys_energy_and_a_range_through_the_worker_exchange(scene, addon):
    jobs = _mod(addon, "gesture_addon.job")
    rig = _keyed_rig(scene)
    job = _job(addon, rig, energy=np.linspace(0.2, 2.0, COUNT), regenerate=(10, 20),
               previous={"forearm.L": {"rotation_quaternion": np.ones((COUNT, 4))}})
    back = jobs.Job.from_arrays(jobs.Job.to_arrays(job))
    assert back.keys == {b: {f: list(v) for f, v in p.items()} for b, p in job.keys.items()}
    assert np.array_equal(back.energy, job.energy) and back.regenerate == (10, 20)
    assert np.array_equal(back.previous["forearm.L"]["rotation_quaternion"], np.ones((COUNT, 4)))
    result = jobs.TakeResult({"forearm.L": {"rotation_quaternion": np.ones((COUNT, 4))}}, None, seed=3, window=(2, 28))
    assert jobs.results_from_arrays(jobs.results_to_arrays([result]))[0].window == (2, 28)


# --- Regenerate Range ---------------------------------------------------------------------------

def test_a_jobs_window_is_the_job_as_if_its_strip_began_there(scene, addon):
    """Regenerate Range samples only the frames it may change: the job over them has the speech,
    keys, energy, range, joins and old values of those frames, from their first."""
    jobs = _mod(addon, "gesture_addon.job")
    rig = _keyed_rig(scene)
    old = np.arange(COUNT * 4.0).reshape(COUNT, 4)
    job = _job(addon, rig, energy=np.linspace(0.2, 2.0, COUNT), regenerate=(50, 70), settle_frames=(5.0, 5.0),
               join={"forearm.L": {"rotation_quaternion": (40, 80)}},
               previous={"forearm.L": {"rotation_quaternion": old}})
    part = job.window(30, 90)
    assert (part.frame_start, part.frame_count) == (START + 30, 60)
    assert np.array_equal(part.audio, job.audio[16000:48000])        # 1 s to 3 s at 30 fps
    assert part.regenerate == (20, 40) and part.join == {"forearm.L": {"rotation_quaternion": (10, 50)}}
    assert np.array_equal(part.energy, job.energy[30:90])
    assert np.array_equal(part.previous["forearm.L"]["rotation_quaternion"], old[30:90])
    assert part.keys and all(set(part.keys[b]) == {f - 30 for f in job.keys[b] if 30 <= f < 90} for b in job.keys)
    assert part.settle_frames == (0.0, 0.0)                          # the hips settle at the strip's ends only
    assert job.window(0, 60).settle_frames == (5.0, 0.0) and job.window(60, COUNT).settle_frames == (0.0, 5.0)
    assert job.frame_count == COUNT and job.regenerate == (50, 70)   # the job itself is as it was
    # speech Blender could not decode: which of the file's samples to read moves with the window
    encoded = replace(job, audio=None, encoded=b"RIFF", encoded_first=480, encoded_count=len(job.audio)).window(30, 90)
    assert (encoded.audio, encoded.encoded_first, encoded.encoded_count) == (None, 480 + 16000, 32000)



def _regenerate(addon, rig, start, end, seed=7, keys="REDUCED"):
    """What Regenerate Range does, without a sound strip: the take's values, a job for the range, the keys replaced."""
    jobs, gen, keyframes = (_mod(addon, f"gesture_addon.{n}") for n in ("job", "generate", "keyframes"))
    action = keyframes.playing_take(rig)
    job = gen.range_job(rig, action, _job(addon, rig, seed=seed), start - START, end - START + 1)
    assert job.frame_count < COUNT   # only the frames around the range are sampled
    result = jobs.run_job(job)[0]
    keyframes.replace_range(rig, action, job.frame_start, job.join, result.channels, keyframes.WriteOptions(keys=keys))
    return tuple(job.frame_start - START + f for f in result.window)   # take frames from START


@pytest.mark.parametrize("keys", ["REDUCED", "EVERY_FRAME"])
def test_a_regenerated_range_leaves_the_rest_bit_for_bit_and_joins_smoothly(scene, addon, monkeypatch, keys):
    h.use_double(monkeypatch, addon)
    rig = _keyed_rig(scene)
    _write(addon, rig, _mod(addon, "gesture_addon.job").run_job(_job(addon, rig)), keys=keys)
    frames = list(range(START, START + COUNT))
    before = _poses(rig, frames)
    first, last = 50, 70
    window = _regenerate(addon, rig, first, last, keys=keys)
    after = _poses(rig, frames)
    margin = int(round(0.5 * FPS))
    far = [f for f in frames if f < first - margin or f > last + margin]
    # outside the range and half a second around it: the very same pose, bit for bit for every
    # bone with a key near the range (a curve without one is split there exactly: float rounding)
    assert max(_angle(before[f][n], after[f][n]) for f in far for n in before[f]) < 1e-4
    same = [n for n in before[far[0]] if all(np.array_equal(before[f][n], after[f][n]) for f in far)]
    assert len(same) > 0.8 * len(before[far[0]]) and {"upper_arm.L", "forearm.L", "spine.003"} <= set(same)
    assert START + window[0] >= first - margin and START + window[1] - 1 <= last + margin
    assert max(_angle(before[60][n], after[60][n]) for n in before[60]) > 1.0   # the inside is new
    for name in ("upper_arm.R", "forearm.R", "upper_arm.L", "hand.L"):
        q = _locals(rig, name, frames)
        steps = _steps(q)
        p99 = np.percentile(steps, 99)
        for edge in (first, last):   # no jump at the joins
            assert steps[edge - START - 10:edge - START + 10].max() <= 1.5 * p99, (name, edge)
    _check_keys_followed(rig)   # the key at 80 lies outside; the one at 40 too: both still hold


@pytest.mark.parametrize("first,last", [(START, START + 20), (START + COUNT - 21, START + COUNT - 1)])
def test_a_range_at_either_end_of_the_strip_is_regenerated_there_alone(scene, addon, monkeypatch, first, last):
    h.use_double(monkeypatch, addon)
    rig = _keyed_rig(scene)
    _write(addon, rig, _mod(addon, "gesture_addon.job").run_job(_job(addon, rig)))
    frames = list(range(START, START + COUNT))
    before = _poses(rig, frames)
    window = _regenerate(addon, rig, first, last)
    after = _poses(rig, frames)
    assert START + window[0] >= first - 15 and START + window[1] - 1 <= last + 15
    far = [f for f in frames if f < first - 15 or f > last + 15]
    assert max(_angle(before[f][n], after[f][n]) for f in far for n in before[f]) < 1e-4
    middle = (first + last) // 2
    assert max(_angle(before[middle][n], after[middle][n]) for n in before[middle]) > 1.0


def test_keys_inside_a_regenerated_range_are_followed_again(scene, addon, monkeypatch):
    h.use_double(monkeypatch, addon)
    rig = _keyed_rig(scene)
    _write(addon, rig, _mod(addon, "gesture_addon.job").run_job(_job(addon, rig)))
    _regenerate(addon, rig, 30, 55)    # the key at 40 is inside
    _check_keys_followed(rig)


def test_regenerate_range_operator_one_undo_step_and_clear_errors(scene, addon, monkeypatch, tmp_path):
    h.needs_audaspace()
    h.use_double(monkeypatch, addon)
    keyframes = _mod(addon, "gesture_addon.keyframes")
    rig = _keyed_rig(scene)
    strip = h.add_sound_strip(scene, h.write_wav(tmp_path / "speech.wav", seconds=SECONDS), frame_start=START)
    state = h.scene_state(scene)
    with pytest.raises(RuntimeError, match="Generate first"):
        bpy.ops.anim.gesture_regenerate_range(armature=rig.name, frame_start=10, frame_end=30)
    assert h.scene_state(scene) == state   # no take yet: a clear error, nothing changed
    assert bpy.ops.anim.gesture_generate(armature=rig.name) == {"FINISHED"}
    take = keyframes.playing_take(rig)
    assert take[keyframes.TAG_FOLLOWED] == 1
    state = h.scene_state(scene)
    for first, last, message in ((500, 600, "outside the take"), (30, 10, "before it starts")):
        with pytest.raises(RuntimeError, match=message):
            bpy.ops.anim.gesture_regenerate_range(armature=rig.name, frame_start=first, frame_end=last)
    scene.use_preview_range = False
    with pytest.raises(RuntimeError, match="preview range"):
        bpy.ops.anim.gesture_regenerate_range(armature=rig.name)   # no range given
    assert h.scene_state(scene) == state
    frames = list(range(START, START + COUNT))
    before = _poses(rig, frames)
    bpy.ops.ed.undo_push(message="before")   # headless, the undo system starts with a push
    scene.use_preview_range = True
    scene.frame_preview_start, scene.frame_preview_end = 45, 75
    assert bpy.ops.anim.gesture_regenerate_range(armature=rig.name, strip=strip.name) == {"FINISHED"}
    bpy.ops.ed.undo_push(message="Regenerate Range")   # the step the UI pushes after the operator
    take = keyframes.playing_take(rig)
    assert take[keyframes.TAG_REGENERATED] == 1 and not keyframes.is_edited(take)
    after = _poses(rig, frames)
    assert max(_angle(before[60][n], after[60][n]) for n in before[60]) > 1.0
    # far from the range the pose is the same: bit for bit where a bone has keys near the range, else
    # within float rounding (a curve with no key there is split exactly)
    far = [f for f in frames if f < 45 - 15 or f > 75 + 15]
    assert max(_angle(before[f][n], after[f][n]) for f in far for n in before[f]) < 1e-4
    assert sum(np.array_equal(before[5][n], after[5][n]) for n in before[5]) > 0.8 * len(before[5])
    _check_keys_followed(rig)
    name = rig.name
    assert bpy.ops.ed.undo() == {"FINISHED"}   # one step back: the previous take
    rig = bpy.data.objects[name]
    undone = _poses(rig, [45, 60, 75])
    assert all(np.allclose(before[f][n], undone[f][n], atol=1e-6) for f in undone for n in undone[f])


# --- Energy ------------------------------------------------------------------------------------

def _wrist_speed(rig, frames):
    out = []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        out.append([np.array(rig.pose.bones[n].tail) for n in ("hand.L", "hand.R")])
    return np.linalg.norm(np.diff(np.array(out), axis=0), axis=-1).mean(axis=1)


def test_energy_calms_the_gestures_where_it_is_low_and_one_changes_nothing(scene, addon, monkeypatch):
    h.use_double(monkeypatch, addon)
    jobs = _mod(addon, "gesture_addon.job")
    rig = _keyed_rig(scene)
    frames = list(range(START, START + COUNT))
    plain = jobs.run_job(_job(addon, rig, keys=False))
    ones = jobs.run_job(_job(addon, rig, keys=False, energy=None))
    for bone, entry in plain[0].channels.items():   # no energy: the same bits
        for path, values in entry.items():
            assert np.array_equal(values, ones[0].channels[bone][path])
    _write(addon, rig, plain)
    speed = _wrist_speed(rig, frames)
    energy = np.ones(COUNT)
    energy[60:100] = 0.2
    _write(addon, rig, jobs.run_job(_job(addon, rig, keys=False, energy=energy)))
    calm = _wrist_speed(rig, frames)
    assert calm[65:95].mean() <= 0.45 * speed[65:95].mean()
    assert calm[:40].mean() == pytest.approx(speed[:40].mean(), rel=0.15)


def test_the_scenes_keyed_energy_reaches_the_job(scene, addon, monkeypatch, tmp_path):
    h.needs_audaspace()
    double = h.use_double(monkeypatch, addon)
    gen = _mod(addon, "gesture_addon.generate")
    rig = _keyed_rig(scene)
    h.add_sound_strip(scene, h.write_wav(tmp_path / "speech.wav", seconds=SECONDS), frame_start=START)
    assert gen.scene_energy(scene, START, COUNT) is None   # 1 everywhere
    settings = scene.gesture
    for frame, value in ((50, 1.0), (60, 0.2), (100, 0.2), (110, 1.0)):
        settings.energy = value
        settings.keyframe_insert("energy", frame=frame)
    energy = gen.scene_energy(scene, START, COUNT)
    assert energy[0] == 1.0 and energy[70 - START] == pytest.approx(0.2) and energy.min() >= 0.0
    captured = []
    pipeline = _mod(addon, "core.pipeline.generate")
    original = pipeline.generate
    monkeypatch.setattr(pipeline, "generate", lambda *a, **k: captured.append(k.get("energy")) or original(*a, **k))
    assert bpy.ops.anim.gesture_generate(armature=rig.name) == {"FINISHED"}
    assert captured and captured[-1].at([70 / FPS])[0] == pytest.approx(energy[70 - START])
    assert double.calls


# --- edits are never lost, and the edges look right -------------------------------------------

def test_an_edited_take_is_kept_when_generate_runs_again(scene, addon, monkeypatch):
    h.use_double(monkeypatch, addon)
    keyframes, compat, jobs = (_mod(addon, f"gesture_addon.{n}") for n in ("keyframes", "compat", "job"))
    rig = h.rigify_metarig()
    _write(addon, rig, jobs.run_job(_job(addon, rig, keys=False)))
    take = keyframes.playing_take(rig)
    assert not keyframes.is_edited(take)
    curve = next(c for c in compat.action_fcurves(take) if "forearm.L" in c.data_path)
    curve.keyframe_points[2].co[1] += 0.3   # the user's edit
    assert keyframes.is_edited(take)
    bpy.context.scene.frame_set(START + 20)
    edited = np.array(rig.pose.bones["forearm.L"].matrix)
    written = _write(addon, rig, jobs.run_job(_job(addon, rig, keys=False, takes=2)))
    assert written.kept_edited == ("speech seed 0 (edited)",)
    kept = bpy.data.actions["speech seed 0 (edited)"]
    assert kept.get(keyframes.TAG_KEPT) and [t.label for t in keyframes.result_takes(rig, "speech")] == ["seed 0", "seed 1"]
    # playing it again shows the edit
    track = next(t for t in rig.animation_data.nla_tracks if kept in [s.action for s in t.strips])
    for other in rig.animation_data.nla_tracks:
        if other.name.startswith("Gestures: speech"):
            other.mute = True
    track.mute, track.strips[0].mute = False, False
    bpy.context.scene.frame_set(START + 20)
    assert np.allclose(np.array(rig.pose.bones["forearm.L"].matrix), edited, atol=1e-6)
    # an unedited take is replaced as before: nothing piles up
    _write(addon, rig, jobs.run_job(_job(addon, rig, keys=False)))
    assert sorted(a.name for a in bpy.data.actions if a.get(keyframes.TAG_STRIP)) == ["speech seed 0",
                                                                                     "speech seed 0 (edited)"]


def test_a_rig_without_animation_holds_the_takes_edges_not_its_bind_pose(scene, addon, monkeypatch):
    h.use_double(monkeypatch, addon)
    jobs = _mod(addon, "gesture_addon.job")
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    speaker = h.rigify_metarig()
    listener = h.rigify_metarig()
    line = (START + 100, START + 100 + COUNT - 1)   # the listener speaks after the speaker
    _write(addon, speaker, jobs.run_job(_job(addon, speaker, keys=False)), edge_pose="TAKE", blend_in=0.5, blend_out=0.5)
    job = _job(addon, listener, keys=False, seed=3)
    job.frame_start = line[0]
    _write(addon, listener, jobs.run_job(job), strip="line 2", frame_start=line[0], edge_pose="TAKE",
           blend_in=0.5, blend_out=0.5)
    for rig, (first, last) in ((speaker, (START, START + COUNT - 1)), (listener, line)):
        poses = _poses(rig, [1, first, last, last + 40, 400])
        for name in ("upper_arm.L", "upper_arm.R", "forearm.L", "spine.003"):
            assert _angle(poses[1][name], poses[first][name]) < 1e-3 or first == 1     # before: the first pose
            assert _angle(poses[last + 40][name], poses[last][name]) < 1e-3           # after: the last pose
            rest = np.array(rig.data.bones[name].matrix_local)
            assert _angle(poses[400][name], rest) > 1.0 or name == "spine.003"        # not the bind pose
    # a second line of the speaker: between its lines it eases from the one edge to the next
    job = _job(addon, speaker, keys=False, seed=5)
    job.frame_start = 300
    _write(addon, speaker, jobs.run_job(job), strip="line 3", frame_start=300, edge_pose="TAKE")
    between = _locals(speaker, "upper_arm.L", range(START + COUNT - 1, 301))
    assert _steps(between).max() < 2.0   # a slow ease, no jump


def test_replace_then_layer_plays_the_users_animation_again(scene, addon, monkeypatch):
    h.use_double(monkeypatch, addon)
    jobs = _mod(addon, "gesture_addon.job")
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    scene.frame_start, scene.frame_end = 1, 300
    rig = h.rigify_metarig()
    arm = rig.pose.bones["upper_arm.R"]
    for frame, x in ((150, 0.3), (200, -0.4), (280, 0.5)):
        arm.rotation_quaternion = (np.cos(x / 2), np.sin(x / 2), 0, 0)
        arm.keyframe_insert("rotation_quaternion", frame=frame)
    own = _locals(rig, "upper_arm.R", [160, 200, 250])
    for placement in ("REPLACE", "LAYER"):
        _write(addon, rig, jobs.run_job(_job(addon, rig, keys=False)), placement=placement, edge_pose="RIG")
    again = _locals(rig, "upper_arm.R", [160, 200, 250])
    assert np.allclose(np.abs(np.sum(own * again, axis=1)), 1.0, atol=1e-9)
    tracks = [(t.name, t.mute) for t in rig.animation_data.nla_tracks]
    assert (f"{rig.name}Action", False) in tracks and not any(n.startswith("Before gestures") for n, _m in tracks)
    # no gesture pose holds outside the strip: a driven bone the user did not key is at rest there
    bpy.context.scene.frame_set(250)
    assert _angle(np.array(rig.pose.bones["forearm.L"].matrix_basis), np.eye(4)) < 1e-4


def test_the_batch_run_again_on_its_output_piles_nothing_up(scene, addon, monkeypatch, tmp_path):
    h.needs_audaspace()
    h.use_double(monkeypatch, addon)
    batch = _mod(addon, "gesture_addon.batch")
    rig = h.rigify_metarig()
    h.add_sound_strip(scene, h.write_wav(tmp_path / "speech.wav", seconds=2.0), frame_start=1)
    args = batch._parse(["--armature", rig.name, "--seed", "0", "1"])
    batch.generate(args, log=lambda *_: None)
    first = (sorted(a.name for a in bpy.data.actions), sorted(t.name for t in rig.animation_data.nla_tracks))
    batch.generate(args, log=lambda *_: None)
    again = (sorted(a.name for a in bpy.data.actions), sorted(t.name for t in rig.animation_data.nla_tracks))
    assert again == first and not any(".00" in name for name in again[0])
    assert sum("(kept)" in name for name in again[1]) == 1


def test_the_panel_offers_the_directing_controls(scene, addon, monkeypatch, tmp_path):
    h.needs_audaspace()
    from types import SimpleNamespace
    from unittest.mock import MagicMock

    ui = _mod(addon, "ui.panel")
    rig = _keyed_rig(scene)
    strip = h.add_sound_strip(scene, h.write_wav(tmp_path / "speech.wav", seconds=SECONDS), frame_start=START)

    def drawn(panel):
        layout = MagicMock()
        panel.draw(SimpleNamespace(layout=layout), bpy.context)
        return " ".join(str(c) for c in layout.mock_calls)

    assert scene.gesture.follow_keys   # on by default: it follows the keys there are
    assert "Through 4 keyed pose(s) on 2 bone(s)" in drawn(ui.VIEW3D_PT_gesture_main)
    rig.animation_data.action = None
    assert "No keys of the rig's own" in drawn(ui.VIEW3D_PT_gesture_main)
    h.use_double(monkeypatch, addon)
    assert bpy.ops.anim.gesture_generate(armature=rig.name, follow_keys=False) == {"FINISHED"}
    scene.use_preview_range = False
    assert "set a preview range" in drawn(ui.VIEW3D_PT_gesture_result)
    scene.use_preview_range, scene.frame_preview_start, scene.frame_preview_end = True, 30, 60
    calls = drawn(ui.VIEW3D_PT_gesture_result)
    assert "anim.gesture_regenerate_range" in calls and "Regenerate Frames 30-60" in calls
    assert "'edge_pose'" in calls and "the take's first and last pose" in calls
    assert strip.name == "speech"
