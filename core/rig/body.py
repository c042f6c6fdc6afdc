"""The whole body around the generated upper body: neck and head, clavicles, fingers, legs.

The generators drive 9 joints (hips, two spine joints, arms to the wrists). `BodyModel.whole_body`
turns their output into a Motion on the full 75-joint ZEGGS skeleton:
- Spine, Spine1, Spine2 share the hips-to-Spine2 bend equally; Spine3, arms and wrists keep the
  generated world rotations.
- Links the generators keep rigid: in capture the chest's base (Spine2) shifts against the hips
  and the shoulder joints move against the chest (shrugs) as the spine bends and the arms move.
  Both are placed where a linear prediction from the generated pose puts them, fitted on the
  four Neutral upper-body takes (the generators' own data): the lower spine swings to carry
  Spine2 there while Spine2 keeps the chest's generated rotation, and each clavicle swings to
  carry its shoulder joint there.
- Neck, Neck1 and Head: the real take's relaxed posture plus a linear prediction from the chest's
  motion (the partial counter-rotation that keeps the gaze steady) and from speech onsets (nods
  on stressed syllables), plus smooth seeded variation whose amplitude follows the loudness, so
  that the head moves more while the voice is loud, as in the real take.
- Clavicles: linear in the upper-arm direction in the chest frame (shrug when the arm rises).
- Fingers: the real take's relaxed hand (not a rig's flat rest) plus a linear following of the
  wrist's flexion and smooth motion of their own that runs on the wrist's clock (faster while the
  wrist turns fast, still while it rests), so that they move with the hand as in the real take;
  each finger channel is then mapped onto the real take's own distribution of it (a Gaussian
  copula): skewed as a hand is (fingers curl, they hardly bend back) and never past what the
  real hand did, however far a generated wrist strays.
- Legs: at rest; `core.rig.legs.plant_feet` puts the feet on the floor.
All parameters are fitted on the full-body ZEGGS take by `python -m core.training.body_fit` and ship as
`checkpoints/body/body_model.json` (see its FITTING.md; ZEGGS licence, non-commercial).
Local rotations follow `mean * exp(deviation)` (deviation in the joint's frame after its mean).
"""
from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.special import ndtr

from ..motion import rotations as rot
from ..motion.limits import TARGETS
from ..errors import GestureError
from ..motion.motion import Motion
from ..paths import CHECKPOINT_DIR
from ..motion.skeleton import Skeleton, fk

DEFAULT_MODEL = CHECKPOINT_DIR / "body" / "body_model.json"
MODEL_FORMAT = "gesture-body-model-4"   # 4: Spine2 and the shoulder joints placed by the "links" fit
HEAD_JOINTS = ("Neck", "Neck1", "Head")
SIDES = ("Right", "Left")
JOINTS_PER_FINGER = 4
FINGERS = tuple(f"{finger}{k}" for finger in ("Thumb", "Index", "Middle", "Ring", "Pinky")
                for k in range(1, JOINTS_PER_FINGER + 1))
# finger joints bend at most this far (degrees; core.motion.limits' target less a margin), eased from the knee
FINGER_BEND_LIMIT = TARGETS.finger_bend - 5.0
FINGER_BEND_KNEE = FINGER_BEND_LIMIT - 25.0
ONSET_LAGS = tuple(range(-4, 5))   # frames (20 fps): a nod lands around the syllable's onset
CHEST_SMOOTHING = 20.0             # frames: chest motion relative to its 1 s running posture
LOUDNESS_BLOCK = 100               # frames per block of the loudness sums (5 s at 20 fps)


# --- speech and motion features (shared by fitting and prediction) ---------------------------

