"""`python -m core evaluate`: every objective metric over the validation data, for the real
motion, the baselines and the generators, written to docs/reports/EVALUATION.md (+ PNG plots).

All systems are scored on the same validation segments (the first `--seconds` of each validation
clip); FGD is always measured against the training motion (the reference distribution), so the
"real validation motion" row is the real-vs-real floor.
"""
from __future__ import annotations

import datetime
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..speech.audio import SAMPLE_RATE
from .. import validation as check
from ..errors import GestureError
from ..evaluation import naturalness_report, voices
from ..evaluation.common import positions_of, progress, relative
from ..evaluation.fgd import FGD_DIR, load_extractors
from ..evaluation.markdown import write_report
from ..evaluation.plots import write_plots
from ..evaluation.scoring import Scorer, build_segments, crop, mean_pose_motion, noise_motion, shifted_onsets
from ..paths import DEFAULT_DATA, REPO
from ..pipeline.generate import generate

DEFAULT_REPORT = REPO / "docs" / "reports" / "EVALUATION.md"
DEFAULT_PLOTS = REPO / "docs" / "evaluation"


def add_arguments(parser) -> None:
    parser.add_argument("--data", default=str(DEFAULT_DATA), help="dataset root (default: ../shared/data)")
    parser.add_argument("--fgd", default=str(FGD_DIR), help="folder of the FGD autoencoders (default: checkpoints/fgd)")
    parser.add_argument("--out", default=str(DEFAULT_REPORT), help="report path (default: docs/reports/EVALUATION.md)")
    parser.add_argument("--plots", default=str(DEFAULT_PLOTS), help="plot folder (default: docs/evaluation)")
    parser.add_argument("--seeds", type=check.cli_int(1), default=3, help="samples (seeds) per stochastic system (default 3)")
    parser.add_argument("--seconds", type=check.cli_float(0.0, minimum_inclusive=False), default=None,
                        help="score only the first SECONDS of each validation clip (default: all of it)")
    parser.add_argument("--generators", nargs="*", default=["diffusion", "flow"], choices=["diffusion", "flow"],
                        help="generators to score (default: both; none = real motion and baselines only)")
    parser.add_argument("--diffusion", default=None, help="diffusion checkpoint (default: the shipped one)")
    parser.add_argument("--flow", default=None, help="flow checkpoint (default: the shipped one)")
    parser.add_argument("--diffusion-steps", type=check.cli_int(1, 500), nargs="*", default=[5, 10, 20, 50],
                        help="step counts of the fast sampler (DPM-Solver++) (default 5 10 20 50)")
    parser.add_argument("--ddpm-seconds", type=check.cli_float(0.0), default=6.0,
                        help="DDPM-500 is scored on the first SECONDS of each segment (default 6; 0 = skip)")
    parser.add_argument("--ddpm-segments", type=check.cli_int(1), default=None,
                        help="... of the first N validation segments only (default: all)")
    parser.add_argument("--flow-temperatures", type=check.cli_float(0.0, check.MAX_TEMPERATURE), nargs="*", default=[0.6, 0.8, 1.0],
                        help="flow sampling temperatures (default 0.6 0.8 1.0)")
    parser.add_argument("--include-mirrors", action="store_true",
                        help="also score the mirrored validation clips (same speech as their originals)")
    parser.add_argument("--threads", type=check.cli_int(1, 1024), default=1, help="torch CPU threads (default 1)")
    parser.add_argument("--sections", nargs="*", default=["validation", "voices", "naturalness"],
                        choices=["validation", "voices", "naturalness"],
                        help="report sections to (re)compute (default: all; naturalness writes its own report, "
                             "--naturalness-out)")
    voices.add_arguments(parser)
    naturalness_report.add_arguments(parser)


def _generate(generator, segments, seeds, label, **kwargs):
    samples, seconds = [], 0.0
    speech = sum(len(s.audio) for s in segments) / SAMPLE_RATE
    for seed in range(seeds):
        out = []
        for k, seg in enumerate(segments):
            t0 = time.time()
            motion = generate(generator, seg.audio, seed=seed + 1000 * k, **kwargs)[0]
            seconds += time.time() - t0
            if motion.num_frames != len(seg.positions):
                raise GestureError(f"{label}: generated {motion.num_frames} frames for a segment of "
                                   f"{len(seg.positions)} (contract: n_frames(len(audio), fps))")
            out.append(positions_of(motion))
        samples.append(out)
        progress(f"  {label}: sample {seed + 1}/{seeds} done ({seconds:.0f} s so far)")
    return samples, seconds / (speech * seeds)


