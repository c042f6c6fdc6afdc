"""Style from a reference at sampling time: both generators move toward its statistics.

The same recipe for any checkpoint, nothing retrained:
  1. sample the plain output (same seed) and measure its statistics as generate() returns it
     (decoder_of: the checkpoint's output smoothing and the speech rhythm included);
  2. target = plain + strength * (reference - plain)  (core.pipeline.style.style_targets);
  3. correct the sampled sequence toward the target with core.pipeline.style.StyleCorrection (a few
     line-searched steps: a pose offset at the shoulders for height, the model's own gestures scaled for speed,
     in the speech rhythm's pauses as much as in the speech, its slow drift for range; within a
     jerk budget of STYLE_JERK_LIMIT x the plain output's, and folding no elbow past what one can
     do), the arms' pose first, then their motion. For the flow, which is
     invertible, this is the same as sampling with the corrected sequence's latent codes.
Strength 0 never reaches this module: the plain output, bit for bit.

The flow starts from its random codes, not from the paper's latent-code swap (kept as
`style_guidance=False`), which coupled less to the speech; diffusion is corrected after sampling
too, not guided while denoising, which added jerk and motion in the pauses (docs/ARCHITECTURE.md).
"""
from __future__ import annotations

from .style import (
    STYLE_JERK_LIMIT,
    GUIDED_STATISTICS,
    PoseDecoder,
    StyleCorrection,
    reference_statistics,
    statistic_vector,
    style_statistics,
    style_targets,
)

ITERATIONS = 12
# the arms' pose is corrected first, alone: solved together with speed, a reference far above the
# plain output (a hand waved over the head) stalled the line search half way up
POSE_ITERATIONS = 4
HEIGHTS = [i for i, name in enumerate(GUIDED_STATISTICS) if name.endswith("height")]


def decoder_of(generator, rhythm=None) -> PoseDecoder:
    """Normalised pose vectors of `generator` -> joint positions, as the pipeline decodes them
    (the checkpoint's output smoothing and the speech rhythm's map included: the statistics
    are those of the output)."""
    return PoseDecoder(generator.encoding, generator.fps, channels=generator.active, fill=generator.neutral,
                       smoothing_frames=generator.smoothing_frames, rhythm=rhythm,
                       smoothed=generator.smoothed_channels())


def report_plain(report, finish, plain) -> None:
    """report["plain"] (report: a dict or None): the statistics of the plain takes as the pipeline
    returns them; finish(normalised poses) -> Motions is its smoothing, rhythm and decoding."""
    if report is not None:
        report["plain"] = [style_statistics(m) for m in finish(plain)]


def plain_target(generator, plain, rhythm, style, strength: float):
    """Step 2 for either generator, from its plain sample and the rhythm map that the pipeline
    applies after sampling: (decoder, target)."""
    reference = reference_statistics(style, generator.skeleton, generator.fps)
    decoder = decoder_of(generator, rhythm)
    return decoder, style_targets(statistic_vector(decoder.statistics(plain)), reference, strength)


def styled(generator, plain, rhythm, style, strength: float):
    """Either generator's plain sample (takes, T, C) with the statistics correction: normalised
    poses before smoothing and the speech rhythm. The arms' pose is corrected first, then their motion."""
    decoder, target = plain_target(generator, plain, rhythm, style, strength)
    pose_only = statistic_vector(decoder.statistics(plain)).clone()
    pose_only[:, HEIGHTS] = target[:, HEIGHTS]
    correction = StyleCorrection(decoder, pose_only)
    posed = correction.apply(plain, POSE_ITERATIONS)
    correction.target = target
    return correction.apply(posed, ITERATIONS, jerk_limit=STYLE_JERK_LIMIT)
