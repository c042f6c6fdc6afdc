"""Anatomical checks of generated motion for the naturalness report: the frames that break
core.motion.limits.TARGETS, and where they come from.

- `staged_takes`: one sampling of the generator, finished by the pipeline's own steps
  (core.pipeline.shaping, core.pipeline.rhythm, settle_root, core.rig.guard) with any of gesture
  gain, smoothing, speech rhythm and the body's guards (core.rig.guard and the cap at human wrist
  speeds, shaping.within_reach) switched off; the variant with all on is generate()'s take, bit
  for bit. The others are without the guards: they show where breaks come from.
- `pop_shares`: which joints move a wrist in a frame faster than the target (the wrist's
  displacement split along the chain, root to elbow, joint by joint).
- `outside_real`: frames whose pose channels leave the range real capture spans.
- body model variants (core.rig.body) without the fingers' wrist-following or their own motion.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from ..motion import rotations as rot
from ..motion.limits import TARGETS
from ..motion.measures import SIDES, VIOLATIONS, violations
from ..motion.skeleton import fk_arrays

# (gesture gain, smoothing, speech rhythm, guards) per pipeline variant
FULL = "the full pipeline"
VARIANTS = {
    FULL: (True, True, True, True),
    "no guards": (True, True, True, False),
    "no gesture gain (nor guards)": (False, True, True, False),
    "no smoothing (nor guards)": (True, False, True, False),
    "no speech rhythm (nor guards)": (True, True, False, False),
    "the model alone (no gain, smoothing, rhythm, guards)": (False, False, False, False),
}
CHAIN = ("root", "Hips", "Spine2", "Spine3", "Arm", "ForeArm")   # what moves a wrist, top down


def has_gain(generator) -> bool:
    return float(generator.config.get("gesture_gain", 1.0)) != 1.0


def staged_takes(generator, audio16k, seed: int, variants=VARIANTS, threads=None) -> dict:
    """{variant: Motion of the generator's joints} from one sampling with `seed` (one take),
    each finished as core.pipeline.generate.generate does with the variant's steps on."""
    import torch

    from ..pipeline import shaping
    from ..rig.guard import guarded
    from ..pipeline.rhythm import rhythm_map
    from ..threads import torch_threads

    audio16k = np.asarray(audio16k, dtype=np.float32)
    with torch_threads(threads), torch.inference_mode():
        features = generator.speech_features(audio16k)
        rhythm = rhythm_map(generator, audio16k, generator.frames(features),
                            features=generator.rhythm_features(features))
        sampled = generator.sample(features, seed=int(seed), takes=1, progress=None, should_cancel=None)
        out = {}
        for label, (gain, smoothing, speech_rhythm, guards) in variants.items():
            poses = shaping.gesture_gain(generator, sampled) if gain else sampled
            sigma = generator.output_smoothing(None) if smoothing else 0.0
            motion = shaping.rhythm_motion(generator, shaping.smooth(poses, sigma, generator.smoothed_channels())[0],
                                           rhythm if speech_rhythm else None, reach=guards)
            out[label] = guarded(motion) if guards else motion
    return out


@dataclass
class Counts:
    """Violating frames of a set of takes, per criterion, and the extremes."""
    frames: int = 0
    takes: int = 0
    broken: dict = field(default_factory=lambda: {k: 0 for k in VIOLATIONS + ("any",)})
    takes_broken: dict = field(default_factory=lambda: {k: 0 for k in VIOLATIONS + ("any",)})
    peaks: dict = field(default_factory=dict)   # elbow, wrist, finger, speed: max; head, chest: min

    def add(self, measures) -> "Counts":
        frames = violations(measures)
        self.frames += measures.num_frames
        self.takes += 1
        for key, flags in frames.items():
            self.broken[key] += int(flags.sum())
            self.takes_broken[key] += int(flags.any())
        values = {"elbow": measures.elbow_flexion.max(), "wrist": measures.wrist_bend.max(),
                  "speed": measures.wrist_speed.max(),
                  "head": measures.hand_head().min(), "chest": measures.arm_chest().min()}
        if measures.finger_bend is not None:
            values["finger"] = float(np.nanmax(measures.finger_bend))
        for key, value in values.items():
            smaller = key in ("head", "chest")
            old = self.peaks.get(key)
            self.peaks[key] = float(value) if old is None else (min(old, value) if smaller else max(old, value))
        return self


def pop_shares(motion, frame: int, side: str) -> np.ndarray:
    """(len(CHAIN),) the share of the wrist's displacement from frame-1 to frame that each of
    CHAIN's changes brings, applied one after the other from the root down (they sum to 1)."""
    names = motion.skeleton.names
    wrist = names.index(f"{side}Hand")
    rotations = motion.rotations[frame - 1].copy()
    root = motion.root_positions[frame - 1].copy()

    def position():
        return fk_arrays(motion.skeleton, rotations[None], root[None], joints=[wrist])[0][0, wrist]

    before, steps = position(), []
    for joint in CHAIN:
        if joint == "root":
            root = motion.root_positions[frame].copy()
        else:
            j = names.index(joint if joint in ("Hips", "Spine2", "Spine3") else f"{side}{joint}")
            rotations[j] = motion.rotations[frame, j]
        after = position()
        steps.append(after - before)
        before = after
    total = np.sum(steps, axis=0)
    return np.array([s @ total for s in steps]) / max(total @ total, 1e-18)


def pops(measures, target: float = TARGETS.wrist_speed) -> list:
    """[(frame, side)] of the frames where a wrist moves faster than target (the faster wrist)."""
    fast = np.flatnonzero(measures.wrist_speed.max(axis=1) > target)
    return [(int(t), SIDES[int(np.argmax(measures.wrist_speed[t]))]) for t in fast if t > 0]


def channel_range(generator, motions) -> tuple:
    """(low, high) of each normalised pose channel the generator samples, over real motions on its
    skeleton at its rate."""
    values = np.concatenate([generator.encoding.encode(m) for m in motions])
    return values.min(axis=0), values.max(axis=0)


def arm_channels(generator) -> np.ndarray:
    names = [n for n, kept in zip(generator.encoding.channel_names(), generator.encoding.mask) if kept]
    return np.array([any(part in n for part in ("Arm", "Hand")) for n in names])


def outside_real(generator, motion, span, channels=None) -> np.ndarray:
    """(T,) frames where one of `channels` (default: the arms') of the motion's normalised pose
    lies outside `span` (channel_range of real capture)."""
    values = generator.encoding.encode(motion)
    channels = arm_channels(generator) if channels is None else channels
    low, high = span
    return ((values < low) | (values > high))[:, channels].any(axis=1)


def relative_angles(generator, motion, joint: str) -> np.ndarray:
    """(T,) degrees: how far `joint`'s rotation lies from the encoding's reference (training mean)
    pose, the angle of the exp-map the model works in."""
    j = generator.skeleton.names.index(joint)
    q = rot.expmap_to_quat(motion.rotations[:, j])
    reference = generator.encoding.reference
    reference = np.array([0.0, 0.0, 0.0, 1.0]) if reference is None else reference[j]
    relative = rot.quat_mul(rot.quat_inv(reference)[None], q)
    return np.degrees(rot.angle_between_quats(np.tile([0.0, 0.0, 0.0, 1.0], (len(q), 1)), relative))


def body_model_variant(model, wrist_following: bool = True, own_motion: bool = True, head_motion: bool = True):
    """A copy of a core.rig.body.BodyModel without some of its parts: the fingers' linear
    following of the wrist, the fingers' own smooth motion, the head's motion (all of it: the
    head keeps its relaxed posture). What stays of a part switched off is its mean (and bias)."""
    from ..rig.body import BodyModel

    params = copy.deepcopy(model.params)
    for side in SIDES:
        _switch_off(params["fingers"][side], noise=not own_motion, linear=not wrist_following)
    if not head_motion:
        _switch_off(params["head"], noise=True, linear=True)
    return BodyModel(params)


def _switch_off(part: dict, noise: bool, linear: bool) -> None:
    if noise:
        part["noise_basis"] = np.zeros_like(np.asarray(part["noise_basis"])).tolist()
    if linear:
        weights = np.asarray(part["weights"])
        weights[:-1] = 0.0   # the last row is the bias: the relaxed pose stays
        part["weights"] = weights.tolist()


def finger_deviation_angles(model, upper, seed: int) -> np.ndarray:
    """(T, 2 * 20) degrees: each finger joint's rotation away from its relaxed mean as the body
    model draws it for the 9-joint take `upper` (the exp-map of core.rig.body's finger_deviations;
    past 180 degrees it turns the other way round). Drawn with a generator of its own seeded
    `seed`: the take's distribution, not its exact draws."""
    q = rot.expmap_to_quat(upper.rotations)
    rng = np.random.default_rng(seed)
    out = []
    for side in SIDES:
        for finger in model.finger_deviations(side, q[:, upper.skeleton.names.index(f"{side}Hand")], rng):
            out.append(np.degrees(np.linalg.norm(finger, axis=-1)))
    return np.concatenate(out, axis=1)


def wrist_deviation(model, upper) -> np.ndarray:
    """(T, 2) degrees: each wrist's local rotation away from the body model's fitted mean wrist,
    the input of the fingers' wrist-following (core.rig.body.wrist_motion, an exp-map in [0, 180])."""
    from ..rig.body import deviation

    q = rot.expmap_to_quat(upper.rotations)
    out = []
    for side in SIDES:
        j = upper.skeleton.names.index(f"{side}Hand")
        d = deviation(q[:, j], np.asarray(model.params["fingers"][side]["wrist_mean"]))
        out.append(np.degrees(np.linalg.norm(d, axis=-1)))
    return np.stack(out, axis=1)


def finger_summary(measures_list) -> dict:
    """Finger bends pooled over takes: p50 / p99 / max (degrees) of the knuckles (MCP of the
    four fingers), the middle joints, the end joints and the thumb, the frames over the target,
    and those of them with a finger bent backwards past it."""
    bend = np.concatenate([m.finger_bend for m in measures_list])
    parts = {"knuckles (MCP)": bend[:, :, 1:, 0], "middle joints (PIP)": bend[:, :, 1:, 1],
             "end joints (DIP)": bend[:, :, 1:, 2], "thumb": bend[:, :, 0]}
    out = {name: (float(np.median(v)), float(np.percentile(v, 99)), float(v.max())) for name, v in parts.items()}
    out["frames over"] = int((bend.reshape(len(bend), -1).max(axis=1) > TARGETS.finger_bend).sum())
    # frames where a finger (not the thumb) is over the target bent backwards, away from the palm
    flexion = np.concatenate([m.finger_flexion for m in measures_list])[:, :, 1:]
    backwards = (bend[:, :, 1:] > TARGETS.finger_bend) & (flexion < 0)
    out["frames over backwards"] = int(backwards.reshape(len(bend), -1).any(axis=1).sum())
    out["frames"] = len(bend)
    return out