def _load(kind, path):
    from ..models.generator import DEFAULT_CHECKPOINTS, load_generator

    target = Path(path) if path else DEFAULT_CHECKPOINTS[kind]
    if not target.is_file():
        return None, f"no {kind} checkpoint at {relative(target)}"
    try:
        return load_generator(kind, str(target)), ""
    except (GestureError, ImportError) as error:
        return None, f"{kind} checkpoint {relative(target)} could not be loaded: {error}"


def _describe_checkpoint(kind, path) -> str:
    from ..checkpoint import load_checkpoint
    from ..models.generator import DEFAULT_CHECKPOINTS

    target = Path(path) if path else DEFAULT_CHECKPOINTS[kind]
    try:
        _, config = load_checkpoint(target)
    except GestureError:
        return f"{kind.capitalize()} checkpoint `{relative(target)}`."
    training = config.get("training", {}) or {}
    planned = (training.get("train_config") or {}).get("steps")
    step = training.get("step")
    when = datetime.datetime.fromtimestamp(target.stat().st_mtime, datetime.timezone.utc)
    text = f"{kind.capitalize()} checkpoint `{relative(target)}` (written {when:%H:%M} UTC"
    if step is not None:
        text += f", after {step}" + (f" of {planned}" if planned else "") + " training steps"
    if training.get("val_loss") is not None:
        text += f", validation loss {training['val_loss']:.4g}"
    text += ")"
    if config.get("command"):
        text += f", trained by `{config['command']}`"
    return text + "."


@dataclass
class _Collected:
    """What the scoring steps gather for the plots and the report."""
    results: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    checkpoints: list = field(default_factory=list)
    sweep: dict = field(default_factory=lambda: {"diffusion": [], "flow": []})
    speed_curves: dict = field(default_factory=dict)
    hist_sources: dict = field(default_factory=dict)


def run(args) -> int:
    # every section writes into --out and --plots: checked (and made) before any work
    check.output_file(args.out, "--out", create_folder=True)
    check.output_folder(args.plots, "--plots")
    kept = voices.current_section(Path(args.out))  # the validation report rewrites the file
    if "validation" in args.sections:
        run_validation(args)
    if "voices" in args.sections:
        voices.run(args)
    elif kept:
        voices.replace_section(Path(args.out), kept)
    if "naturalness" in args.sections:
        naturalness_report.run(args)
    return 0


def run_validation(args) -> int:
    import torch

    from ..training.dataset import load_dataset

    torch.set_num_threads(max(1, args.threads))
    started = time.time()
    progress(f"loading dataset {args.data}")
    data = load_dataset(args.data, fps=20)
    if not data.val:
        raise GestureError(f"the dataset at {args.data} has no validation clips")
    extractors = load_extractors(args.fgd)
    train_positions = [positions_of(c.motion) for c in data.train]
    val_clips = [c for c in data.val if args.include_mirrors or not getattr(c, "mirrored", False)]
    segments = build_segments(val_clips, args.seconds)
    progress(f"{len(data.train)} training clips, {len(segments)} validation segments "
             f"({sum(s.duration for s in segments):.0f} s); FGD windows {sorted(extractors)}")
    scorer = Scorer(extractors, train_positions, segments)
    seeds = max(1, args.seeds)
    collected = _Collected()
    _score_real_and_baselines(scorer, data, segments, seeds, collected)
    diffusion = _load_requested("diffusion", args.diffusion, args, collected)
    if diffusion is not None:
        _score_diffusion(diffusion, scorer, segments, seeds, args, collected)
    flow = _load_requested("flow", args.flow, args, collected)
    if flow is not None:
        _score_flow(flow, scorer, segments, seeds, args, collected)
    kinds = {g.kind: getattr(getattr(g, "feature_config", None), "kind", "?") for g in (diffusion, flow) if g}
    used = ", ".join(f"{k}: `{v}`" for k, v in kinds.items()) or "none evaluated"
    collected.notes.append("MFCC/log-mel against WavLM speech features: not evaluated. No WavLM-feature checkpoint "
                           "exists in this project (WavLM weights cannot be downloaded on these machines); the "
                           f"evaluated checkpoints use the hand-crafted features of core/speech/features.py ({used}).")

    # keep one entry per generator (the default setting, which overwrote earlier ones)
    hist_sources = collected.hist_sources
    for kind in ("diffusion", "flow"):
        keys = [k for k in hist_sources if k.startswith(kind)]
        for k in keys[:-1]:
            hist_sources.pop(k)
    plots = write_plots(Path(args.plots), collected.results, collected.sweep, collected.speed_curves, segments[0],
                        hist_sources)
    write_report(Path(args.out), args, data, segments, extractors, collected.results, collected.notes, plots,
                 scorer, time.time() - started, collected.checkpoints)
    progress(f"wrote {relative(args.out)} and {len(plots)} plot(s) in {time.time() - started:.0f} s")
    return 0


