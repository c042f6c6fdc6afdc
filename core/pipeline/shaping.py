"""The sampled pose vectors shaped for output: smoothing over time, the arms' gesture gain and the
speech rhythm, on normalised pose vectors (takes, T, C) as torch tensors."""
import numpy as np

from . import rhythm as speech_rhythm
from ..models.representation import settle_root

ARM_ROOTS = ("RightArm", "LeftArm")   # model skeleton joints whose chains the gesture gain scales
WRISTS = ("RightHand", "LeftHand")
# Strokes (the model's, amplified by the speech rhythm and the energy) go up to what people reach:
# real wrists peak at 1.9-2.5 m/s (docs/reports/NATURALNESS.md); above this the gestures give way.
WRIST_SPEED_KNEE = 2.4   # m/s
EASE_S = 0.15            # s: they give way over the frames around a fast stroke


def smooth(poses, sigma: float, channels=None):
    """A Gaussian over time (sigma in frames; 0 = unchanged) on `channels` (None: all). Not in
    the papers: briefly trained models leave high-frequency jitter where the checkpoint says
    (its smoothing_joints; each checkpoint's TRAINING.md)."""
    import torch

    if sigma <= 0 or (channels is not None and not len(channels)):
        return poses
    from scipy.ndimage import gaussian_filter1d
    part = slice(None) if channels is None else channels
    out = poses.numpy().copy()
    out[..., part] = gaussian_filter1d(out[..., part], float(sigma), axis=-2, mode="nearest")
    return torch.from_numpy(out)


def with_rhythm(poses, rhythm, fps: float):
    """The speech rhythm's map (core.pipeline.rhythm.RhythmMap, or None) applied to the poses."""
    import torch

    if rhythm is None:
        return poses
    shaped = speech_rhythm.apply_rhythm(poses.numpy(), rhythm.gain, fps, rhythm.clock)
    return torch.from_numpy(shaped.astype(np.float32))


def gesture_gain(generator, poses):
    """The arms' gestures around their slow component scaled by the checkpoint's `gesture_gain`
    (default 1: unchanged; the torso and hips keep the model's motion). Not in the papers: a
    briefly trained flow under-disperses; its TRAINING.md says how the gain was measured."""
    gain = float(generator.config.get("gesture_gain", 1.0))
    if gain == 1.0:
        return poses
    skeleton = generator.skeleton
    arm_names = set()
    for joint, name in enumerate(skeleton.names):   # the upper arms and everything below them
        j = joint
        while j >= 0 and skeleton.names[j] not in ARM_ROOTS:
            j = int(skeleton.parents[j])
        if j >= 0:
            arm_names.add(name)
    per_channel = np.array([gain if n.rsplit("_", 1)[0] in arm_names else 1.0 for n in generator.channel_names()])
    return with_rhythm(poses, speech_rhythm.RhythmMap(np.broadcast_to(per_channel, poses.shape[-2:]), None),
                       generator.fps)


def wrist_speed(motion) -> np.ndarray:
    """(T,) the faster wrist's speed (m/s) per frame of a Motion with the generators' wrists
    (frame t: from t - 1; frame 0 repeats frame 1)."""
    from ..motion.skeleton import fk

    names = motion.skeleton.names
    positions, _ = fk(motion, joints=[names.index(w) for w in WRISTS])
    wrists = positions[:, [names.index(w) for w in WRISTS]]
    speed = np.zeros(len(wrists))
    if len(wrists) > 1:
        speed[1:] = np.linalg.norm(np.diff(wrists, axis=0), axis=-1).max(axis=-1) * motion.fps
        speed[0] = speed[1]
    return speed


def rhythm_motion(generator, poses, rhythm, reach: bool = True):
    """One take's smoothed pose vectors (T, C) with the rhythm's map (or None) applied, decoded
    with its root settled (settle_root): the Motion on the generator's skeleton, its gestures given
    way to human wrist speeds where the take would pass them (within_reach, which measures them on
    the settled root; reach False: as they come)."""
    def decoded(rhythm):
        return settle_root(generator.decode(with_rhythm(poses[None], rhythm, generator.fps)[0]))

    motion = decoded(rhythm)
    for _ in range(2 if reach else 0):   # a second look at what the first easing left above the knee
        reached = within_reach(rhythm, motion)
        if reached is None:
            break
        rhythm = reached
        motion = decoded(rhythm)
    return motion


def within_reach(rhythm, motion):
    """The rhythm's map (None: the take as it is) with its gain eased where the shaped take's
    wrists move faster than WRIST_SPEED_KNEE, so that the gestures around their slow component
    slow down smoothly there; None when the wrists never do (the map stands as it is)."""
    from scipy.ndimage import gaussian_filter1d, maximum_filter1d

    speed = wrist_speed(motion)
    if speed.max() <= WRIST_SPEED_KNEE:
        return None
    sigma = EASE_S * motion.fps
    excess = maximum_filter1d(1.0 - np.minimum(1.0, WRIST_SPEED_KNEE / np.maximum(speed, 1e-9)),
                              4 * int(np.ceil(sigma)) + 1, mode="nearest")   # the Gaussian keeps its peak
    factor = 1.0 - gaussian_filter1d(excess, sigma, mode="nearest")
    if rhythm is None:
        return speech_rhythm.RhythmMap(factor, None)
    gain = np.asarray(rhythm.gain, dtype=np.float64)
    return speech_rhythm.RhythmMap(gain * (factor if gain.ndim == 1 else factor[:, None]), rhythm.clock)