def loudness(audio16k: np.ndarray, frames: int, fps: float) -> np.ndarray:
    """Per motion frame, 0..1: RMS level from 30 dB below the recording's loud frames (95th
    percentile, at least -50 dBFS) up to them, so that recordings at different gains give the
    same curve."""
    edges = np.minimum(np.round(np.arange(frames + 1) * 16000.0 / fps).astype(np.int64), len(audio16k))
    power = np.zeros(frames)
    for first in range(0, frames, LOUDNESS_BLOCK):  # blocks of frames: their float64 squares stay in the cache
        block = edges[first:min(first + LOUDNESS_BLOCK, frames) + 1]
        counts = np.diff(block)
        squares = np.square(audio16k[block[0]:block[-1]], dtype=np.float64)
        if counts[-1] == 0:   # frames past the end of the speech: they sum a zero, then count as silence
            squares = np.append(squares, 0.0)
        power[first:first + len(counts)] = np.where(counts > 0, np.add.reduceat(squares, block[:-1] - block[0]), 0.0) \
            / np.maximum(counts, 1)
    # math.log10 per frame: numpy's vectorised logarithm differs in the last bit with the memory
    # alignment of its input, and a take must repeat bit for bit (core.motion.rotations.quat_log_unsigned)
    db = 10 * np.array([math.log10(p + 1e-12) for p in power])
    top = max(np.percentile(db, 95), -50.0) if frames else 0.0   # silence stays 0
    return np.clip(1.0 + (db - top) / 30.0, 0.0, 1.0)


def speech_features(level: np.ndarray) -> np.ndarray:
    """(T, len(ONSET_LAGS) + 1): onset strength (rise of the level) at each lag, and the level."""
    onset = gaussian_filter1d(np.maximum(np.diff(level, prepend=level[:1]), 0.0), 1.0)
    frames = len(level)
    columns = []
    for lag in ONSET_LAGS:
        idx = np.clip(np.arange(frames) + lag, 0, frames - 1)
        columns.append(onset[idx])
    columns.append(level)
    return np.stack(columns, axis=1)


def chest_motion(chest_q: np.ndarray) -> np.ndarray:
    """(T, 3): the chest's rotation away from its 1 s running posture, in the chest's frame."""
    q = rot.quat_continuity(chest_q, axis=0)
    posture = gaussian_filter1d(q, CHEST_SMOOTHING, axis=0, mode="nearest")
    posture /= np.linalg.norm(posture, axis=-1, keepdims=True)
    return rot.quat_to_expmap(rot.quat_mul(rot.quat_inv(posture), q))


def arm_directions(positions, chest_q, arm, forearm) -> np.ndarray:
    """(T, 3) unit upper-arm direction in the chest frame."""
    d = positions[:, forearm] - positions[:, arm]
    d = rot.quat_apply(rot.quat_inv(chest_q), d)
    return d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-9)


def wrist_motion(wrist_q: np.ndarray, wrist_mean: np.ndarray) -> np.ndarray:
    """(T, 3): the wrist's local rotation away from its mean, lightly smoothed (the input of the
    fingers' linear part)."""
    return gaussian_filter1d(deviation(wrist_q, wrist_mean), 1.0, axis=0, mode="nearest")


def wrist_speed(wrist_q: np.ndarray, fps: float) -> np.ndarray:
    """(T,) rad/s: angular speed of the wrist's local rotation, smoothed over 0.1 s (what the
    fingers' own motion follows)."""
    if len(wrist_q) < 2:
        return np.zeros(len(wrist_q))
    q = rot.quat_continuity(wrist_q, axis=0)
    step = rot.angle_between_quats(q[1:], q[:-1]) * fps
    return gaussian_filter1d(np.concatenate([step[:1], step]), 0.1 * fps, mode="nearest")


def wrist_clock(speed: np.ndarray, mean_speed: float, max_speed: float) -> np.ndarray:
    """(T,) the wrist's clock in frames: it runs at the real take's frame rate on average
    (`mean_speed`), faster while the wrist turns faster (up to the real take's fastest), and
    stands while the wrist rests. The fingers' own motion runs on it."""
    step = np.minimum(speed, max_speed) / mean_speed
    return np.concatenate([[0.0], np.cumsum(step[1:])])


def deviation(local_q: np.ndarray, mean_q: np.ndarray) -> np.ndarray:
    """exp-map deviation of local rotations from a mean: q = mean * exp(dev)."""
    return rot.quat_to_expmap(rot.quat_mul(rot.quat_inv(mean_q)[None], local_q))


def with_bias(x: np.ndarray) -> np.ndarray:
    return np.concatenate([x, np.ones((len(x), 1))], axis=1)


