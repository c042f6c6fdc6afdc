"""ZEGGS specifics: the 9-joint upper-body arrays, the model skeleton, and the 067 BVH arm fix.

See ../shared/data/README.md: the `zeggs_upper9` arrays hold global positions and global xyzw
quaternions (original ZEGGS joint frames, signs not continuous); the 067 BVH's arm channels were
re-expressed in T-pose frames by a lossy substitution whose exact inverse is applied here.
"""
from pathlib import Path

import numpy as np

from . import joints, rotations as rot
from .bvh import BVHData, bvh_to_motion, parse_bvh
from ..errors import MotionFileError
from .motion import Motion, motion_from_globals
from .skeleton import Skeleton

UPPER9_NAMES = list(joints.UPPER9_NAMES)
UPPER9_PARENTS = np.array(joints.UPPER9_PARENTS)
UPPER9_FPS = 60.0

# Rest offsets of the model skeleton, metres, in the parent's (original ZEGGS) frame.
# Rigid links are the BVH/README offsets. Hips->Spine2 and Spine3->Arm skip Spine/Spine1 and the
# shoulders, so they vary per frame (0.3-0.5 cm std); these are their time means over the four
# upper9 takes, made left/right symmetric (the takes include their mirrors).
UPPER9_OFFSETS = np.array([
    [0.0, 0.88, 0.0],              # Hips: typical standing height (root position is per frame)
    [0.0, 0.290274, 0.012575],     # Spine2 from Hips
    [0.0, 0.117467, 0.0],          # Spine3 from Spine2
    [-0.130450, 0.112783, 0.018145],  # RightArm from Spine3
    [0.0, 0.296284, 0.0],          # RightForeArm from RightArm
    [0.0, 0.228576, 0.0],          # RightHand from RightForeArm
    [0.130450, 0.112783, 0.018145],   # LeftArm from Spine3
    [0.0, 0.287248, 0.0],          # LeftForeArm from LeftArm
    [0.006444, 0.257162, -0.003289],  # LeftHand from LeftForeArm
])


def zeggs_upper9_skeleton() -> Skeleton:
    """The 9-joint model skeleton (identity rest rotations, original ZEGGS frames)."""
    return Skeleton(list(UPPER9_NAMES), UPPER9_PARENTS.copy(), UPPER9_OFFSETS.copy())


def _with_model_skeleton(motion: Motion) -> Motion:
    return Motion(zeggs_upper9_skeleton(), motion.rotations, motion.root_positions, motion.fps,
                  motion.translations)


def load_upper9(path) -> Motion:
    """A `zeggs_upper9` .npy (T, 9, 7) -> Motion on zeggs_upper9_skeleton() at 60 fps.
    Per-frame local offsets go into `translations`, so FK reproduces the stored positions."""
    path = Path(path)
    try:
        array = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as error:
        raise MotionFileError(f"cannot read {path} as a .npy array: {error}") from error
    if array.ndim != 3 or array.shape[1:] != (9, 7):
        raise MotionFileError(f"{path}: expected a ZEGGS upper-body array of shape (frames, 9, 7) "
                              f"[px py pz qx qy qz qw per joint], got {array.shape}")
    if array.shape[0] < 2:
        raise MotionFileError(f"{path}: the array has {array.shape[0]} frames; need at least 2")
    if not np.isfinite(array).all():
        raise MotionFileError(f"{path}: the array contains NaN or infinite values")
    norms = np.linalg.norm(array[..., 3:], axis=-1)
    if np.abs(norms - 1.0).max() > 1e-3:
        raise MotionFileError(f"{path}: the quaternions (last 4 values per joint) are not unit length; "
                              "this is not a ZEGGS upper9 array")
    return upper9_from_arrays(array[..., :3], array[..., 3:], UPPER9_FPS)


def upper9_from_arrays(positions, global_quats, fps) -> Motion:
    return motion_from_globals(UPPER9_NAMES, UPPER9_PARENTS, np.asarray(positions, dtype=np.float64),
                               rot.quat_continuity(global_quats, axis=0), fps, rest_offsets=UPPER9_OFFSETS.copy())


def upper9_arrays(motion: Motion) -> np.ndarray:
    """Motion on a skeleton containing the 9 ZEGGS joints -> (T, 9, 7) array in the upper9 format
    (global positions in metres, global xyzw quaternions with the upper9 sign rule)."""
    from .skeleton import fk

    indices = [motion.skeleton.index(n) for n in UPPER9_NAMES]
    positions, globals_ = fk(motion)
    q = globals_[:, indices]
    # sign rule of the stored arrays: w > 0 if |w| > 0.5, else the largest of |x|,|y|,|z| positive
    big_w = np.abs(q[..., 3]) > 0.5
    largest = np.take_along_axis(q[..., :3], np.abs(q[..., :3]).argmax(-1)[..., None], -1)[..., 0]
    sign = np.where(big_w, np.sign(q[..., 3]), np.sign(largest))
    q = q * np.where(sign == 0, 1.0, sign)[..., None]
    return np.concatenate([positions[:, indices], q], axis=-1)


