"""core/rig/retarget.py: world-delta transfer, rest alignment, armature skeletons, rotation channels."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.rig import retarget as rt
from core.motion import rotations as rot
from core.errors import RetargetError
from core.motion.motion import Motion
from core.motion.skeleton import Skeleton, fk

NAMES = ["Hips", "Spine2", "Spine3", "RightArm", "RightForeArm", "RightHand",
         "LeftArm", "LeftForeArm", "LeftHand"]
PARENTS = [-1, 0, 1, 2, 3, 4, 2, 6, 7]
OFFSETS = [[0, 0.9, 0], [0, 0.3, 0], [0, 0.12, 0], [-0.15, 0.1, 0], [-0.29, 0, 0], [-0.23, 0, 0],
           [0.15, 0.1, 0], [0.29, 0, 0], [0.23, 0, 0]]


def _motion(frames=40, seed=0, skeleton=None):
    rng = np.random.default_rng(seed)
    skeleton = skeleton or Skeleton(NAMES, PARENTS, OFFSETS)
    t = np.linspace(0, 2 * np.pi, frames)[:, None, None]
    amp = rng.uniform(0.2, 0.8, (1, len(skeleton.names), 3))
    phase = rng.uniform(0, np.pi, (1, len(skeleton.names), 3))
    rotations = amp * np.sin(t + phase)
    root = np.stack([0.1 * np.sin(t[:, 0, 0]), 0.9 + 0.02 * np.cos(t[:, 0, 0]), np.zeros(frames)], axis=1)
    return Motion(skeleton, rotations, root, 20.0)


def _angle(a, b):
    return rot.angle_between_quats(a, b)


def test_same_skeleton_reproduces_global_rotations():
    motion = _motion()
    out = rt.retarget_motion(motion, motion.skeleton)
    _, g0 = fk(motion)
    _, g1 = fk(out)
    assert np.max(_angle(g0, g1)) < 1e-6
    assert np.allclose(out.root_positions - out.root_positions[0], motion.root_positions - motion.root_positions[0])


def test_other_rest_rotations_keep_world_deltas():
    """Target bones with rolled rest frames (same directions): world rotation deltas equal the source's."""
    motion = _motion(seed=1)
    rng = np.random.default_rng(2)
    src = motion.skeleton
    _, s_src = src.rest_globals()
    # build a target with random rest rolls but the same global rest positions
    rolls = Rotation.random(len(NAMES), random_state=3).as_quat()
    positions, _ = src.rest_globals()
    global_rest = rolls
    offsets = np.zeros((len(NAMES), 3))
    rest = np.zeros((len(NAMES), 4))
    for j, p in enumerate(PARENTS):
        if p < 0:
            offsets[j], rest[j] = positions[0, j], global_rest[j]
        else:
            offsets[j] = rot.quat_apply(rot.quat_inv(global_rest[p]), positions[0, j] - positions[0, p])
            rest[j] = rot.quat_mul(rot.quat_inv(global_rest[p]), global_rest[j])
    target = Skeleton([f"mixamorig:{n}" for n in NAMES], PARENTS, offsets, rest)
    assert rng is not None
    out = rt.retarget_motion(motion, target)
    _, g_src = fk(motion)
    _, g_tgt = fk(out)
    _, s_tgt = target.rest_globals()
    d_src = rot.quat_mul(g_src, rot.quat_inv(s_src))
    d_tgt = rot.quat_mul(g_tgt, rot.quat_inv(s_tgt))
    assert np.max(_angle(d_src, d_tgt)) < 1e-6
    # and positions agree because bone directions and lengths are the same
    assert np.allclose(fk(out)[0] - out.root_positions[:, None], fk(motion)[0] - motion.root_positions[:, None], atol=1e-6)


def test_finger_chains_behind_an_unmapped_palm_keep_world_deltas():
    """Joints whose world rotations nothing reads (a finger chain below an unmapped palm bone,
    rolled rest frames everywhere) get their local rotations straight from the source's local
    ones: the same world rotation deltas as the source's."""
    names = NAMES + ["RightHandIndex1", "RightHandIndex2"]
    parents = PARENTS + [5, 9]
    offsets = OFFSETS + [[-0.09, 0, 0.02], [-0.04, 0, 0]]
    motion = _motion(seed=5, skeleton=Skeleton(names, parents, offsets))
    positions, s_src = motion.skeleton.rest_globals()
    # the target: the same joints with a palm between hand and index finger, all rolled
    t_names = NAMES + ["palm", "index1", "index2"]
    t_parents = PARENTS + [5, 9, 10]
    t_positions = np.concatenate([positions[0, :9], [(positions[0, 5] + positions[0, 9]) / 2], positions[0, 9:]])
    rolls = Rotation.random(len(t_names), random_state=6).as_quat()
    t_offsets, rest = np.zeros((len(t_names), 3)), np.zeros((len(t_names), 4))
    for j, p in enumerate(t_parents):
        if p < 0:
            t_offsets[j], rest[j] = t_positions[j], rolls[j]
        else:
            t_offsets[j] = rot.quat_apply(rot.quat_inv(rolls[p]), t_positions[j] - t_positions[p])
            rest[j] = rot.quat_mul(rot.quat_inv(rolls[p]), rolls[j])
    target = Skeleton(t_names, t_parents, t_offsets, rest)
    mapping = {**{n: n for n in NAMES}, "RightHandIndex1": "index1", "RightHandIndex2": "index2"}
    out = rt.retarget_motion(motion, target, mapping)
    _, g_src = fk(motion)
    _, g_tgt = fk(out)
    _, s_tgt = target.rest_globals()
    for source_joint, target_joint in ((5, 5), (9, 10), (10, 11)):   # hand, index1, index2
        d_src = rot.quat_mul(g_src[:, source_joint], rot.quat_inv(s_src[0, source_joint]))
        d_tgt = rot.quat_mul(g_tgt[:, target_joint], rot.quat_inv(s_tgt[0, target_joint]))
        assert np.max(_angle(d_src, d_tgt)) < 1e-6
    assert np.abs(out.rotations[:, 9]).max() == 0   # the palm keeps its rest


