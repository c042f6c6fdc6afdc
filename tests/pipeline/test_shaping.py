"""core.pipeline.shaping.rhythm_motion: strokes, amplified by the rhythm or not, go only up to
human wrist speeds."""
import numpy as np
import torch

from core.motion.motion import Motion
from core.motion.zeggs import zeggs_upper9_skeleton
from core.pipeline.rhythm import RhythmMap
from core.pipeline.shaping import WRIST_SPEED_KNEE, rhythm_motion, with_rhythm, wrist_speed

FPS = 20.0


class ArmSwing:
    """A stand-in generator: the pose vector is the right upper arm's exp-map (T, 3)."""
    fps = FPS

    def decode(self, poses):
        poses = poses.numpy().astype(np.float64)
        rotations = np.zeros((len(poses), 9, 3))
        rotations[:, 3] = poses
        rotations[:, 4] = [1.0, 0.0, 0.0]
        return Motion(zeggs_upper9_skeleton(), rotations, np.tile([0.0, 0.95, 0.0], (len(poses), 1)), FPS)


def swing(frames=200, amplitude=0.5, hz=1.4):
    t = np.arange(frames) / FPS
    poses = np.zeros((frames, 3))
    poses[:, 0] = -1.2 + amplitude * np.sin(2 * np.pi * hz * t) * np.exp(-0.5 * ((t - 5) / 1.5) ** 2)
    return torch.from_numpy(poses.astype(np.float32))


def test_a_gain_that_would_pass_human_speed_gives_way_around_the_fast_strokes():
    generator, poses = ArmSwing(), swing()
    plain = wrist_speed(generator.decode(poses))
    assert 1.0 < plain.max() < WRIST_SPEED_KNEE
    t = np.arange(len(poses)) / FPS
    gain = 1.0 + 0.6 * np.exp(-0.5 * ((t - 5) / 1.0) ** 2)   # loud speech in the middle
    gain[:20] = 0.5                                          # a calm start stays calm
    rhythm = RhythmMap(gain, None)
    unlimited = wrist_speed(generator.decode(with_rhythm(poses[None], rhythm, FPS)[0]))
    assert unlimited.max() > 1.2 * WRIST_SPEED_KNEE
    shaped = rhythm_motion(generator, poses, rhythm)
    speed = wrist_speed(shaped)
    assert speed.max() <= 1.1 * WRIST_SPEED_KNEE
    assert speed.max() > plain.max()                                       # strokes still grow
    assert np.abs(np.diff(speed)).max() <= np.abs(np.diff(unlimited)).max()   # and ease, no pop
    assert np.array_equal(shaped.rotations[:10], generator.decode(with_rhythm(poses[None], rhythm, FPS)[0]).rotations[:10])

def test_a_gain_within_reach_is_applied_exactly():
    generator, poses = ArmSwing(), swing(amplitude=0.2)
    rhythm = RhythmMap(np.full(len(poses), 1.3), None)
    expected = generator.decode(with_rhythm(poses[None], rhythm, FPS)[0])
    assert np.array_equal(rhythm_motion(generator, poses, rhythm).rotations, expected.rotations)


def test_a_stroke_too_fast_without_any_rhythm_slows_down_smoothly():
    generator, poses = ArmSwing(), swing(amplitude=0.9, hz=1.4)
    plain = wrist_speed(generator.decode(poses))
    assert plain.max() > 1.2 * WRIST_SPEED_KNEE
    shaped = rhythm_motion(generator, poses, None)
    speed = wrist_speed(shaped)
    assert speed.max() <= 1.1 * WRIST_SPEED_KNEE
    assert np.abs(np.diff(speed)).max() <= np.abs(np.diff(plain)).max()
    assert np.array_equal(shaped.rotations[:10], generator.decode(poses).rotations[:10])   # still frames stay


def test_the_output_smoothing_covers_only_the_joints_the_checkpoint_names():
    """smoothing_joints: the named joints' channels are smoothed, the others (the torso, whose
    raw output does not jitter) pass unchanged, and the decoder of the style guidance does the
    same; without it every channel is smoothed."""
    from core.models.generator import load_generator
    from core.pipeline.shaping import smooth
    from core.pipeline.style_guidance import decoder_of

    generator = load_generator("diffusion")
    names = generator.channel_names()
    poses = torch.randn(1, 60, len(names))
    generator.smoothing_joints = None
    assert generator.smoothed_channels() is None
    everything = smooth(poses, 1.5, generator.smoothed_channels())
    generator.smoothing_joints = ["RightArm", "RightForeArm", "RightHand", "LeftArm", "LeftForeArm", "LeftHand"]
    arms = generator.smoothed_channels()
    assert [names[k] for k in arms] == [n for n in names if n.split("_")[0] in generator.smoothing_joints]
    torso = [k for k in range(len(names)) if k not in arms]
    smoothed = smooth(poses, 1.5, arms)
    assert torch.equal(smoothed[..., torso], poses[..., torso])
    assert torch.allclose(smoothed[..., arms], everything[..., arms])
    decoder = decoder_of(generator)
    through = decoder.smooth(poses.double())
    assert torch.equal(through[..., torso], poses.double()[..., torso])
    assert torch.allclose(through[..., arms], everything.double()[..., arms], atol=1e-5)