# --- the 067 BVH --------------------------------------------------------------------------------

def _arm_groups(names):
    """(shoulder index, descendants whose channels changed, descendants whose OFFSETs changed)
    for the right and left arm, found by name (README numbering: 9, 10-33, 35, 36-59)."""
    groups = {}
    for side in ("Right", "Left"):
        try:
            shoulder = names.index(f"{side}Shoulder")
            arm_end = names.index(f"{side}ArmEnd")
        except ValueError:
            raise MotionFileError(f"not a ZEGGS skeleton: no {side}Shoulder/{side}ArmEnd joint") from None
        channel_joints = [j for j in range(shoulder + 1, arm_end)]
        offset_joints = [j for j in channel_joints if names[j] != f"{side}ForeArmEnd"]
        groups[side] = (shoulder, channel_joints, offset_joints)
    return groups


def undo_067_arm_substitution(parsed: BVHData) -> BVHData:
    """Exact inverse of the arm re-expression in the UnifiedGesture copy of 067 (README):
    RightShoulder (Z'+90, -X', Y'), right descendants (Z', -X', Y'), LeftShoulder (Z'-90, X', -Y'),
    left descendants (Z', X', -Y'); OFFSETs right (x', y', z') -> (y', -x', z'), left -> (-y', x', z')."""
    data = parsed.data.copy()
    offsets = parsed.offsets.copy()
    for side, (shoulder, channel_joints, offset_joints) in _arm_groups(parsed.names).items():
        sign = 1.0 if side == "Right" else -1.0
        for j in [shoulder] + channel_joints:
            order, cols = parsed.layout[j][2], parsed.layout[j][3]
            if order != "ZYX":
                raise MotionFileError(f"{parsed.path}: joint {parsed.names[j]} has rotation order {order}; "
                                      "the 067 correction expects ZYX")
            z, y, x = (data[:, c].copy() for c in cols)
            data[:, cols[0]] = z + (sign * 90.0 if j == shoulder else 0.0)
            data[:, cols[1]] = -sign * x
            data[:, cols[2]] = sign * y
        for j in offset_joints:
            ox, oy, oz = offsets[j]
            offsets[j] = (sign * oy, -sign * ox, oz)
    return BVHData(parsed.path, parsed.names, parsed.parents, offsets, parsed.end_sites, parsed.layout, data,
                   parsed.frame_time)


# zero-length leaves only the ZEGGS export has; with them a -x RightArm OFFSET means re-expressed
# arms (other T-pose skeletons such as Trinity's also have arm OFFSETs along -x)
ZEGGS_LEAVES = ("RightForeArmEnd", "RightArmEnd", "LeftForeArmEnd", "LeftArmEnd", "RightUpLegEnd")


def is_zeggs_skeleton(names) -> bool:
    names = {n.rsplit(":", 1)[-1] for n in names}
    return all(n in names for n in ZEGGS_LEAVES + ("RightShoulder", "LeftShoulder"))


def read_zeggs_bvh(path, correct_arms: bool | None = None) -> Motion:
    """Full 75-joint ZEGGS Motion in metres (joint names without any "namespace:" prefix).
    correct_arms=None applies the 067 inverse when the file has the ZEGGS joint set and its arms
    are in the re-expressed T-pose frames (RightArm OFFSET along -x), else leaves them."""
    parsed = parse_bvh(path)
    parsed.names = [n.rsplit(":", 1)[-1] for n in parsed.names]  # drop "namespace:" prefixes
    if correct_arms is None:
        if not is_zeggs_skeleton(parsed.names) or "RightArm" not in parsed.names:
            raise MotionFileError(f"{path}: not a ZEGGS BVH (it lacks the ZEGGS joints "
                                  f"{', '.join(ZEGGS_LEAVES)}, RightArm); read it with core.motion.bvh.read_bvh")
        arm = parsed.offsets[parsed.names.index("RightArm")]
        correct_arms = arm[0] < -0.5 * np.linalg.norm(arm)
    if correct_arms:
        parsed = undo_067_arm_substitution(parsed)
    motion, _ = bvh_to_motion(parsed, scale=0.01)
    return motion


def zeggs_bvh_to_upper9(motion: Motion) -> Motion:
    """A full ZEGGS (or same-named) Motion -> 9-joint Motion on zeggs_upper9_skeleton(),
    the README's derivation (FK, take the 9 joints; translations keep the exact positions)."""
    sub = motion.subset(UPPER9_NAMES)
    return _with_model_skeleton(sub)

