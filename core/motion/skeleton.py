"""Skeleton (joint hierarchy with rest offsets) and forward kinematics. Metres, y up, faces +z."""
import re
from dataclasses import dataclass, field

import numpy as np

from . import rotations as rot

_REST_CACHE: dict = {}   # Skeleton.rest_globals

# Reflection across the x = 0 plane (left <-> right for a character facing +z).
MIRROR = np.diag([-1.0, 1.0, 1.0])


@dataclass
class Skeleton:
    names: list
    parents: np.ndarray
    offsets: np.ndarray
    rest_rotations: np.ndarray = None
    # BVH "End Site" offsets of leaf joints (joint index -> (3,) metres); kept only so that
    # written BVH files keep their end bones. Not used by FK.
    end_sites: dict = field(default_factory=dict)

    def __post_init__(self):
        self.names = list(self.names)
        self.parents = np.asarray(self.parents, dtype=np.int64)
        self.offsets = np.asarray(self.offsets, dtype=np.float64).reshape(-1, 3)
        count = len(self.names)
        if self.rest_rotations is None:
            self.rest_rotations = np.tile([0.0, 0.0, 0.0, 1.0], (count, 1))
        self.rest_rotations = np.asarray(self.rest_rotations, dtype=np.float64).reshape(-1, 4)
        if not (len(self.parents) == len(self.offsets) == len(self.rest_rotations) == count):
            raise ValueError("names, parents, offsets and rest_rotations must have one entry per joint")
        for j, p in enumerate(self.parents):
            if (j == 0) != (p < 0) or p >= j:
                raise ValueError(f"joint {self.names[j]!r}: parents must come before children, one root first")
        if len(set(self.names)) != count:
            raise ValueError("joint names must be unique")

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no joint {name!r} in skeleton ({', '.join(self.names[:8])}, ...)") from None

    def children(self, j: int) -> list:
        return [c for c, p in enumerate(self.parents) if p == j]

    def copy(self) -> "Skeleton":
        return Skeleton(list(self.names), self.parents.copy(), self.offsets.copy(),
                        self.rest_rotations.copy(), {k: v.copy() for k, v in self.end_sites.items()})

    def rest_key(self) -> tuple:
        """What the rest pose is made of, as a dictionary key (caches of rest-pose work)."""
        return (tuple(self.names), self.parents.tobytes(), self.offsets.tobytes(), self.rest_rotations.tobytes())

    def rest_globals(self):
        """Global positions (1, J, 3) and rotations (1, J, 4) of the rest pose (all rotations zero).
        Kept for the last few skeletons seen: a transfer asks for them a dozen times, and a
        rig's FK of its hundreds of bones is not free."""
        key = self.rest_key()
        if key not in _REST_CACHE:
            if len(_REST_CACHE) >= 8:
                _REST_CACHE.pop(next(iter(_REST_CACHE)))
            zero = np.zeros((1, self.num_joints, 3))
            _REST_CACHE[key] = fk_arrays(self, zero, self.offsets[None, 0])  # a frame axis of length 1
        positions, quats = _REST_CACHE[key]
        return positions.copy(), quats.copy()

    def height(self) -> float:
        """Vertical extent of the rest pose (units of the offsets)."""
        positions, _ = self.rest_globals()
        return float(np.ptp(positions[0, :, 1]))

    def subset_indices(self, names) -> tuple:
        """Indices of `names` in this skeleton and their parents in the subset (nearest kept ancestor)."""
        indices = [self.index(n) for n in names]
        if sorted(indices) != indices:
            raise ValueError("subset names must keep the skeleton's parent-before-child order")
        new_parents = []
        for k, j in enumerate(indices):
            p = self.parents[j]
            while p >= 0 and p not in indices:
                p = self.parents[p]
            if p < 0 and k > 0:
                raise ValueError(f"joint {names[k]!r} has no ancestor in the subset (the root must be kept)")
            new_parents.append(indices.index(p) if p >= 0 else -1)
        return indices, np.array(new_parents)

    def subset(self, names) -> "Skeleton":
        """Skeleton on the joints `names`; offsets to the nearest kept ancestor in the rest pose."""
        indices, new_parents = self.subset_indices(names)
        positions, rotations = self.rest_globals()
        positions, rotations = positions[0], rotations[0]
        offsets = np.zeros((len(indices), 3))
        rest = np.zeros((len(indices), 4))
        for k, j in enumerate(indices):
            p = new_parents[k]
            if p < 0:
                offsets[k] = positions[j]  # rest position of the new root
                rest[k] = rotations[j]
            else:
                pj = indices[p]
                offsets[k] = rot.quat_apply(rot.quat_inv(rotations[pj]), positions[j] - positions[pj])
                rest[k] = rot.quat_mul(rot.quat_inv(rotations[pj]), rotations[j])
        return Skeleton(list(names), new_parents, offsets, rest)

    def mirror_indices(self) -> np.ndarray:
        """For each joint the index of its left/right partner (itself for centre joints)."""
        lookup = {n: i for i, n in enumerate(self.names)}
        partner = np.arange(self.num_joints)
        for i, name in enumerate(self.names):
            other = mirror_name(name)
            if other != name and other in lookup:
                partner[i] = lookup[other]
        return partner

    def mirrored(self) -> "Skeleton":
        """The reflected skeleton: joint j gets the reflected offset and rest of its partner."""
        partner = self.mirror_indices()
        offsets = self.offsets[partner] @ MIRROR.T
        rest = mirror_quat(self.rest_rotations[partner])
        ends = {j: self.end_sites[partner[j]] @ MIRROR.T for j in range(self.num_joints)
                if partner[j] in self.end_sites}
        return Skeleton(list(self.names), self.parents.copy(), offsets, rest, ends)

    def scaled(self, factor: float) -> "Skeleton":
        return Skeleton(list(self.names), self.parents.copy(), self.offsets * factor,
                        self.rest_rotations.copy(), {k: v * factor for k, v in self.end_sites.items()})

    def to_dict(self) -> dict:
        return {"names": list(self.names), "parents": self.parents.tolist(),
                "offsets": self.offsets.tolist(), "rest_rotations": self.rest_rotations.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> "Skeleton":
        return cls(data["names"], data["parents"], data["offsets"], data.get("rest_rotations"))


_SIDE_PATTERNS = [
    (re.compile(r"Left"), "Right"), (re.compile(r"Right"), "Left"),
    (re.compile(r"left"), "right"), (re.compile(r"right"), "left"),
    (re.compile(r"LEFT"), "RIGHT"), (re.compile(r"RIGHT"), "LEFT"),
]


def mirror_name(name: str) -> str:
    """Swap the side in a joint name: Left/Right anywhere, _L/_R or .L/.R suffixes, L/R prefixes
    before a capital (CMU's LHipJoint) or l_/r_ prefixes. Names without a side are returned as is."""
    base = name.rsplit(":", 1)
    prefix, core_name = (base[0] + ":", base[1]) if len(base) == 2 else ("", name)
    for pattern, replacement in _SIDE_PATTERNS:
        if pattern.search(core_name):
            other = replacement
            source = pattern.pattern
            return prefix + core_name.replace(source, other)
    for left, right in (("_L", "_R"), (".L", ".R"), ("_l", "_r"), (".l", ".r")):
        if core_name.endswith(left):
            return prefix + core_name[: -len(left)] + right
        if core_name.endswith(right):
            return prefix + core_name[: -len(right)] + left
    match = re.match(r"^([LR])([A-Z].*)$", core_name)
    if match:
        return prefix + ("R" if match.group(1) == "L" else "L") + match.group(2)
    match = re.match(r"^([lr])_(.*)$", core_name)
    if match:
        return prefix + ("r" if match.group(1) == "l" else "l") + "_" + match.group(2)
    return name


def mirror_quat(q):
    """Conjugate rotations by the x reflection: M R M for xyzw quaternions."""
    q = np.array(q, dtype=np.float64, copy=True)
    q[..., 1] *= -1.0
    q[..., 2] *= -1.0
    return q


def mirror_expmap(r):
    r = np.array(r, dtype=np.float64, copy=True)
    r[..., 1] *= -1.0
    r[..., 2] *= -1.0
    return r


def fk_arrays(skeleton: Skeleton, rotations_expmap, root_positions, translations=None, with_locals: bool = False,
              joints=None):
    """FK on raw arrays: exp-maps (T, J, 3), root positions (T, 3), optional local offsets (T, J, 3).
    Returns global positions (T, J, 3) and global rotations (T, J, 4 xyzw); with_locals: also
    the local rotations (T, J, 4) it composed (rest rotation times the joint's own).
    joints: the joints whose global pose is wanted (default all); only they and their ancestors
    are computed, the others' entries are NaN (a transfer reads a few of a whole body's joints)."""
    local = rot.expmap_to_quat(rotations_expmap)
    if (skeleton.rest_rotations != [0.0, 0.0, 0.0, 1.0]).any():   # BVH skeletons rest at identity
        local = rot.quat_mul(skeleton.rest_rotations[None], local)
    frames, count = local.shape[:2]
    positions = np.empty((frames, count, 3)) if joints is None else np.full((frames, count, 3), np.nan)
    globals_ = np.empty((frames, count, 4)) if joints is None else np.full((frames, count, 4), np.nan)
    positions[:, 0] = root_positions
    globals_[:, 0] = local[:, 0]
    # a hierarchy level at a time (the fingers of both hands in one batch): the same per-element
    # arithmetic as joint by joint, in a few calls instead of two per joint
    for js, ps in _levels(skeleton.parents, joints):
        offset = skeleton.offsets[js][None] if translations is None else translations[:, js]
        parent = globals_[:, ps]
        positions[:, js] = positions[:, ps] + rot.quat_apply(parent, offset)
        globals_[:, js] = rot.quat_mul(parent, local[:, js])
    return (positions, globals_, local) if with_locals else (positions, globals_)


def with_ancestors(parents, joints) -> set:
    """The joints (indices) and every joint above them."""
    wanted = set()
    for j in joints:
        j = int(j)
        while j >= 0 and j not in wanted:
            wanted.add(j)
            j = int(parents[j])
    return wanted


def _levels(parents, joints=None) -> list:
    """[(joints, their parents)] of each hierarchy level below the root, top down, over `joints`
    and their ancestors (default: every joint)."""
    wanted = set(range(len(parents))) if joints is None else with_ancestors(parents, joints)
    depth = [0] * len(parents)
    levels = {}
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
        if j in wanted:
            levels.setdefault(depth[j], []).append(j)
    return [(js, [int(parents[j]) for j in js]) for _, js in sorted(levels.items())]


def fk(motion, with_locals: bool = False, joints=None):
    """(global_positions (T, J, 3), global_rotations (T, J, 4 xyzw)) of a Motion (and the local
    rotations; `joints`: only those wanted, see fk_arrays)."""
    return fk_arrays(motion.skeleton, motion.rotations, motion.root_positions, motion.translations, with_locals,
                     joints)


def fk_torch(skeleton: Skeleton, rotations_expmap, root_positions):
    """Differentiable FK for training losses: exp-maps (..., J, 3), root (..., 3) -> positions (..., J, 3).
    Uses the skeleton's rest offsets (what generators output)."""
    import torch

    dtype, device = rotations_expmap.dtype, rotations_expmap.device
    rest = torch.as_tensor(skeleton.rest_rotations, dtype=dtype, device=device)
    offsets = torch.as_tensor(skeleton.offsets, dtype=dtype, device=device)
    local = rot.quat_mul_torch(rest.expand(rotations_expmap.shape[:-1] + (4,)),
                               rot.expmap_to_quat_torch(rotations_expmap))
    positions = [root_positions]
    globals_ = [local[..., 0, :]]
    for j in range(1, skeleton.num_joints):
        p = int(skeleton.parents[j])
        positions.append(positions[p] + rot.quat_apply_torch(globals_[p], offsets[j].expand_as(root_positions)))
        globals_.append(rot.quat_mul_torch(globals_[p], local[..., j, :]))
    return torch.stack(positions, dim=-2)