def _score_real_and_baselines(scorer, data, segments, seeds, collected: _Collected) -> None:
    results = collected.results
    progress("real validation motion")
    real = [s.positions for s in segments]
    results.append(scorer.score("Real validation motion", [real], group="real"))
    progress("real motion with mismatched speech")
    fractions = [(k + 1) / (seeds + 1) for k in range(seeds)]
    results.append(scorer.score("Real motion, mismatched speech", [real] * seeds,
                                onsets=[[shifted_onsets(s, f) for s in segments] for f in fractions],
                                multimodal=False, group="real",
                                note="same motion, speech onsets shifted circularly by "
                                     + ", ".join(f"{f:.2f}" for f in fractions) + " of each segment"))
    progress("mean pose")
    results.append(scorer.score("Mean pose (static)", [[positions_of(mean_pose_motion(
        data.train, s.motion, len(s.positions))) for s in segments]], group="baseline"))
    progress("noise")
    noise = [[positions_of(noise_motion(data.train, s.motion, len(s.positions), np.random.default_rng(1000 * seed + k)))
              for k, s in enumerate(segments)] for seed in range(seeds)]
    results.append(scorer.score("Noise (i.i.d. per frame)", noise, group="baseline",
                                note="joint rotations drawn per frame from the training mean/std"))
    collected.speed_curves["real"] = segments[0].positions
    collected.hist_sources.update(real=real, noise=noise[0])


def _load_requested(kind, path, args, collected: _Collected):
    generator, why = _load(kind, path) if kind in args.generators else (None, "not requested (--generators)")
    if generator is None:
        collected.notes.append(f"{kind.capitalize()} not evaluated: {why}.")
    else:
        collected.checkpoints.append(_describe_checkpoint(kind, path))
    return generator


def _score_diffusion(diffusion, scorer, segments, seeds, args, collected: _Collected) -> None:
    default = getattr(diffusion, "default_steps", 20)
    # the shipped default is always among the rows (it is what users get)
    for steps in sorted(set(args.diffusion_steps) | {default}):
        label = f"Diffusion, DPM-Solver++ {steps} steps" + (" (default)" if steps == default else "")
        progress(label)
        samples, sps = _generate(diffusion, segments, seeds, label, steps=steps, sampler="dpmpp")
        r = scorer.score(label, samples, seconds_per_second=sps, group="diffusion", param=steps)
        collected.results.append(r)
        collected.sweep["diffusion"].append(r)
        if steps == default or "diffusion" not in collected.speed_curves:
            collected.speed_curves["diffusion"] = samples[0][0]
            collected.hist_sources[f"diffusion ({steps} steps)"] = samples[0]
    if not (args.ddpm_seconds and args.ddpm_seconds > 0):
        return
    # DDPM-500 is slow: scored on a subset, beside the real motion and the fast sampler on that subset
    sub = crop(segments[: args.ddpm_segments or len(segments)], args.ddpm_seconds)
    scorer.set_segments(sub)
    label = "Diffusion, DDPM 500 steps"
    progress(f"{label} (first {args.ddpm_seconds:g} s of each segment)")
    samples, sps = _generate(diffusion, sub, seeds, label, sampler="ddpm")
    ddpm = scorer.score(label, samples, seconds_per_second=sps, group="ddpm", param=500,
                        note=f"first {args.ddpm_seconds:g} s of "
                             + (f"the first {args.ddpm_segments} segment(s)" if args.ddpm_segments
                                else "each segment") + " only (see the subset table)")
    ref_steps = getattr(diffusion, "default_steps", 20)
    samples_fast, sps_fast = _generate(diffusion, sub, seeds, f"DPM-Solver++ {ref_steps} (subset)",
                                       steps=ref_steps, sampler="dpmpp")
    subset_rows = [scorer.score("Real validation motion (subset)", [[s.positions for s in sub]], group="subset"),
                   ddpm,
                   scorer.score(f"Diffusion, DPM-Solver++ {ref_steps} steps (subset)", samples_fast,
                                seconds_per_second=sps_fast, group="subset")]
    scorer.set_segments(segments)
    collected.results.extend(subset_rows)


def _score_flow(flow, scorer, segments, seeds, args, collected: _Collected) -> None:
    for temperature in args.flow_temperatures:
        label = f"Flow, temperature {temperature:g}"
        progress(label)
        samples, sps = _generate(flow, segments, seeds, label, temperature=temperature)
        r = scorer.score(label, samples, seconds_per_second=sps, group="flow", param=temperature)
        collected.results.append(r)
        collected.sweep["flow"].append(r)
        if abs(temperature - getattr(flow, "default_temperature", 1.0)) < 1e-9 or "flow" not in collected.speed_curves:
            collected.speed_curves["flow"] = samples[0][0]
            collected.hist_sources[f"flow (T={temperature:g})"] = samples[0]