def test_a_pose_target_is_aligned_to_source_directions():
    """An A-pose target (arms 45 degrees down) reaches the source's arm directions."""
    motion = _motion(seed=4)
    down = Rotation.from_euler("z", [[-45], [45]], degrees=True).as_quat()
    offsets = np.array(OFFSETS, dtype=float)
    rest = np.tile([0.0, 0.0, 0.0, 1.0], (len(NAMES), 1))
    rest[3], rest[6] = down[1], down[0]  # right arm points -x: rotate +45 about z lowers it
    target = Skeleton(NAMES, PARENTS, offsets, rest)
    plain = rt.retarget_motion(motion, target, align_rest=False)
    aligned = rt.retarget_motion(motion, target)
    src_pos = fk(motion)[0]

    def arm_dirs(positions):
        d = positions[:, 4] - positions[:, 3]
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    err_aligned = np.max(np.abs(arm_dirs(fk(aligned)[0]) - arm_dirs(src_pos)))
    err_plain = np.max(np.abs(arm_dirs(fk(plain)[0]) - arm_dirs(src_pos)))
    assert err_aligned < 1e-6
    assert err_plain > 0.3


def test_unmappable_skeleton_raises():
    motion = _motion()
    other = Skeleton(["a", "b"], [-1, 0], [[0, 0, 0], [0, 1, 0]])
    with pytest.raises(RetargetError, match="mapping"):
        rt.retarget_motion(motion, other)


# --- posture: the torso leans as the source's on targets with other spines --------------------

SPINE_NAMES = ["Hips", "Spine", "Spine1", "Spine2", "Spine3", "Neck", "Head", "RightShoulder", "RightArm",
               "LeftShoulder", "LeftArm", "RightUpLeg", "LeftUpLeg"]
SPINE_PARENTS = [-1, 0, 1, 2, 3, 4, 5, 4, 7, 4, 9, 0, 0]
SPINE_OFFSETS = [[0, 0.9, 0], [0, 0.09, -0.02], [0, 0.09, 0], [0, 0.12, 0], [0, 0.12, 0], [0, 0.18, 0],
                 [0, 0.1, 0], [-0.03, 0.11, 0.0], [-0.1, 0, 0], [0.03, 0.11, 0.0], [0.1, 0, 0],
                 [-0.1, 0, 0], [0.1, 0, 0]]


def _bent_spine_motion(frames=50):
    """Hips pitched back, every spine joint bending forward and swaying: a curved, moving spine."""
    skeleton = Skeleton(SPINE_NAMES, SPINE_PARENTS, SPINE_OFFSETS)
    t = np.linspace(0, 2 * np.pi, frames)
    rotations = np.zeros((frames, len(SPINE_NAMES), 3))
    rotations[:, 0] = np.stack([-0.2 + 0.05 * np.sin(t), 0.2 * np.sin(t), 0.03 * np.cos(t)], axis=1)
    for j in (1, 2, 3, 4):
        rotations[:, j] = np.stack([0.08 + 0.04 * np.sin(2 * t + j), 0.05 * np.cos(t), 0.02 * np.sin(t)], axis=1)
    rotations[:, 5, 0] = 0.3
    root = np.tile([0.0, 0.9, 0.0], (frames, 1))
    return Motion(skeleton, rotations, root, 20.0)


def _lean(positions, hips, neck):
    v = positions[:, neck] - positions[:, hips]
    return np.degrees(np.arccos(v[:, 1] / np.linalg.norm(v, axis=-1)))


@pytest.mark.parametrize("kept, shoulders_forward", [
    (["Hips", "Spine2", "Spine3", "Neck"], 0.0),      # fewer spine bones, intermediate joints bend
    (["Hips", "Spine", "Spine3", "Neck"], 0.08),      # and shoulders 8 cm forward of the neck
    (["Hips", "Spine1", "Neck"], 0.0),
])
def test_torso_lean_survives_other_spines(kept, shoulders_forward):
    motion = _bent_spine_motion()
    src_pos, _ = fk(motion)
    # the target: the kept spine joints (different lengths), shoulders, arms and thighs
    names = kept + ["RightShoulder", "RightArm", "LeftShoulder", "LeftArm", "RightUpLeg", "LeftUpLeg"]
    top = kept[-2] if kept[-1] == "Neck" else kept[-1]
    parents = list(range(-1, len(kept) - 1)) + [len(kept) - 2, len(kept), len(kept) - 2, len(kept) + 2, 0, 0]
    offsets = [[0, 0.95, 0]] + [[0, 0.17 + 0.03 * k, 0.01] for k in range(len(kept) - 1)] + [
        [-0.04, 0.1, shoulders_forward], [-0.12, 0, 0], [0.04, 0.1, shoulders_forward], [0.12, 0, 0],
        [-0.1, -0.02, 0], [0.1, -0.02, 0]]
    assert top in names
    target = Skeleton([f"mixamorig:{n}" for n in names], parents, offsets)
    mapping = {n: f"mixamorig:{n}" for n in names}
    out = rt.retarget_motion(motion, target, mapping, root_motion=False)
    tgt_pos, _ = fk(out)
    want = _lean(src_pos, SPINE_NAMES.index("Hips"), SPINE_NAMES.index("Neck"))
    got = _lean(tgt_pos, 0, names.index("Neck"))
    assert np.ptp(want) > 2.0
    assert np.abs(got - want).max() < 1.0
