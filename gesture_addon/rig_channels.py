"""Blender armatures as core skeletons and their pose-bone rotation channels (bpy-free, numpy).

`ArmatureRest` holds the arrays exported from bpy once; `armature_skeleton(rest)` makes it a core
Skeleton: joint 0 is a virtual root for the armature object (its world transform, z-up -> y-up),
every bone follows with its rest rotation relative to its parent, so that a Motion on that skeleton
holds exactly the pose bones' basis rotations (`rotation_quaternion` / `rotation_euler` /
axis-angle channels), and `bone_channels` / `channels_to_expmap` convert them to and from each
bone's rotation mode (the maths: core.motion.rotations). The main thread (rest export, the
exchange with a worker) uses only numpy.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import RetargetError
from ..core.motion import rotations as rot
from ..core.motion.motion import Motion
from ..core.motion.skeleton import Skeleton

# Blender z-up world <- core y-up world (x stays, y -> z, z -> -y: a character facing +z faces -y).
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
ARMATURE_ROOT = "__armature__"


# --- Blender armatures as core skeletons ------------------------------------------------------

@dataclass
class ArmatureRest:
    """Arrays exported from bpy once: bone names (parents first), parent indices (-1 = none),
    `bone.matrix_local` (J, 4, 4) in armature space and the object's `matrix_world` (4, 4)."""
    names: list
    parents: np.ndarray
    matrix_local: np.ndarray
    matrix_world: np.ndarray

    def __post_init__(self):
        self.names = list(self.names)
        self.parents = np.asarray(self.parents, dtype=np.int64)
        self.matrix_local = np.asarray(self.matrix_local, dtype=np.float64).reshape(-1, 4, 4)
        self.matrix_world = np.asarray(self.matrix_world, dtype=np.float64).reshape(4, 4)

    @property
    def object_scale(self) -> float:
        return float(np.cbrt(abs(np.linalg.det(self.matrix_world[:3, :3])))) or 1.0

    def object_rotation(self) -> np.ndarray:
        return _orthonormal(self.matrix_world[:3, :3])

    def skeleton(self) -> Skeleton:
        return armature_skeleton(self)


def _orthonormal(m):
    """The nearest rotations to matrices (..., 3, 3) (their polar factors; a reflection flipped)."""
    u, _s, vt = np.linalg.svd(np.asarray(m, dtype=np.float64))
    flip = np.linalg.det(u @ vt) < 0
    u[..., :, -1] *= np.where(flip, -1.0, 1.0)[..., None]
    return u @ vt


def armature_skeleton(rest: ArmatureRest) -> Skeleton:
    """Core Skeleton (y-up world units) of an armature: joint 0 is the object, joint k + 1 bone k."""
    names, parents = rest.names, np.asarray(rest.parents, dtype=np.int64)
    order = _parents_first(parents)
    if order != list(range(len(names))):
        raise RetargetError("bones must be listed parents first (export them in that order)")
    count = len(names) + 1
    offsets = np.zeros((count, 3))
    rest_q = np.zeros((count, 4))
    offsets[0] = Y_UP_TO_Z_UP.T @ rest.matrix_world[:3, 3]
    rest_q[0] = rot.matrix_to_quat(Y_UP_TO_Z_UP.T @ rest.object_rotation())
    joint_parents = np.concatenate([[-1], np.where(parents < 0, 0, parents + 1)]).astype(np.int64)
    if len(names):
        bone_rot = _orthonormal(rest.matrix_local[:, :3, :3])
        heads = rest.matrix_local[:, :3, 3]
        root = parents < 0
        parent = np.where(root, 0, parents)
        # a bone's rest in its parent's frame; a root bone's in the object's
        frame = np.where(root[:, None, None], np.eye(3), np.swapaxes(bone_rot[parent], 1, 2))
        offsets[1:] = rest.object_scale * np.einsum("kij,kj->ki", frame, heads - np.where(root[:, None], 0.0, heads[parent]))
        rest_q[1:] = rot.matrix_to_quat(frame @ bone_rot)
    return Skeleton([ARMATURE_ROOT] + names, joint_parents, offsets, rest_q)


def _parents_first(parents):
    return list(range(len(parents))) if all(int(p) < j for j, p in enumerate(parents)) else None


def parents_first_order(parents) -> list:
    """A bone order in which every parent precedes its children (stable)."""
    parents = [int(p) for p in parents]
    order, placed = [], set()
    children = {}
    for j, p in enumerate(parents):
        children.setdefault(p, []).append(j)
    stack = list(reversed(children.get(-1, [])))
    while stack:
        j = stack.pop()
        order.append(j)
        placed.add(j)
        stack.extend(reversed(children.get(j, [])))
    if len(order) != len(parents):
        raise RetargetError("the bone hierarchy has a cycle")
    return order


# --- rotation channels of Blender pose bones ---------------------------------------------------