def onto_marginals(values: np.ndarray, marginal: dict, columns) -> np.ndarray:
    """Each column of `values` (T, C), standardised by its fitted mean and spread, mapped through
    the normal CDF onto the real channel's quantiles (`marginal`: "mean", "std", "levels",
    "quantiles" per channel, fitted by core.training.body_fit): the same ranks, the real shape."""
    mean, std = (np.asarray(marginal[k])[columns] for k in ("mean", "std"))
    levels, quantiles = np.asarray(marginal["levels"]), np.asarray(marginal["quantiles"])[columns]
    ranks = ndtr((values - mean) / std)
    return np.stack([np.interp(ranks[:, c], levels, quantiles[c]) for c in range(values.shape[1])], axis=1)


def smooth_noise(rng, frames: int, sigmas) -> np.ndarray:
    """(T, len(sigmas)) unit-variance Gaussian noise smoothed over time by a Gaussian kernel of
    `sigmas` frames each (smooth like the real head's motion, unlike an AR(1) process)."""
    kernels = [_noise_kernel(float(sigma)) for sigma in sigmas]
    # one draw for all channels: the same numbers as a draw per channel, in channel order
    draws = rng.standard_normal(sum(frames + len(kernel) - 1 for kernel in kernels))
    out = np.empty((frames, len(sigmas)))
    begin = 0
    for k, kernel in enumerate(kernels):
        end = begin + frames + len(kernel) - 1
        out[:, k] = np.convolve(draws[begin:end], kernel, mode="valid")
        begin = end
    return out


@functools.lru_cache(maxsize=256)
def _noise_kernel(sigma: float) -> np.ndarray:
    """smooth_noise's Gaussian kernel of `sigma` frames, unit energy (made once per sigma: the
    fitted sigmas repeat in every take)."""
    radius = int(np.ceil(4 * sigma))
    kernel = np.array([math.exp(-0.5 * (k / sigma) ** 2) for k in range(-radius, radius + 1)])
    kernel /= np.sqrt(np.sum(kernel ** 2))
    kernel.flags.writeable = False
    return kernel


def smoothness(series: np.ndarray, lag: int = 5) -> np.ndarray:
    """Gaussian-kernel width (frames) per column whose autocorrelation at `lag` matches the
    series' (white noise smoothed by sigma has autocorrelation exp(-lag^2 / (4 sigma^2)))."""
    c = series - series.mean(axis=0)
    r = np.sum(c[lag:] * c[:-lag], axis=0) / np.maximum(np.sum(c * c, axis=0), 1e-30)  # constant: 0
    r = np.clip(r, 0.05, 0.999)
    return lag / (2.0 * np.sqrt(-np.log(r)))


# --- the model -------------------------------------------------------------------------------

