"""Pose vectors for the models: Motion on the model skeleton <-> (T, C) float32.

Full channel layout per frame (C_full = 3 + 3 J):
  0, 1   root = "offset" (new checkpoints): root x and z in metres relative to the clip's mean
         position (where the speaker stands); decoding adds start_xz.
         root = "velocity" (checkpoints before it): x and z velocity in metres per second, in the
         heading frame (yaw of joint 0 about +y), v[t] = R_heading(t)^-1 (p[t] - p[t-1]) * fps,
         v[0] = 0; decoding integrates from start_xz. Integrating generated velocities lets every
         small bias add up; offsets stay where the training speakers stood, so they cannot drift
         (each window still picks its own place to stand: `settle_root` settles it about one place);
  2      root height (y, metres);
  3 ...  J * 3 exp-maps (radians) of each joint's local rotation relative to a reference pose
         (`reference`, the mean local rotation per joint over the training motion): R = R_ref . exp(v).
         Joint 0's rotation is global (heading included).
Both make the representation invariant to where the speaker stands; the heading stays in the
root rotation so decoding needs nothing else.

Why the reference pose: in the ZEGGS joint frames the arm bones lie along +y, so hanging arms sit
next to the exp-map's singularity at pi, where nearby poses have far-apart vectors and averaging
(what a regression or a denoiser does) pulls the arms up; relative to the mean pose they do not
(docs/DATA.md, "Pose representation").

Normalisation: (x - mean) / std per channel; channels whose std is below `constant_std` are
dropped (they decode to their mean), so models see `dim` channels.
"""
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..motion import rotations as rot
from ..errors import GestureError
from ..motion.motion import Motion
from ..motion.skeleton import Skeleton

ROOT_CHANNELS = 3
ROOT_MODES = {"velocity": "root_vxz_heading", "offset": "root_xz_offset"}

# Where the generated speaker stands (settle_root): the real hips' weight shifts live within about
# 4 s and stay close to that running centre; slower motion is repositioning (docs/WHOLE_BODY.md, "Root")
ROOT_SWAY_SECONDS = 4.0   # sigma of the running centre
ROOT_SWAY_KNEE = 0.12     # metres: sways up to here are kept as generated
ROOT_SWAY_LIMIT = 0.15    # metres: larger ones approach this smoothly (so 2 x 15 cm from any start)
# and they are slow: 89 % of a swaying take's hip speed lies below 0.5 Hz, where the models' root
# channel puts 70 % of its speed at 1-4 Hz, a jitter no real hips show (docs/reports/NATURALNESS.md)
ROOT_SHIFT_SECONDS = 0.2  # sigma of the Gaussian that keeps a sway's slow part (0.5 Hz: 82 %, 2 Hz: 4 %)


def _heading_quat(angle):
    half = 0.5 * np.asarray(angle)
    zeros = np.zeros_like(half)
    return np.stack([zeros, np.sin(half), zeros, np.cos(half)], axis=-1)


def settle_root(motion: Motion, start_xz=(0.0, 0.0)) -> Motion:
    """The generated root x/z as weight shifts about `start_xz`: as slow as real ones (Gaussian,
    ROOT_SHIFT_SECONDS), the running centre (Gaussian, ROOT_SWAY_SECONDS) removed (slow wander,
    and any drift of integrated velocities), and sways beyond ROOT_SWAY_KNEE compressed smoothly
    towards ROOT_SWAY_LIMIT (no frame leaves that radius, so the hips stay within twice it of
    their first position over any length). Rotations and the root height are unchanged."""
    xz = gaussian_filter1d(motion.root_positions[:, [0, 2]], ROOT_SHIFT_SECONDS * motion.fps, axis=0, mode="nearest")
    sway = xz - gaussian_filter1d(xz, ROOT_SWAY_SECONDS * motion.fps, axis=0, mode="nearest")
    radius = np.linalg.norm(sway, axis=1, keepdims=True)
    span = ROOT_SWAY_LIMIT - ROOT_SWAY_KNEE
    limited = ROOT_SWAY_KNEE + span * np.tanh((radius - ROOT_SWAY_KNEE) / span)
    sway *= np.where(radius > ROOT_SWAY_KNEE, limited / np.maximum(radius, 1e-12), 1.0)
    root = motion.root_positions.copy()
    root[:, [0, 2]] = sway + np.asarray(start_xz, dtype=np.float64)
    return Motion(motion.skeleton, motion.rotations, root, motion.fps, motion.translations)


