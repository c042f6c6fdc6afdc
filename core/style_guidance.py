"""Style from a reference at sampling time: both generators move toward its statistics.

The same recipe for any checkpoint, nothing retrained:
  1. sample the plain output (same seed) and measure its statistics (core.style);
  2. target = plain + strength * (reference - plain)  (core.style.style_targets);
  3. steer toward the target with core.style.StyleCorrection:
       diffusion  the denoiser is guided: at every denoising step the clean-motion prediction x0
                  implied by the noise prediction gets one correction step, and the sampler is
                  handed the noise prediction that implies the corrected x0, so every scheduler
                  (ddpm, ddim, dpmpp) is guided without a change to its update rule and the later
                  steps re-denoise the corrected motion;
       flow       the sampled sequence is corrected (a few line-searched steps with the per-arm
                  "motion" basis: speed and range by scaling the model's own movement). The flow
                  is invertible, so this is the same as sampling with the corrected sequence's
                  latent codes.
Strength 0 never reaches this module: the plain output, bit for bit.

Measured choices (docs/STYLE_TRANSFER.md): the flow starts from its random codes, not from the
paper's latent-code swap (kept as `style_guidance=False`), which lowered the loudness-speed
coupling on unseen voices and left nothing for the correction to gain.
"""
from __future__ import annotations

import torch

from .style import (PoseDecoder, StyleCorrection, check_reference, display_rows, statistic_vector,
                    style_statistics, style_targets)

FLOW_ITERATIONS = 8


def reference_statistics(style, skeleton, fps: float) -> dict:
    """Statistics of a reference Motion on any skeleton core.retarget knows (mapped onto the
    model skeleton first, with the automatic mapping) at the model rate."""
    from .retarget import retarget_motion

    if list(style.skeleton.names) != list(skeleton.names):
        style = retarget_motion(style, skeleton)
    if abs(style.fps - fps) > 1e-6:
        style = style.resample(fps)
    check_reference(style)
    return style_statistics(style)


def decoder_of(generator) -> PoseDecoder:
    """Normalised pose vectors of `generator` -> joint positions, as its generate() decodes them
    (the diffusion's smoothing included)."""
    if generator.kind == "diffusion":
        return PoseDecoder(generator.encoding, generator.fps, smoothing_frames=generator.smoothing_frames)
    return PoseDecoder(generator.encoding, generator.fps, channels=generator.active, fill=generator.neutral)


class DenoiserGuidance:
    """core.diffusion.sample's guidance hook: eps -> the eps whose x0 is corrected."""

    def __init__(self, alpha_bars, correction: StyleCorrection):
        self.alpha_bars = alpha_bars
        self.correction = correction

    def __call__(self, x, eps, index: int):
        a = self.alpha_bars[index].to(torch.float64)
        x0 = (x - (1 - a).sqrt() * eps) / a.sqrt()
        return eps - a.sqrt() / (1 - a).sqrt() * self.correction.delta(x0)


def diffusion_styled(generator, features, style, strength: float, **options) -> torch.Tensor:
    """Guided DiffusionGenerator sampling from its speech_features: (takes, T, C) normalised poses
    before smoothing."""
    reference = reference_statistics(style, generator.skeleton, generator.fps)
    plain = generator.sample_features(features, **options)
    decoder = decoder_of(generator)
    target = style_targets(statistic_vector(decoder.statistics(plain)), reference, strength)
    guidance = DenoiserGuidance(generator.model.schedule.alpha_bars,
                                StyleCorrection(decoder, target, basis="gradient"))
    return generator.sample_features(features, guidance=guidance, **options)


def flow_styled(generator, features, style, strength: float, **options) -> torch.Tensor:
    """FlowGenerator sampling from its speech_features with the statistics correction: (takes, N, C)
    normalised poses."""
    reference = reference_statistics(style, generator.skeleton, generator.fps)
    plain = generator.sample_features(features, **options)
    decoder = decoder_of(generator)
    target = style_targets(statistic_vector(decoder.statistics(plain)), reference, strength)
    return StyleCorrection(decoder, target, basis="motion").apply(plain, FLOW_ITERATIONS)


def style_preview(generator, audio16k, style, strength: float, *, seed: int = 0,
                  arm_length_m: float | None = None) -> dict:
    """What the panel shows next to a style reference: {"reference", "plain", "styled"}, each a
    list of (label, value, unit) rows (core.style.display_rows) for the reference's statistics,
    the output without style and the output at `strength`. Speeds and ranges are in metres on an
    arm of `arm_length_m` (the rig's; default the model skeleton's)."""
    from .style import BodyParts

    parts = BodyParts(generator.skeleton)
    arm = arm_length_m or sum(length for _s, _w, length in parts.arms.values()) / 2
    reference = reference_statistics(style, generator.skeleton, generator.fps)
    plain = style_statistics(generator.generate(audio16k, seed=seed)[0])
    styled = style_statistics(generator.generate(audio16k, seed=seed, style=style, style_strength=strength)[0])
    return {"reference": display_rows(reference, arm), "plain": display_rows(plain, arm),
            "styled": display_rows(styled, arm)}
