"""Blender armatures as core skeletons and their pose-bone rotation channels (bpy-free, numpy).

`ArmatureRest` holds the arrays exported from bpy once; `armature_skeleton(rest)` makes it a core
Skeleton: joint 0 is a virtual root for the armature object (its world transform, z-up -> y-up),
every bone follows with its rest rotation relative to its parent, so that a Motion on that skeleton
holds exactly the pose bones' basis rotations (`rotation_quaternion` / `rotation_euler` /
axis-angle channels), and `bone_channels` / `channels_to_expmap` convert them to and from each
bone's rotation mode. The main thread (rest export, the exchange with a worker) uses only numpy.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..core.errors import RetargetError

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

    from ..core.motion.motion import Motion
    from ..core.motion.skeleton import Skeleton

# Blender z-up world <- core y-up world (x stays, y -> z, z -> -y: a character facing +z faces -y).
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
ARMATURE_ROOT = "__armature__"
EULER_MODES = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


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
    u, _s, vt = np.linalg.svd(np.asarray(m, dtype=np.float64))
    r = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = u @ vt
    return r


def armature_skeleton(rest: ArmatureRest) -> Skeleton:
    """Core Skeleton (y-up world units) of an armature: joint 0 is the object, joint k + 1 bone k."""
    from scipy.spatial.transform import Rotation

    from ..core.motion.skeleton import Skeleton

    names, parents = rest.names, rest.parents
    order = _parents_first(parents)
    if order != list(range(len(names))):
        raise RetargetError("bones must be listed parents first (export them in that order)")
    scale = rest.object_scale
    r_obj = rest.object_rotation()
    bone_rot = np.stack([_orthonormal(m[:3, :3]) for m in rest.matrix_local]) if len(names) else np.zeros((0, 3, 3))
    heads = rest.matrix_local[:, :3, 3]
    count = len(names) + 1
    offsets = np.zeros((count, 3))
    rest_q = np.zeros((count, 4))
    offsets[0] = Y_UP_TO_Z_UP.T @ rest.matrix_world[:3, 3]
    rest_q[0] = Rotation.from_matrix(Y_UP_TO_Z_UP.T @ r_obj).as_quat()
    joint_parents = np.zeros(count, dtype=np.int64)
    joint_parents[0] = -1
    for k in range(len(names)):
        p = int(parents[k])
        if p < 0:
            joint_parents[k + 1] = 0
            offsets[k + 1] = scale * heads[k]
            rest_q[k + 1] = Rotation.from_matrix(bone_rot[k]).as_quat()
        else:
            joint_parents[k + 1] = p + 1
            offsets[k + 1] = scale * (bone_rot[p].T @ (heads[k] - heads[p]))
            rest_q[k + 1] = Rotation.from_matrix(bone_rot[p].T @ bone_rot[k]).as_quat()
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
    from ..core.motion import rotations as rot

    return quaternion_channels(rot.expmap_to_quat(np.asarray(rotations_expmap, dtype=np.float64)), mode)


def quaternion_channels(quaternions, mode: str) -> np.ndarray:
    """bone_channels of local rotations given as (T, 4) or (T, n, 4) xyzw quaternions."""
    from scipy.spatial.transform import Rotation

    from ..core.motion import rotations as rot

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
    if mode in EULER_MODES:
        return _continuous_euler(Rotation.from_quat(q), mode)
    raise RetargetError(f"unknown rotation mode {mode!r}")


def channels_to_expmap(values, mode: str) -> np.ndarray:
    """Inverse of `bone_channels`: (T, 3|4) channel values -> (T, 3) exp-maps (continuous)."""
    from scipy.spatial.transform import Rotation

    from ..core.motion import rotations as rot

    v = np.asarray(values, dtype=np.float64)
    if mode == "QUATERNION":
        q = v[:, [1, 2, 3, 0]]
        q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
        return rot.quat_to_expmap_continuous(q, axis=0)
    if mode == "AXIS_ANGLE":
        axis = v[:, 1:4] / np.maximum(np.linalg.norm(v[:, 1:4], axis=-1, keepdims=True), 1e-12)
        return rot.expmap_continuity(axis * v[:, :1], axis=0)
    if mode in EULER_MODES:
        order = mode.lower()
        angles = v[:, ["xyz".index(a) for a in order]]
        return rot.expmap_continuity(Rotation.from_euler(order, angles).as_rotvec(), axis=0)
    raise RetargetError(f"unknown rotation mode {mode!r}")


def _continuous_euler(rotation: Rotation, mode: str) -> np.ndarray:
    """Blender euler mode 'XYZ' is R = Rz Ry Rx (scipy extrinsic 'xyz'). Each frame picks, of the
    two equivalent angle triples and their 2 pi shifts, the one closest to the previous frame."""
    import warnings

    order = mode.lower()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gimbal lock: still a valid triple
        first = rotation.as_euler(order)
    second = np.stack([first[:, 0] + np.pi, np.pi - first[:, 1], first[:, 2] + np.pi], axis=1)
    out = _euler_first_family(first, second)
    previous = None
    for t in range(len(first) if out is None else 0):
        best = None
        for candidate in (first[t], second[t]):
            if previous is not None:
                candidate = candidate + 2 * np.pi * np.round((previous - candidate) / (2 * np.pi))
            else:
                candidate = (candidate + np.pi) % (2 * np.pi) - np.pi
            cost = 0.0 if previous is None else float(np.sum((candidate - previous) ** 2))
            if previous is None:
                cost = float(np.sum(candidate ** 2))
            if best is None or cost < best[0]:
                best = (cost, candidate)
        if out is None:
            out = np.empty_like(first)
        out[t] = previous = best[1]
    result = np.empty_like(out)
    for k, axis in enumerate(order):
        result[:, "xyz".index(axis)] = out[:, k]
    return result


def _euler_first_family(first, second):
    """The frame-by-frame choice of `_continuous_euler` in one go when it never leaves the first
    family of triples (no frame near gimbal lock): each angle unwrapped by whole turns. None when
    some frame would take the other family (the caller then walks the frames)."""
    turn = 2 * np.pi
    start = (first[0] + np.pi) % turn - np.pi
    if np.sum(start ** 2) > np.sum(((second[0] + np.pi) % turn - np.pi) ** 2):
        return None
    turns = np.round((start - first[0]) / turn) + np.concatenate(
        [np.zeros((1, 3)), np.cumsum(np.round((first[:-1] - first[1:]) / turn), axis=0)])
    out = first + turn * turns
    out[0] = start
    previous = out[:-1]
    other = second[1:] + turn * np.round((previous - second[1:]) / turn)
    if (np.sum((other - previous) ** 2, axis=1) < np.sum((out[1:] - previous) ** 2, axis=1)).any():
        return None
    return out


def bone_location(motion: Motion, joint: int, object_scale: float = 1.0) -> np.ndarray | None:
    """Pose-bone `location` channel (T, 3), armature units in the bone's rest frame, of joint
    `joint` (= bone index + 1) of a motion on an `armature_skeleton`; None when it does not move.
    Blender: pose head = parent pose @ (Rest_p^-1 Rest_j) @ location, so location = rest_j^-1 d / s."""
    from ..core.motion import rotations as rot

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
    from ..core.motion import rotations as rot
    from ..core.motion.motion import Motion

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
