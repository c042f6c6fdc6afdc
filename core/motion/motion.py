"""Motion: per-frame local joint rotations (exp-map) plus a root trajectory on a Skeleton."""
from dataclasses import dataclass

import numpy as np

from . import rotations as rot
from .skeleton import MIRROR, Skeleton, fk, mirror_expmap, with_ancestors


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

    def rigid(self) -> "Motion":
        """The same rotations on the skeleton's rest offsets (no per-frame translations)."""
        return Motion(self.skeleton, self.rotations, self.root_positions, self.fps)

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
        """Resample to `fps`: a cubic (Catmull-Rom) curve through the exp-maps, root and
        translations, so that velocity stays continuous across the input frames (slerp's
        straight pieces put a kink at every one, which adds jerk).
        Output frame k is the pose at time k / fps; default length round(T * fps / self.fps).
        Input frames are met exactly; times past the last one hold the last pose."""
        source = self.sample_times(fps, frames)
        return Motion(self.skeleton, catmull_rom(self.rotations, source), catmull_rom(self.root_positions, source),
                      float(fps), None if self.translations is None else catmull_rom(self.translations, source))

    def sample_times(self, fps: float, frames: int | None = None) -> np.ndarray:
        """Fractional frame indices of this motion at which `resample` samples its output frames
        (for `catmull_rom` of values derived from it)."""
        if frames is None:
            frames = int(round(self.num_frames * fps / self.fps))
        if frames < 1:
            raise ValueError("resampling would leave no frames")
        return np.clip(np.arange(frames) * (self.fps / fps), 0.0, self.num_frames - 1)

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

    def pruned(self, keep) -> "Motion":
        """The same motion without the joints that neither are in `keep` (names) nor lie above one
        of them (end sites, toes and fingertips a rig does not map): columns dropped, every kept
        joint's pose as it was. The root always stays."""
        sk = self.skeleton
        wanted = with_ancestors(sk.parents, [0] + [sk.index(name) for name in keep])
        if len(wanted) == sk.num_joints:
            return self
        kept = sorted(wanted)
        column = {j: k for k, j in enumerate(kept)}
        skeleton = Skeleton([sk.names[j] for j in kept], [column.get(int(sk.parents[j]), -1) for j in kept],
                            sk.offsets[kept], sk.rest_rotations[kept],
                            {column[j]: v for j, v in sk.end_sites.items() if j in column})
        return Motion(skeleton, self.rotations[:, kept], self.root_positions, self.fps,
                      None if self.translations is None else self.translations[:, kept])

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


def catmull_rom(values: np.ndarray, source: np.ndarray, block: int = 8192) -> np.ndarray:
    """values (T, ...) sampled at the fractional frame indices `source` (in [0, T - 1]) on the
    Catmull-Rom spline through them (tangents from the neighbours; one-sided at the ends). Local:
    block by block, so hours of motion need no copies of the whole array."""
    from scipy.sparse import csr_matrix

    values = np.asarray(values, dtype=np.float64)
    last = len(values) - 1
    flat = values.reshape(len(values), -1)
    out = np.empty((len(source), flat.shape[1]))
    for begin in range(0, len(source), block):
        s = source[begin:begin + block]
        i = np.floor(s).astype(np.int64)
        w = s - i
        w2, w3 = w * w, w * w * w
        # the spline is linear in its four points: one weight per point and output frame (the
        # Hermite basis with tangents (p2 - p0) / 2 and (p3 - p1) / 2), applied as a sparse
        # matrix with four entries a row (the same sums, in the same order, as four products)
        h10, h11 = 0.5 * (w3 - 2 * w2 + w), 0.5 * (w3 - w2)
        weights = np.stack((-h10, 2 * w3 - 3 * w2 + 1 - h11, 3 * w2 - 2 * w3 + h10, h11), axis=1)
        points = np.clip(i[:, None] + np.arange(-1, 3), 0, last)
        spline = csr_matrix((weights.ravel(), points.ravel(), np.arange(0, 4 * len(s) + 1, 4)), shape=(len(s), len(values)))
        out[begin:begin + block] = spline @ flat
    return out.reshape((len(source),) + values.shape[1:])
