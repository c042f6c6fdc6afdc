"""The add-on's default result on the Rigify meta-rig and the LaForge character keeps the body's
limits (core.motion.limits.TARGETS) on speech the models never heard, both generators, judged
through the evaluated pose (scene.frame_set, pose-bone matrices): elbows fold at most 145 degrees,
wrists move at most 3 m/s, wrists stay 9 cm from the middle of the head, wrists and forearms 10 cm
from the chest's axis (hips to neck), and no finger bone bends more than 115 degrees."""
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
VOICES = ("fr_m_fleurs_fr-fr_06.wav", "en_f_librispeech_1995-1837-0001.wav")   # the two shortest
SIDES = ("Right", "Left")


def _module(addon, name):
    return importlib.import_module(f"{addon.__name__}.{name}")


def _swing(rig, bone):
    """Degrees a bone's axis swings from its rest direction in its parent's frame."""
    pb, b = rig.pose.bones[bone], rig.data.bones[bone]
    posed = np.array(pb.parent.matrix.inverted() @ pb.matrix)[:3, 1]
    rest = np.array(b.parent.matrix_local.inverted() @ b.matrix_local)[:3, 1]
    return np.degrees(np.arccos(np.clip(posed @ rest / np.linalg.norm(posed) / np.linalg.norm(rest), -1, 1)))


@pytest.mark.parametrize("voice", VOICES)
@pytest.mark.parametrize("generator", ["DIFFUSION", "FLOW"])
@pytest.mark.parametrize("kind", ["metarig", "laforge"])
def test_the_default_result_keeps_the_bodys_limits(scene, addon, kind, generator, voice):
    targets = _module(addon, "core.motion.limits").TARGETS
    measures = _module(addon, "core.motion.measures")
    h.needs_audaspace()
    rig = rig_builders.RIGS[kind]()
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    gen = _module(addon, "gesture_addon.generate")
    mapping = _module(addon, "gesture_addon.rig").mapping_for(rig, gen.model_skeleton())
    fingers = [mapping[j] for j in gen.BODY_JOINTS if j in mapping and any(
        j.startswith(f"{s}Hand") and j != f"{s}Hand" and j[-1] in "23" for s in SIDES)]   # the hinges
    bones = {j: mapping[j] for j in ("Hips", "Neck", "Head") + tuple(f"{s}{p}" for s in SIDES
                                                                    for p in ("Arm", "ForeArm", "Hand"))}
    unit = h.metres_per_unit(rig)
    worst = {"elbow": 0.0, "speed": 0.0, "head": np.inf, "chest": np.inf, "finger": 0.0}
    strip = h.add_sound_strip(scene, h.shared_path("voices", voice), frame_start=1)
    scene.frame_start, scene.frame_end = strip.frame_final_start, strip.frame_final_end - 1
    scene.gesture.generator = generator
    assert bpy.ops.anim.gesture_generate(armature=rig.name) == {"FINISHED"}
    heads, tails, bends = {j: [] for j in bones}, {"Head": []}, []
    for f in range(strip.frame_final_start, strip.frame_final_end):
        scene.frame_set(f)
        for joint, bone in bones.items():
            heads[joint].append(np.array(rig.matrix_world @ rig.pose.bones[bone].head) * unit)
        tails["Head"].append(np.array(rig.matrix_world @ rig.pose.bones[bones["Head"]].tail) * unit)
        bends.append([_swing(rig, b) for b in fingers])
    p = {j: np.array(v) for j, v in heads.items()}
    head = 0.5 * (p["Head"] + np.array(tails["Head"]))
    for side in SIDES:
        shoulder, elbow, wrist = (p[f"{side}{j}"] for j in ("Arm", "ForeArm", "Hand"))
        upper, lower = elbow - shoulder, wrist - elbow
        cos = (upper * lower).sum(-1) / np.linalg.norm(upper, axis=-1) / np.linalg.norm(lower, axis=-1)
        worst["elbow"] = max(worst["elbow"], np.degrees(np.arccos(np.clip(cos, -1, 1))).max())
        worst["speed"] = max(worst["speed"], (np.linalg.norm(np.diff(wrist, axis=0), axis=-1) * FPS).max())
        worst["head"] = min(worst["head"], np.linalg.norm(wrist - head, axis=-1).min())
        worst["chest"] = min(worst["chest"], measures.segment_distance(elbow, wrist, p["Hips"], p["Neck"]).min())
    worst["finger"] = max(worst["finger"], np.max(bends) if fingers else 0.0)
    print(f"{kind} {generator} {voice}: {worst}")
    assert worst["elbow"] <= targets.elbow_flexion, worst
    assert worst["speed"] <= targets.wrist_speed, worst
    assert worst["head"] >= targets.head_clearance, worst
    assert worst["chest"] >= targets.chest_clearance, worst
    assert worst["finger"] <= targets.finger_bend, worst
