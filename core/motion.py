"""Motion: per-frame local joint rotations (exp-map) plus a root trajectory on a Skeleton."""
from dataclasses import dataclass

import numpy as np

from . import rotations as rot
from .skeleton import MIRROR, Skeleton, fk, mirror_expmap


@dataclass
class Motion:
    skeleton: Skeleton
    rotations: np.ndarray       # (T, J, 3) exp-map, radians, local, continuous in time
    root_positions: np.ndarray  # (T, 3) metres, global position of joint 0
    fps: float
    translations: np.ndarray = None  # (T, J, 3) per-frame local offsets (None = rest offsets)

    def __post_init__(self):
        self.rotations = np.asarray(self.rotations, dtype=np.float64)
        self.root_positions = np.asarray(self.root_positions, dtype=np.float64)
        if self.translations is not None:
            self.translations = np.asarray(self.translations, dtype=np.float64)
        frames, joints = self.rotations.shape[:2] if self.rotations.ndim == 3 else (None, None)
        if self.rotations.ndim != 3 or self.rotations.shape[2] != 3 or joints != self.skeleton.num_joints:
            raise ValueError(f"rotations must be (T, {self.skeleton.num_joints}, 3), got {self.rotations.shape}")
        if self.root_positions.shape != (frames, 3):
            raise ValueError(f"root_positions must be ({frames}, 3), got {self.root_positions.shape}")
        if self.translations is not None and self.translations.shape != self.rotations.shape:
            raise ValueError(f"translations must be {self.rotations.shape}, got {self.translations.shape}")
        if not (self.fps > 0):
            raise ValueError(f"fps must be positive, got {self.fps}")

    @property
    def num_frames(self) -> int:
        return self.rotations.shape[0]

    @property
    def duration(self) -> float:
        return self.num_frames / self.fps

    def copy(self) -> "Motion":
        return Motion(self.skeleton.copy(), self.rotations.copy(), self.root_positions.copy(), self.fps,
                      None if self.translations is None else self.translations.copy())

    def local_quaternions(self) -> np.ndarray:
        """(T, J, 4) xyzw local rotations (without rest rotations), sign-continuous in time."""
        return rot.quat_continuity(rot.expmap_to_quat(self.rotations), axis=0)

    def global_positions(self) -> np.ndarray:
        return fk(self)[0]

    def slice(self, start: int, stop: int) -> "Motion":
        return Motion(self.skeleton, self.rotations[start:stop].copy(), self.root_positions[start:stop].copy(),
                      self.fps, None if self.translations is None else self.translations[start:stop].copy())

    def with_length(self, frames: int) -> "Motion":
        """Cut to `frames`, or extend by holding the last pose (used to match audio length exactly)."""
        if frames <= self.num_frames:
            return self.slice(0, frames)
        extra = frames - self.num_frames

        def hold(a):
            return None if a is None else np.concatenate([a, np.repeat(a[-1:], extra, axis=0)], axis=0)

        return Motion(self.skeleton, hold(self.rotations), hold(self.root_positions), self.fps,
                      hold(self.translations))

    def resample(self, fps: float, frames: int | None = None) -> "Motion":
        """Resample to `fps`: slerp of local rotations, linear root and translations.
        Output frame k is the pose at time k / fps; default length round(T * fps / self.fps).
        Times past the last input frame hold the last pose."""
        if frames is None:
            frames = int(round(self.num_frames * fps / self.fps))
        if frames < 1:
            raise ValueError("resampling would leave no frames")
        source = np.arange(frames) * (self.fps / fps)
        source = np.clip(source, 0.0, self.num_frames - 1)
        lower = np.floor(source).astype(np.int64)
        upper = np.minimum(lower + 1, self.num_frames - 1)
        weight = source - lower
        quats = self.local_quaternions()
        q = rot.quat_slerp(quats[lower], quats[upper], np.repeat(weight[:, None], quats.shape[1], axis=1))
        rotations = rot.quat_to_expmap_continuous(q, axis=0)

        def lerp(a):
            if a is None:
                return None
            w = weight.reshape(-1, *([1] * (a.ndim - 1)))
            return a[lower] * (1.0 - w) + a[upper] * w

        return Motion(self.skeleton, rotations, lerp(self.root_positions), float(fps), lerp(self.translations))

    def mirrored(self, keep_skeleton: bool = False) -> "Motion":
        """Left/right mirror: reflect x and swap sides by joint name.
        On the mirrored skeleton the global positions are exactly the reflected ones (and mirroring
        twice is the identity). keep_skeleton=True keeps this skeleton's bone lengths (augmentation
        for models that only see rotations)."""
        partner = self.skeleton.mirror_indices()
        rotations = rot.expmap_continuity(mirror_expmap(self.rotations[:, partner]), axis=0)
        root = self.root_positions @ MIRROR.T
        translations = None if self.translations is None else self.translations[:, partner] @ MIRROR.T
        skeleton = self.skeleton if keep_skeleton else self.skeleton.mirrored()
        if keep_skeleton:
            translations = None
        return Motion(skeleton, rotations, root, self.fps, translations)

    def subset(self, names) -> "Motion":
        """Motion on the joints `names` with the same global positions and rotations per frame.
        Local offsets to the nearest kept ancestor vary over time when joints in between rotate;
        they go into `translations`, and the subset skeleton gets their time mean as rest offsets."""
        indices, parents = self.skeleton.subset_indices(names)
        positions, globals_ = fk(self)
        positions, globals_ = positions[:, indices], globals_[:, indices]
        return motion_from_globals(list(names), parents, positions, globals_, self.fps)


def motion_from_globals(names, parents, positions, global_quats, fps, rest_offsets=None) -> Motion:
    """Motion with identity rest rotations from global positions (T, J, 3) and rotations (T, J, 4).
    Per-frame local offsets become `translations`; rest offsets default to their time mean."""
    parents = np.asarray(parents)
    global_quats = rot.quat_normalize(global_quats)
    frames, joints = positions.shape[:2]
    local = np.zeros((frames, joints, 4))
    translations = np.zeros((frames, joints, 3))
    local[:, 0] = global_quats[:, 0]
    translations[:, 0] = positions[:, 0]
    for j in range(1, joints):
        p = parents[j]
        inverse = rot.quat_inv(global_quats[:, p])
        local[:, j] = rot.quat_mul(inverse, global_quats[:, j])
        translations[:, j] = rot.quat_apply(inverse, positions[:, j] - positions[:, p])
    if rest_offsets is None:
        rest_offsets = translations.mean(axis=0)
        rest_offsets[0] = positions[0, 0]
    skeleton = Skeleton(names, parents, rest_offsets)
    rotations = rot.quat_to_expmap_continuous(local, axis=0)
    return Motion(skeleton, rotations, positions[:, 0].copy(), float(fps), translations)
