"""The sampled pose vectors shaped for output: smoothing over time, the arms' gesture gain and the
speech rhythm, on normalised pose vectors (takes, T, C) as torch tensors."""
import numpy as np

from . import rhythm as speech_rhythm

ARM_ROOTS = ("RightArm", "LeftArm")   # model skeleton joints whose chains the gesture gain scales


def smooth(poses, sigma: float):
    """A Gaussian over time (sigma in frames; 0 = unchanged). Not in the papers: briefly trained
    models leave high-frequency jitter (each checkpoint's TRAINING.md)."""
    import torch

    if sigma <= 0:
        return poses
    from scipy.ndimage import gaussian_filter1d
    return torch.from_numpy(gaussian_filter1d(poses.numpy(), float(sigma), axis=-2, mode="nearest"))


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