def bone_channels(rotations_expmap, mode: str) -> np.ndarray:
    """Local rotations (T, 3) exp-map -> channel values continuous in time:
    'QUATERNION' (T, 4) w, x, y, z; 'AXIS_ANGLE' (T, 4) angle, x, y, z; euler modes (T, 3) x, y, z.
    (T, n, 3): n bones of the same mode at once -> (T, n, 4|3)."""
    return quaternion_channels(rot.expmap_to_quat(np.asarray(rotations_expmap, dtype=np.float64)), mode)


def quaternion_channels(quaternions, mode: str) -> np.ndarray:
    """bone_channels of local rotations given as (T, 4) or (T, n, 4) xyzw quaternions."""
    q = np.asarray(quaternions, dtype=np.float64)
    if mode == "QUATERNION":   # the same arithmetic for all bones at once
        return rot.quat_continuity(q, axis=0)[..., [3, 0, 1, 2]]
    if q.ndim == 3:
        return np.stack([quaternion_channels(q[:, k], mode) for k in range(q.shape[1])], axis=1)
    if mode == "AXIS_ANGLE":
        r = rot.quat_to_expmap_continuous(q, axis=0)
        angle = np.linalg.norm(r, axis=-1)
        axis = np.where(angle[:, None] > 1e-9, r / np.maximum(angle, 1e-12)[:, None], [0.0, 1.0, 0.0])
        return np.concatenate([angle[:, None], axis], axis=1)
    if mode in rot.EULER_MODES:
        return rot.quat_to_euler_mode_nearest(q, mode)
    raise RetargetError(f"unknown rotation mode {mode!r}")


def channels_to_expmap(values, mode: str) -> np.ndarray:
    """Inverse of `bone_channels`: (T, 3|4) channel values -> (T, 3) exp-maps (continuous)."""
    v = np.asarray(values, dtype=np.float64)
    if mode == "QUATERNION":
        return rot.quat_to_expmap_continuous(_channel_quats(v), axis=0)
    if mode == "AXIS_ANGLE":
        axis = v[:, 1:4] / np.maximum(np.linalg.norm(v[:, 1:4], axis=-1, keepdims=True), 1e-12)
        return rot.expmap_continuity(axis * v[:, :1], axis=0)
    if mode in rot.EULER_MODES:
        return rot.expmap_continuity(rot.euler_mode_to_expmap(v, mode), axis=0)
    raise RetargetError(f"unknown rotation mode {mode!r}")


def channels_to_quat(values, mode: str) -> np.ndarray:
    """(T, 3|4) channel values -> (T, 4) xyzw quaternions, continuous in sign (quaternion
    channels normalised as they are, without the round trip through exp-maps)."""
    v = np.asarray(values, dtype=np.float64)
    if mode == "QUATERNION":
        return rot.quat_continuity(_channel_quats(v), axis=0)
    return rot.expmap_to_quat(channels_to_expmap(v, mode))


def _channel_quats(values) -> np.ndarray:
    """Blender's wxyz quaternion channels -> unit xyzw quaternions."""
    q = values[:, [1, 2, 3, 0]]
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)


def bone_location(motion: Motion, joint: int, object_scale: float = 1.0) -> np.ndarray | None:
    """Pose-bone `location` channel (T, 3), armature units in the bone's rest frame, of joint
    `joint` (= bone index + 1) of a motion on an `armature_skeleton`; None when it does not move.
    Blender: pose head = parent pose @ (Rest_p^-1 Rest_j) @ location, so location = rest_j^-1 d / s."""
    skeleton = motion.skeleton
    if skeleton.names[0] != ARMATURE_ROOT:
        raise RetargetError("bone_location needs a motion on an armature_skeleton")
    if motion.translations is None:
        return None
    d = motion.translations[:, joint] - skeleton.offsets[joint]
    if not np.any(np.abs(d) > 0):
        return None
    rest_inv = rot.quat_inv(skeleton.rest_rotations[joint])
    return rot.quat_apply(rest_inv[None], d) / object_scale


def armature_motion(rest: ArmatureRest, basis_expmap: np.ndarray, fps: float,
                    locations: dict | None = None) -> Motion:
    """Motion on `armature_skeleton(rest)` from pose-bone basis rotations (T, bones, 3) exp-map and
    optional basis locations {bone_index: (T, 3)} (e.g. read back from an Action)."""
    skeleton = armature_skeleton(rest)
    frames = basis_expmap.shape[0]
    rotations = np.zeros((frames, skeleton.num_joints, 3))
    rotations[:, 1:] = basis_expmap
    root = np.repeat(skeleton.offsets[None, 0], frames, axis=0)
    translations = None
    if locations:
        translations = np.repeat(skeleton.offsets[None], frames, axis=0)
        scale = rest.object_scale
        for k, loc in locations.items():
            translations[:, k + 1] += scale * rot.quat_apply(skeleton.rest_rotations[k + 1][None], np.asarray(loc))
    return Motion(skeleton, rotations, root, float(fps), translations)
