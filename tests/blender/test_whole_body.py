"""Generate with the default settings (bundled diffusion model, whole body, planted feet, hips in
place) on every supported kind of rig, judged through the evaluated pose: the ankles stay within
1 cm of where they stood at the strip's first frame (and within 1 cm vertically), the hips drift
at most 2 cm horizontally, the torso leans as the core's FK of the same motion (within 3 degrees),
the head moves on the chest and at least two finger bones per hand are posed away from rest.
Lengths are compared in metres (rigs in centimetres are common). The strip blends in and out with
the rig's own pose (issue 11): the feet and hips must hold there too, the lean is compared where
the gestures play at full influence (and the hips no longer ease from the rig's own pose)."""
import importlib
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import addon_helpers as h  # noqa: E402
import rig_builders  # noqa: E402

FPS = 24
# bones that show the body where the keyed ones are controls (a generated Rigify rig's deform bones)
DEFORM = {"generated_rigify": {"Hips": "DEF-spine", "Neck": "DEF-spine.004", "Spine3": "DEF-spine.003",
                               "Head": "DEF-spine.006", "RightFoot": "DEF-foot.R", "LeftFoot": "DEF-foot.L"}}
NO_FINGERS = {"bandai": "the Bandai skeleton has no fingers", "xia": "the Xia skeleton has one finger bone per hand"}


def _module(addon, name):
    return importlib.import_module(f"{addon.__name__}.{name}")


@pytest.fixture(scope="module")
def generator(addon):
    return _module(addon, "core.models.generator").load_generator("diffusion")


def _matrices(rig, bones):
    return {b: np.array(rig.matrix_world @ rig.pose.bones[b].matrix) for b in bones}


def _angle(a, b):
    r = a[:3, :3].T @ b[:3, :3]
    u, _, vt = np.linalg.svd(r)
    r = u @ vt
    return np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1.0, 1.0)))


def _relative(rig, bone, pose=True):
    """A bone's rotation relative to its parent, posed or at rest (armature space)."""
    if pose:
        b = rig.pose.bones[bone]
        return np.array(b.parent.matrix.inverted() @ b.matrix)
    b = rig.data.bones[bone]
    return np.array(b.parent.matrix_local.inverted() @ b.matrix_local)


@pytest.mark.parametrize("kind", list(rig_builders.RIGS))
def test_default_generate_on_each_rig(scene, addon, generator, tmp_path, kind):
    h.needs_audaspace()
    rig = rig_builders.RIGS[kind]()
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    strip = h.add_sound_strip(scene, h.write_wav(tmp_path / "speech.wav", seconds=4.0, seed=1), frame_start=1)
    assert bpy.ops.anim.gesture_generate(armature=rig.name) == {"FINISHED"}

    gen = _module(addon, "gesture_addon.generate")
    mapping = _module(addon, "gesture_addon.rig").mapping_for(rig, gen.model_skeleton())
    shown = {**mapping, **DEFORM.get(kind, {})}
    fingers = {side: [mapping[j] for j in gen.BODY_JOINTS if j.startswith(f"{side}Hand") and j in mapping
                      and j != f"{side}Hand"] for side in ("Right", "Left")}
    if kind == "generated_rigify":
        fingers = {side: [f"DEF-{b}" for b in bones] for side, bones in fingers.items()}
    track = ["Hips", "Neck", "Spine3", "Head", "RightFoot", "LeftFoot"]
    frames = range(strip.frame_final_start, strip.frame_final_end)
    world, finger_angles = [], {side: [] for side in fingers}
    for f in frames:
        scene.frame_set(f)
        world.append(_matrices(rig, [shown[j] for j in track]))
        for side, bones in fingers.items():
            finger_angles[side].append([_angle(_relative(rig, b, False), _relative(rig, b)) for b in bones])
    # where the strip plays at full influence and the hips no longer ease from rest (settle_hips):
    # the lean and the fingers are judged there, the feet and hips everywhere
    keyframes = _module(addon, "gesture_addon.keyframes")
    blend_in, blend_out = keyframes.blend_frames(keyframes.WriteOptions(), FPS, len(frames) - 1)
    playing = slice(int(np.ceil(2 * blend_in)), len(frames) - int(np.ceil(2 * blend_out)))
    position = {j: h.metres_per_unit(rig) * np.array([m[shown[j]][:3, 3] for m in world]) for j in track}

    # the feet stay planted, the hips stay in place
    for foot in ("RightFoot", "LeftFoot"):
        ankle = position[foot]
        moved = np.linalg.norm(ankle - ankle[0], axis=-1).max()
        assert moved < 0.01, f"{kind}: {foot} moves {100 * moved:.1f} cm"
        assert np.ptp(ankle[:, 2]) < 0.01
    hips = position["Hips"]
    drift = np.linalg.norm((hips - hips[0])[:, :2], axis=-1).max()
    assert drift < 0.02, f"{kind}: hips drift {100 * drift:.1f} cm"

    # the torso leans as the core's FK of the same whole-body motion
    core_skeleton = _module(addon, "core.motion.skeleton")
    pipeline = _module(addon, "core.pipeline.generate")
    audio = _module(addon, "gesture_addon.sound").SoundStripAudio.from_strip(scene, strip).audio
    full = pipeline.generate_takes(generator, audio, seed=0)[0].body.resample(FPS, frames=len(frames))
    p, _ = core_skeleton.fk(full)
    spine = p[:, full.skeleton.index("Neck")] - p[:, 0]
    want = np.degrees(np.arccos(spine[:, 1] / np.linalg.norm(spine, axis=-1)))
    spine = position["Neck"] - position["Hips"]
    got = np.degrees(np.arccos(spine[:, 2] / np.linalg.norm(spine, axis=-1)))
    got, want = got[playing], want[playing]
    assert np.abs(got - want).max() < 3.0, f"{kind}: lean differs by {np.abs(got - want).max():.1f} deg"

    print(f"{kind}: ankles {100 * max(np.linalg.norm(position[f] - position[f][0], axis=-1).max() for f in ('RightFoot', 'LeftFoot')):.2f} cm, "
          f"hips drift {100 * drift:.2f} cm, lean error {np.abs(got - want).max():.2f} deg")
    # the head moves on the chest
    head_on_chest = [np.linalg.inv(m[shown["Spine3"]]) @ m[shown["Head"]] for m in world]
    turn = max(_angle(head_on_chest[0], r) for r in head_on_chest)
    assert turn > 2.0, f"{kind}: the head turns {turn:.1f} deg on the chest"

    if kind in NO_FINGERS:
        return
    for side, angles in finger_angles.items():
        posed = (np.array(angles)[playing] > 5.0).all(axis=0).sum()
        assert posed >= 2, f"{kind}: {posed} {side} finger bones away from rest"