@dataclass
class PoseEncoding:
    skeleton: Skeleton
    fps: float = 20.0
    mean: np.ndarray = None       # (C_full,)
    std: np.ndarray = None        # (C_full,)
    mask: np.ndarray = None       # (C_full,) bool, True = channel kept
    constant_std: float = 1e-4
    reference: np.ndarray = None  # (J, 4) xyzw reference pose; None = identity (older checkpoints)
    root: str = "velocity"        # "offset" | "velocity" (see the module docstring)

    def __post_init__(self):
        if self.root not in ROOT_MODES:
            raise GestureError(f"unknown root encoding {self.root!r}: use one of {', '.join(ROOT_MODES)}")

    @property
    def full_dim(self) -> int:
        return ROOT_CHANNELS + 3 * self.skeleton.num_joints

    @property
    def dim(self) -> int:
        self._require_stats()
        return int(self.mask.sum())

    def channel_names(self) -> list:
        names = ["root_vx", "root_vz", "root_y"] if self.root == "velocity" else ["root_x", "root_z", "root_y"]
        for joint in self.skeleton.names:
            names += [f"{joint}_rx", f"{joint}_ry", f"{joint}_rz"]
        return names

    def _require_stats(self):
        if self.mean is None or self.std is None or self.mask is None:
            raise GestureError("PoseEncoding has no statistics: call fit() on training motions first")

    def _check(self, motion: Motion):
        if motion.skeleton.names != self.skeleton.names:
            raise GestureError(f"motion skeleton ({motion.skeleton.num_joints} joints) is not the model "
                               f"skeleton ({', '.join(self.skeleton.names)})")
        if abs(motion.fps - self.fps) > 1e-6:
            raise GestureError(f"motion is at {motion.fps:g} fps; resample it to {self.fps:g} fps first")

    # --- raw (unnormalised) ---------------------------------------------------------------

    def to_raw(self, motion: Motion) -> np.ndarray:
        """(T, C_full) float64 without normalisation."""
        self._check(motion)
        frames = motion.num_frames
        raw = np.zeros((frames, self.full_dim))
        if self.root == "offset":
            raw[:, [0, 1]] = motion.root_positions[:, [0, 2]] - motion.root_positions[:, [0, 2]].mean(axis=0)
        else:
            heading = rot.heading_angle(rot.expmap_to_quat(motion.rotations[:, 0]))
            step = np.zeros((frames, 3))
            step[1:] = motion.root_positions[1:] - motion.root_positions[:-1]
            local_step = rot.quat_apply(rot.quat_inv(_heading_quat(heading)), step) * motion.fps
            raw[:, 0] = local_step[:, 0]
            raw[:, 1] = local_step[:, 2]
        raw[:, 2] = motion.root_positions[:, 1]
        relative = rot.quat_to_expmap(rot.quat_mul(rot.quat_inv(self._reference()), rot.expmap_to_quat(motion.rotations)))
        raw[:, ROOT_CHANNELS:] = rot.expmap_continuity(relative, axis=0).reshape(frames, -1)
        return raw

    def _reference(self) -> np.ndarray:
        if self.reference is None:
            return np.tile([0.0, 0.0, 0.0, 1.0], (self.skeleton.num_joints, 1))
        return self.reference

    def from_raw(self, raw: np.ndarray, start_xz=(0.0, 0.0)) -> Motion:
        raw = np.asarray(raw, dtype=np.float64)
        frames = raw.shape[0]
        relative = raw[:, ROOT_CHANNELS:].reshape(frames, self.skeleton.num_joints, 3)
        absolute = rot.quat_mul(self._reference(), rot.expmap_to_quat(relative))
        rotations = rot.quat_to_expmap_continuous(absolute, axis=0)
        if self.root == "offset":
            root = np.zeros((frames, 3))
            root[:, 0], root[:, 2] = raw[:, 0], raw[:, 1]
        else:
            heading = rot.heading_angle(rot.expmap_to_quat(rotations[:, 0]))
            local_step = np.zeros((frames, 3))
            local_step[:, 0] = raw[:, 0]
            local_step[:, 2] = raw[:, 1]
            step = rot.quat_apply(_heading_quat(heading), local_step) / self.fps
            step[0] = 0.0
            root = np.cumsum(step, axis=0)
        root[:, 0] += start_xz[0]
        root[:, 2] += start_xz[1]
        root[:, 1] = raw[:, 2]
        return Motion(self.skeleton, rotations, root, self.fps)

    # --- statistics -----------------------------------------------------------------------

    def fit(self, motions) -> "PoseEncoding":
        """Reference pose and channel mean/std over all frames of `motions` (Motions, or raw
        (T, C_full) arrays made with this encoding's current reference)."""
        motions = list(motions)
        if not motions:
            raise GestureError("cannot fit pose statistics on no motions")
        given = [m for m in motions if isinstance(m, Motion)]
        if given:
            for motion in given:
                self._check(motion)
            quats = np.concatenate([rot.expmap_to_quat(m.rotations) for m in given], axis=0)
            self.reference = np.stack([rot.quat_mean(quats[:, j])
                                       for j in range(self.skeleton.num_joints)])
        raws = [m if isinstance(m, np.ndarray) else self.to_raw(m) for m in motions]
        stacked = np.concatenate(raws, axis=0)
        self.mean = stacked.mean(axis=0)
        self.std = stacked.std(axis=0)
        self.mask = self.std > self.constant_std
        return self

    def normalise(self, raw: np.ndarray) -> np.ndarray:
        self._require_stats()
        values = (raw - self.mean) / np.where(self.mask, self.std, 1.0)
        return values[..., self.mask].astype(np.float32)

    def denormalise(self, values: np.ndarray) -> np.ndarray:
        self._require_stats()
        values = np.asarray(values, dtype=np.float64)
        if values.shape[-1] != self.dim:
            raise GestureError(f"pose vectors have {values.shape[-1]} channels, the encoding expects {self.dim}")
        raw = np.broadcast_to(self.mean, values.shape[:-1] + (self.full_dim,)).copy()
        raw[..., self.mask] = values * self.std[self.mask] + self.mean[self.mask]
        return raw

    def encode(self, motion: Motion) -> np.ndarray:
        """Motion -> (T, dim) float32, normalised, near-constant channels removed."""
        return self.normalise(self.to_raw(motion))

    def decode(self, values: np.ndarray, start_xz=(0.0, 0.0)) -> Motion:
        """(T, dim) normalised pose vectors -> Motion on the model skeleton (rest offsets)."""
        return self.from_raw(self.denormalise(values), start_xz=start_xz)

    # --- serialisation (inside checkpoint configs) -------------------------------------------

    def to_dict(self) -> dict:
        self._require_stats()
        return {"skeleton": self.skeleton.to_dict(), "fps": float(self.fps), "mean": self.mean.tolist(),
                "std": self.std.tolist(), "mask": self.mask.astype(bool).tolist(),
                "constant_std": self.constant_std,
                "layout": f"{ROOT_MODES[self.root]},root_y,expmap_from_reference",
                "reference": None if self.reference is None else self.reference.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> "PoseEncoding":
        layout = data.get("layout", ROOT_MODES["velocity"]).split(",")[0]
        modes = {name: mode for mode, name in ROOT_MODES.items()}
        if layout not in modes:
            raise GestureError(f"unknown pose layout {data.get('layout')!r} in the checkpoint")
        return cls(Skeleton.from_dict(data["skeleton"]), float(data["fps"]), np.array(data["mean"]),
                   np.array(data["std"]), np.array(data["mask"], dtype=bool), float(data["constant_std"]),
                   None if data.get("reference") is None else np.array(data["reference"]), modes[layout])