class BodyModel:
    """Fitted parameters (a dict of plain lists, see core.training.body_fit) and the prediction."""

    def __init__(self, params: dict):
        self.params = params
        sk = params["skeleton"]
        self.skeleton = Skeleton(sk["names"], sk["parents"], sk["offsets"],
                                 end_sites={int(k): np.array(v) for k, v in sk.get("end_sites", {}).items()})
        self.fps = float(params["fps"])

    @classmethod
    def load(cls, path=None) -> "BodyModel":
        path = Path(path) if path else DEFAULT_MODEL
        try:
            params = json.loads(path.read_text())
        except (OSError, ValueError) as error:
            raise GestureError(f"cannot read the body model {path}: {error}") from error
        if params.get("format") != MODEL_FORMAT:
            raise GestureError(f"{path} is not a body model of this version (format {MODEL_FORMAT}); "
                               "refit it with python -m core.training.body_fit")
        return cls(params)

    def save(self, path) -> None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(self.params, indent=1))

    def _array(self, *keys):
        """A fitted parameter as a float array: self._array("head", "weights")."""
        value = self.params
        for key in keys:
            value = value[key]
        return np.asarray(value, dtype=np.float64)

    def smooth_residual(self, part: dict, drive: np.ndarray, rng) -> np.ndarray:
        """(T, channels): smooth noise along the fitted residual axes, its power following `drive`
        as fitted (core.training.body_fit._smooth_residual)."""
        noise = smooth_noise(rng, len(drive), np.asarray(part["noise_sigmas"]))
        gain = np.sqrt(np.maximum(np.asarray(part["gain"]) @ np.stack([np.ones(len(drive)), drive]), 0.05))
        return gain[:, None] * (noise @ np.asarray(part["noise_basis"]).T)

    def head_deviation(self, chest_q, level, rng) -> np.ndarray:
        """(T, 9): Neck, Neck1, Head deviations from their relaxed means."""
        x = with_bias(np.concatenate([chest_motion(chest_q), speech_features(level)], axis=1))
        return x @ self._array("head", "weights") + self.smooth_residual(self.params["head"], level, rng)

    def finger_deviations(self, side: str, wrist_q, rng):
        """One hand's finger deviations from the relaxed hand, finger by finger: a (T, JOINTS_PER_FINGER,
        3) array per finger, its joints in the order of FINGERS (no (T, 60) arrays, 100 MB each at
        the 3-hour limit). The hand's noise is drawn from `rng` before the first finger is returned."""
        hand = self.params["fingers"][side]
        wrist = with_bias(wrist_motion(wrist_q, np.asarray(hand["wrist_mean"])))
        weights, basis = np.asarray(hand["weights"]), np.asarray(hand["noise_basis"])
        speed = wrist_speed(wrist_q, self.fps)
        # generated wrists turn faster than the real one (diffusion: about twice on average): the
        # clock runs, on average, no faster than the real take's, and the wrist says when
        clock = wrist_clock(speed, max(hand["mean_wrist_speed"], float(speed.mean())), hand["max_wrist_speed"])
        ticks = int(np.ceil(clock[-1])) + 2
        noise = smooth_noise(rng, ticks, np.asarray(hand["noise_sigmas"]))
        # np.interp(clock, arange(ticks), column) of every column at once, the same arithmetic
        tick = np.minimum(np.floor(clock).astype(np.int64), ticks - 2)
        into = (clock - tick)[:, None]
        width = 3 * JOINTS_PER_FINGER

        def finger(k):
            columns = slice(width * k, width * (k + 1))
            own = noise @ basis[columns].T
            own = wrist @ weights[:, columns] + ((own[tick + 1] - own[tick]) * into + own[tick])
            return onto_marginals(own, hand["marginal"], columns).reshape(len(clock), JOINTS_PER_FINGER, 3)

        return (finger(k) for k in range(len(FINGERS) // JOINTS_PER_FINGER))

    def _within_bend(self, finger, used, q):
        """A finger's local rotations (T, len(used), 4) with each joint's bend of the next bone eased
        below FINGER_BEND_LIMIT: the channels' real marginals bound each axis, not their sum."""
        names = self.skeleton.names
        columns, offsets = [], []
        for k, c in enumerate(used):
            child = names.index(finger[c + 1]) if c + 1 < len(finger) else None
            offset = self.skeleton.offsets[child] if child is not None else self.skeleton.end_sites.get(names.index(finger[c]))
            if offset is not None and np.linalg.norm(offset) > 1e-9:
                columns.append(k)
                offsets.append(offset)
        if columns:   # the finger's joints at once
            q[:, columns] = rot.soft_limit_swing(q[:, columns], np.array(offsets), FINGER_BEND_LIMIT, FINGER_BEND_KNEE)
        return q

    def whole_body(self, upper: Motion, audio16k: np.ndarray | None = None, *, seed: int = 0,
                   level: np.ndarray | None = None, joints=None) -> Motion:
        """The generated 9-joint motion (model skeleton, model fps) -> full ZEGGS-skeleton Motion.
        The head follows the speech's loudness: `audio16k`, or its `loudness` per frame as `level`
        (computed early, so that hours of speech need not stay in memory). joints: names a caller
        uses (a rig's mapped joints); the fingers' other joints (fingertips a rig lacks) stay at
        rest, with the same random draws, so the joints computed are the same either way."""
        if abs(upper.fps - self.fps) > 1e-6:
            raise GestureError(f"the body model runs at {self.fps:g} fps; got motion at {upper.fps:g} fps")
        names = self.skeleton.names
        frames = upper.num_frames
        up = upper.skeleton
        positions, g = fk(upper)
        rotations = np.zeros((frames, len(names), 3))   # joints not put stay at rest (the legs)
        q_up = rot.expmap_to_quat(upper.rotations)

        def put(joints, q):
            # (T, len(joints), 4): a few joints at a time (a limb, a finger), no (T, 75, 4) array
            # of local quaternions (0.5 GB for 3 hours)
            rotations[:, [names.index(name) for name in joints]] = rot.quat_to_expmap_continuous(q, axis=0)

        def keep(joints):   # the generated local rotations themselves (continuous exp-maps already)
            rotations[:, [names.index(name) for name in joints]] = upper.rotations[:, [up.index(name) for name in joints]]

        keep(("Hips", "Spine3"))
        bend = upper.rotations[:, up.index("Spine2")]
        third = rot.expmap_to_quat(bend / 3.0)   # Spine, Spine1 and Spine2 turn alike
        put(("Spine1",), third[:, None])
        # the lower spine swings Spine2 to where the links fit puts it; Spine2 turns back so that
        # the chest keeps its generated rotation
        lower, middle, upper_link = (self.skeleton.offsets[names.index(n)] for n in ("Spine", "Spine1", "Spine2"))
        reach = rot.quat_apply(third, middle + rot.quat_apply(third, upper_link))
        swing = rot.rotations_between(reach, with_bias(bend) @ self._array("links", "Spine2") - lower)
        q_spine = rot.quat_mul(swing, third)
        q_spine2 = rot.quat_mul(rot.quat_inv(rot.quat_mul(q_spine, third)), rot.expmap_to_quat(bend))
        put(("Spine", "Spine2"), np.stack([q_spine, q_spine2], axis=1))
        chest = g[:, up.index("Spine3")]

        if level is None:
            level = loudness(audio16k, frames, self.fps) if audio16k is not None else np.zeros(frames)
        elif len(level) != frames:
            raise GestureError(f"the loudness curve has {len(level)} frames; the motion has {frames}")
        rng = np.random.default_rng(seed)
        head = self.head_deviation(chest, level, rng).reshape(frames, len(HEAD_JOINTS), 3)
        put(HEAD_JOINTS, rot.quat_mul(self._array("head", "means")[None], rot.expmap_to_quat(head)))

        wanted = None if joints is None else set(joints)
        for side in SIDES:
            direction = arm_directions(positions, chest, up.index(f"{side}Arm"), up.index(f"{side}ForeArm"))
            shrug = with_bias(direction) @ self._array("clavicle", side, "weights")
            q_shoulder = rot.quat_mul(self._array("clavicle", side, "mean")[None], rot.expmap_to_quat(shrug))
            # the clavicle swings the shoulder joint to where the links fit puts it
            base, bone = (self.skeleton.offsets[names.index(f"{side}{n}")] for n in ("Shoulder", "Arm"))
            target = with_bias(direction) @ self._array("links", f"{side}Arm") - base
            q_shoulder = rot.quat_mul(rot.rotations_between(rot.quat_apply(q_shoulder, bone), target), q_shoulder)
            # the upper arm keeps its generated world rotation under the moved clavicle
            q_arm = rot.quat_mul(rot.quat_inv(rot.quat_mul(chest, q_shoulder)), g[:, up.index(f"{side}Arm")])
            put([f"{side}Shoulder", f"{side}Arm"], np.stack([q_shoulder, q_arm], axis=1))
            keep([f"{side}ForeArm", f"{side}Hand"])
            fingers = self.finger_deviations(side, q_up[:, up.index(f"{side}Hand")], rng)
            means = self._array("fingers", side, "means").reshape(-1, JOINTS_PER_FINGER, 4)
            for k, deviations in enumerate(fingers):
                finger = [f"{side}Hand{joint}" for joint in FINGERS[JOINTS_PER_FINGER * k:JOINTS_PER_FINGER * (k + 1)]]
                used = [c for c, name in enumerate(finger) if wanted is None or name in wanted]
                if used:
                    q = rot.quat_mul(means[k][used][None], rot.expmap_to_quat(deviations[:, used]))
                    put([finger[c] for c in used], self._within_bend(finger, used, q))
        return Motion(self.skeleton, rotations, upper.root_positions.copy(), upper.fps)
