"""Posture fidelity on every supported kind of rig: the world-space torso lean (hips -> neck from
vertical) and the facing (normal of the shoulder line) of the rig's evaluated pose follow the
core's FK of the same motion within 3 degrees at every frame. The motion is the real full-body
ZEGGS take (its spine bends like a person's: hips pitched back, chest forward), transferred with
core.rig.transfer (as Generate does) and evaluated by Blender (constraints included, e.g. a generated Rigify rig's
deform bones)."""
import importlib
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent))
import rig_builders  # noqa: E402
from addon_helpers import shared_path  # noqa: E402

TORSO = ["Hips", "Spine", "Spine1", "Spine2", "Spine3", "Neck", "Neck1", "Head", "RightShoulder", "RightArm",
         "RightForeArm", "RightHand", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand"]
FRAMES = 80   # 4 s at 20 fps
# bones that show the torso: the mapped ones, except on a generated Rigify rig whose deform bones
# (what the mesh follows) are driven through constraints from the controls that are keyed
MEASURED = {"generated_rigify": {"Hips": "DEF-spine", "Neck": "DEF-spine.004", "LeftArm": "DEF-upper_arm.L",
                                 "RightArm": "DEF-upper_arm.R"}}


def _core(addon, name):
    return importlib.import_module(f"{addon.__name__}.core.{name}")


@pytest.fixture(scope="module")
def zeggs_motion(addon):
    zeggs = _core(addon, "motion.zeggs")
    motion = zeggs.read_zeggs_bvh(shared_path("zeggs", "067_Speech_2_x_1_0.bvh")).resample(20.0)
    start = 200  # a stretch with gestures, not the take's first settling frames
    return type(motion)(motion.skeleton, motion.rotations[start:start + FRAMES],
                        motion.root_positions[start:start + FRAMES], motion.fps)


def torso_angles(hips, neck, left, right, up):
    """Lean from vertical (degrees) and heading about the vertical (degrees) per frame."""
    up = np.asarray(up, dtype=float)
    spine = neck - hips
    lean = np.degrees(np.arccos(np.clip(spine @ up / np.linalg.norm(spine, axis=-1), -1.0, 1.0)))
    forward = np.cross(left - right, up)
    basis = np.cross(up, [1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.cross(up, [0.0, 1.0, 0.0])
    heading = np.degrees(np.arctan2(forward @ np.cross(basis, up), forward @ basis))
    return lean, heading


def _wrap(angle):
    return (angle + 180.0) % 360.0 - 180.0


def pose_rig(addon, rig, motion, mapping, drive_hips=True):
    """Transfer `motion` onto `rig` as Generate does (core.rig.transfer), set each frame's pose and
    yield once it is evaluated."""
    rc = importlib.import_module(f"{addon.__name__}.gesture_addon.rig_channels")
    rest = importlib.import_module(f"{addon.__name__}.gesture_addon.rig").export_rest(rig)
    take = _core(addon, "rig.transfer").body_on_rig(motion, rest.skeleton(), mapping, drive_hips=drive_hips,
                                                legs="UNTOUCHED")
    holder_names = [n for n in ("upper_arm_parent.L", "upper_arm_parent.R") if n in rig.pose.bones]
    for name in holder_names:  # a generated Rigify rig's arms follow the FK controls only with IK_FK = 1
        rig.pose.bones[name]["IK_FK"] = 1.0
    bones = [rig.pose.bones[rest.names[j - 1]] for j in take.rotated]
    for bone in bones:
        bone.rotation_mode = "QUATERNION"
    channels = [rc.bone_channels(take.motion.rotations[:, j], "QUATERNION") for j in take.rotated]
    for t in range(motion.num_frames):
        for bone, values in zip(bones, channels):
            bone.rotation_quaternion = values[t]
        bpy.context.view_layer.update()
        yield t


def _world_head(rig, bone):
    return np.array(rig.matrix_world @ rig.pose.bones[bone].head)


@pytest.mark.parametrize("drive_hips", [True, False], ids=["whole body", "upper body"])
@pytest.mark.parametrize("kind", list(rig_builders.RIGS))
def test_torso_lean_and_facing_follow_the_core(scene, addon, zeggs_motion, kind, drive_hips):
    if kind == "bandai" and not drive_hips:
        pytest.skip("the Bandai BVH's rest is not a standing pose (bones along +x): "
                    "Upper Body keeps its hips at that rest")
    if kind == "generated_rigify" and not drive_hips:
        pytest.skip("a generated Rigify rig's FK hips hang from spine_fk.001 through constraints: "
                    "Upper Body cannot keep its pelvis still (known limitation)")
    rig = rig_builders.RIGS[kind]()
    rt = _core(addon, "rig.retarget")
    skeleton = _core(addon, "motion.skeleton")
    source = zeggs_motion.skeleton
    rest = importlib.import_module(f"{addon.__name__}.gesture_addon.rig").export_rest(rig)
    mapping = {k: v for k, v in _core(addon, "rig.bone_mapping").auto_map(
        source.names, source.parents, rest.names, rest.parents).items() if k in TORSO}
    assert {"Hips", "Neck", "LeftArm", "RightArm"} <= set(mapping)
    measured = {**mapping, **MEASURED.get(kind, {})}

    positions, _ = skeleton.fk(zeggs_motion)
    want = torso_angles(*(positions[:, source.index(n)] for n in ("Hips", "Neck", "LeftArm", "RightArm")),
                        up=[0.0, 1.0, 0.0])
    rest_positions, _ = source.rest_globals()
    want_rest = torso_angles(*(rest_positions[:, source.index(n)] for n in ("Hips", "Neck", "LeftArm", "RightArm")),
                             up=[0.0, 1.0, 0.0])[1]
    rig_rest = torso_angles(*(np.array(rig.matrix_world @ rig.data.bones[measured[n]].head_local)[None]
                              for n in ("Hips", "Neck", "LeftArm", "RightArm")), up=[0.0, 0.0, 1.0])[1]
    heads = {n: [] for n in ("Hips", "Neck", "LeftArm", "RightArm")}
    hips_bone = rig.pose.bones[measured["Hips"]]
    rest_hips = np.array(hips_bone.bone.matrix_local.to_3x3())
    pelvis_turn = []
    for _t in pose_rig(addon, rig, zeggs_motion, mapping, drive_hips):
        for n in heads:
            heads[n].append(_world_head(rig, measured[n]))
        pelvis_turn.append(_turn(np.array(hips_bone.matrix.to_3x3()) @ rest_hips.T))
    lean, heading = torso_angles(*(np.array(heads[n]) for n in ("Hips", "Neck", "LeftArm", "RightArm")),
                                 up=[0.0, 0.0, 1.0])
    assert np.ptp(want[0]) > 2.0   # the motion does lean and turn: the comparison can fail
    lean_error = np.abs(lean - want[0])
    # facing as the turn away from each skeleton's own rest facing (a rig may face +x at rest)
    facing_error = np.abs(_wrap((heading - rig_rest) - (want[1] - want_rest)))
    print(f"{kind}: lean error max {lean_error.max():.2f} deg, facing error max {facing_error.max():.2f} deg")
    assert lean_error.max() < 3.0, f"{kind}: torso lean differs from the core's by up to {lean_error.max():.1f} deg"
    assert facing_error.max() < 3.0, f"{kind}: facing differs from the core's by up to {facing_error.max():.1f} deg"
    # (Bandai's rest is not a standing pose; a generated Rigify rig's hips control turns about its
    # waist, where aiming it keeps the lean: its pelvis differs by 10 degrees, its legs are IK)
    if drive_hips and kind not in ("bandai", "generated_rigify"):
        # the pelvis turns from its rest as the model's hips turn from theirs (up to the small
        # difference of the two rest torsos): aiming a pelvis bone along its own direction had
        # tipped the meta-rig's 27 degrees further back, and the legs with it
        model_turn = _turn(Rotation.from_rotvec(zeggs_motion.rotations[:, 0]).as_matrix())
        pelvis_error = np.abs(np.array(pelvis_turn) - model_turn)
        print(f"{kind}: pelvis turn from rest differs by up to {pelvis_error.max():.1f} deg")
        assert pelvis_error.max() < 8.0, f"{kind}: the pelvis turns {pelvis_error.max():.1f} deg unlike the model's"


def _turn(matrices):
    """Rotation angle (degrees) of rotation matrices (..., 3, 3): the same in any frame."""
    trace = np.trace(matrices, axis1=-2, axis2=-1)
    return np.degrees(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)))
