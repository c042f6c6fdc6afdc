"""Does style transfer work? Measure it for both generators and write docs/reports/STYLE_TRANSFER.md.

    python -m core style-eval --out docs/reports/STYLE_TRANSFER.md     (or python -m core.flow_style_eval)

References: the Bandai dataset-2 upper-body clips (7 styles x 2 actions, clip 001 of each, or
--clips N averaged), retargeted onto the model skeleton. For every generator, method and seed the
plain output (no style) and the styled output on the same speech are measured with
core.pipeline.style.style_statistics, and per (reference, statistic) cell the report gives

    fraction  (styled - plain) / (reference - plain): 0 = no effect, 1 = the reference's value
              (cells where the reference is within MIN_GAP of the plain output are left out:
              there is nowhere to move)
    rank      Spearman correlation across references between the reference's statistic and the
              styled output's (does the output follow the *differences between* references?)

and naturalness: jerk of styled against plain output (GENEA jerk over all joints) and the
Hellinger distance between their joint-speed histograms; and the speech coupling (the voices
evaluation's loudness-wrist speed correlation) on unseen voices, plain against styled.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .. import validation as check
from ..atomic import atomic_path, write_text
from ..errors import ArgumentError, GestureError
from ..evaluation.common import command_line, machine_description, relative
from ..paths import DEFAULT_DATA, REPO
from ..pipeline.generate import generate
from ..pipeline.style import FOLD_KNEE_DEG

STYLES = ("active", "elderly", "exhausted", "feminine", "masculine", "normal", "youthful")
ACTIONS = ("raise-up-right-hand", "wave-left-hand")
SCORED = ("height", "speed", "range", "balance")
# a cell whose reference is this close to the plain output has nowhere to move: not scored
MIN_GAP = {"height": 0.05, "speed": 0.1, "range": 0.03, "balance": 0.1}
# the voices evaluation's coupling metrics (core.evaluation.voices), and which way is better
COUPLING = {"loudness_r": "higher", "pause_ratio": "lower"}
COUPLING_REFERENCES = ("raise-up-right-hand_elderly", "raise-up-right-hand_active",
                       "wave-left-hand_feminine", "wave-left-hand_youthful")


def bandai_references(folder, clips: int = 1, styles=STYLES, actions=ACTIONS) -> dict:
    """{"action_style": [paths]} of the Bandai dataset-2 clips (the first `clips` of each)."""
    folder = Path(folder)
    out = {}
    for action in actions:
        for style in styles:
            paths = sorted(folder.glob(f"dataset-2_{action}_{style}_*.bvh"))[:clips]
            if paths:
                out[f"{action}_{style}"] = paths
    return out


def styled(generator, method: str, audio, reference, strength: float, seed: int):
    """One styled take. method "guided": the generator's style path (statistics guidance);
    "swap": the flow's latent-code swap alone (the paper's method, the baseline)."""
    options = {"style_guidance": False} if method == "swap" else {}
    return generate(generator, audio, seed=seed, style=reference, style_strength=strength, **options)[0]


def evaluate(generator, method: str, audio, references: dict, seeds, strengths, log=print) -> dict:
    """Statistics of plain and styled outputs: {"plain": [stats per seed], "ref": {name: stats},
    "styled": {strength: {name: [stats per seed and clip]}}, "jerk"/"hist": positions-based}."""
    from ..motion.bvh import read_bvh
    from ..motion.skeleton import fk
    from ..pipeline.style import style_statistics
    from ..pipeline.style_guidance import reference_statistics
    from ..evaluation.metrics import jerk

    plain = [generate(generator, audio, seed=seed)[0] for seed in seeds]
    result = {"plain": [style_statistics(m) for m in plain], "ref": {}, "styled": {},
              "jerk_plain": [jerk(fk(m)[0], m.fps) for m in plain], "jerk_styled": [],
              "positions_plain": [fk(m)[0] for m in plain], "positions_styled": [], "seconds": 0.0,
              "runs": 0}
    for strength in strengths:
        result["styled"][strength] = {}
    for name, paths in references.items():
        motions = [read_bvh(p) for p in paths]
        ref_stats = [reference_statistics(m, generator.skeleton, generator.fps) for m in motions]
        result["ref"][name] = {k: float(np.mean([s[k] for s in ref_stats])) for k in ref_stats[0]}
        for strength in strengths:
            values = []
            for motion in motions:
                for seed in seeds:
                    started = time.perf_counter()
                    out = styled(generator, method, audio, motion, strength, seed)
                    result["seconds"] += time.perf_counter() - started
                    result["runs"] += 1
                    values.append(style_statistics(out))
                    if strength == max(strengths):
                        positions = fk(out)[0]
                        result["jerk_styled"].append(jerk(positions, out.fps))
                        result["positions_styled"].append(positions)
            result["styled"][strength][name] = values
        top = result["styled"][max(strengths)][name]
        log(f"  {name}: " + " ".join(f"{k} ref {result['ref'][name][k]:+.2f} styled "
                                     f"{np.mean([v[k] for v in top]):+.2f}" for k in SCORED))
    return result


def mean_stats(values: list) -> dict:
    return {k: float(np.mean([v[k] for v in values])) for k in values[0]}


def fractions(result, strength) -> dict:
    """{(reference, statistic): fraction or None (no gap)}."""
    plain = mean_stats(result["plain"])
    out = {}
    for name, ref in result["ref"].items():
        out_stats = mean_stats(result["styled"][strength][name])
        for stat in SCORED:
            gap = ref[stat] - plain[stat]
            out[(name, stat)] = None if abs(gap) < MIN_GAP[stat] else (out_stats[stat] - plain[stat]) / gap
    return out


def rank_correlations(result, strength) -> dict:
    from scipy.stats import spearmanr

    names = list(result["ref"])
    return {stat: float(spearmanr([result["ref"][n][stat] for n in names],
                                  [mean_stats(result["styled"][strength][n])[stat] for n in names])[0])
            for stat in SCORED}


def coupling(generator, method: str, data: Path, references: dict, seeds: int = 1) -> dict:
    """The voices evaluation's speech coupling (core.evaluation.voices: loudness-wrist speed r,
    pause ratio) on every unseen voice, plain and styled with each COUPLING_REFERENCES clip at
    strength 1 (the same seeds)."""
    from ..motion.bvh import read_bvh
    from ..evaluation import voices

    reference, _ = voices.load_reference(data)
    clips = voices.conditions(voices.load_voices(data / "voices"), [], degraded=False)["unseen voices"]
    plain, _ = voices.generate_takes(generator, clips, seeds)
    styled_takes = []
    names = [n for n in COUPLING_REFERENCES if n in references]
    for name in names:
        options = {"style_guidance": False} if method == "swap" else {}
        takes, _ = voices.generate_takes(generator, clips, seeds, style=read_bvh(references[name][0]),
                                         style_strength=1.0, **options)
        styled_takes += takes
    plain, styled = voices.summarise(plain, reference), voices.summarise(styled_takes, reference)
    return {"plain": {k: plain[k] for k in COUPLING}, "styled": {k: styled[k] for k in COUPLING},
            "clips": len(clips), "references": names}


def summary(result, strengths) -> dict:
    from ..evaluation.metrics import hellinger_distance, speed_histogram

    top = max(strengths)
    cells = fractions(result, top)
    scored = [v for v in cells.values() if v is not None]
    out = {"median": float(np.median(scored)) if scored else float("nan"), "cells": len(scored),
           "all_cells": len(cells), "rank": rank_correlations(result, top),
           "per_stat": {s: float(np.median([v for (n, st), v in cells.items() if st == s and v is not None]
                                           or [np.nan])) for s in SCORED},
           "jerk_ratio": float(np.mean(result["jerk_styled"]) / np.mean(result["jerk_plain"])),
           "hellinger": hellinger_distance(speed_histogram(result["positions_plain"], 20.0),
                                           speed_histogram(result["positions_styled"], 20.0)),
           "seconds_per_run": result["seconds"] / max(1, result["runs"])}
    out["by_strength"] = {}
    for strength in strengths:
        values = [v for v in fractions(result, strength).values() if v is not None]
        out["by_strength"][strength] = float(np.median(values)) if values else float("nan")
    return out


def write_plot(path: Path, results: dict, strengths) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..evaluation.metrics import joint_speed

    top = max(strengths)
    rows = list(results)
    fig, axes = plt.subplots(len(rows), len(SCORED) + 1, figsize=(3.2 * (len(SCORED) + 1), 3.0 * len(rows)),
                             squeeze=False)
    for r, label in enumerate(rows):
        result = results[label]
        plain = mean_stats(result["plain"])
        names = list(result["ref"])
        for c, stat in enumerate(SCORED):
            ax = axes[r][c]
            ref = [result["ref"][n][stat] for n in names]
            out = [mean_stats(result["styled"][top][n])[stat] for n in names]
            low, high = min(ref + out + [plain[stat]]), max(ref + out + [plain[stat]])
            ax.plot([low, high], [low, high], color="0.7", lw=1, label="output = reference")
            ax.axhline(plain[stat], color="tab:gray", ls="--", lw=1, label="plain output")
            ax.scatter(ref, out, s=18, color="tab:blue", label="styled output")
            ax.set_xlabel(f"reference {stat}")
            ax.set_ylabel(f"styled {stat}")
            ax.set_title(f"{label}: {stat}", fontsize=9)
            if r == 0 and c == 0:
                ax.legend(fontsize=6)
        ax = axes[r][-1]
        bins = np.linspace(0, 3, 61)
        for key, colour, text in (("positions_plain", "tab:gray", "plain"), ("positions_styled", "tab:blue", "styled")):
            speeds = np.concatenate([joint_speed(p, 20.0).ravel() for p in result[key]])
            ax.hist(np.minimum(speeds, 2.999), bins=bins, density=True, histtype="step", color=colour, label=text)
        ax.set_xlabel("joint speed (m/s)")
        ax.set_title(f"{label}: speed histogram", fontsize=9)
        ax.legend(fontsize=6)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as temporary:
        fig.savefig(temporary, dpi=90)
    plt.close(fig)


def markdown(results: dict, summaries: dict, couplings: dict, meta: dict, strengths) -> str:
    top = max(strengths)
    lines = ["# Style transfer (measured)", "",
             f"Written by `{meta['command']}` on {meta['machine']}; {meta['seconds']:.0f} s in all.", "",
             f"Speech: {meta['speech']}. Seeds {meta['seeds']}. References: {meta['references']}. "
             f"Checkpoints: {meta['checkpoints']}.", "",
             "Statistics (core/pipeline/style.py, on the model skeleton, normalised by the skeleton's arm length): "
             "**height** mean wrist height above the shoulder (arm lengths), **speed** mean wrist speed "
             "relative to the shoulder (arm lengths/s), **range** spatial spread of the wrist (arm lengths), "
             "**balance** (right - left speed) / (right + left). **fraction** = (styled - plain) / "
             "(reference - plain), per (reference, statistic) cell on seed means; cells where the reference "
             f"is within {', '.join(f'{k} {v:g}' for k, v in MIN_GAP.items())} of the plain output are not "
             "scored. **rank** = Spearman correlation across references between the reference and the "
             "styled output.", "",
             "Method (core/pipeline/style_guidance.py): the plain output is sampled and measured, the target is "
             "plain + strength x (reference - plain) per arm (height, speed, range; the torso is left to "
             "the model), and each generator's sampled sequence is corrected toward it by a few "
             "Gauss-Newton steps on the statistics of the decoded motion (core.pipeline.style.StyleCorrection: "
             "a pose offset at the shoulders for height, the model's own gestures scaled for speed, in the "
             "speech rhythm's pauses as much as in the speech, its slow drift for range, within a jerk budget of 2x the "
             f"plain output's, adding no elbow fold past {FOLD_KNEE_DEG:g} degrees that the plain output "
             "lacked). "
             "\"code swap only\" is the paper's latent-code swap of the flow (the method "
             "before this change; `generate(..., style_guidance=False)`).", "",
             "## Summary", "",
             f"Targets: median fraction >= 0.5, rank >= 0.6 for height, speed and range, styled jerk <= 2x plain. "
             f"Style strength {top:g}.", "",
             "| generator / method | median fraction (cells) | height | speed | range | balance | rank height | rank speed | rank range | rank balance | jerk styled / plain | speed-histogram Hellinger | s per styled take |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, s in summaries.items():
        lines.append(f"| {label} | {s['median']:.2f} ({s['cells']}/{s['all_cells']}) | "
                     + " | ".join(f"{s['per_stat'][k]:.2f}" for k in SCORED) + " | "
                     + " | ".join(f"{s['rank'][k]:.2f}" for k in SCORED)
                     + f" | {s['jerk_ratio']:.2f} | {s['hellinger']:.3f} | {s['seconds_per_run']:.2f} |")
    if len(strengths) > 1:
        lines += ["", "Median fraction by style strength (0 is the plain output by construction):", "",
                  "| generator / method | " + " | ".join(f"strength {s:g}" for s in strengths) + " |",
                  "|---|" + "---|" * len(strengths)]
        for label, s in summaries.items():
            lines.append(f"| {label} | " + " | ".join(f"{s['by_strength'][k]:.2f}" for k in strengths) + " |")
    if couplings:
        first = next(iter(couplings.values()))
        lines += ["", "## Speech coupling on unseen voices", "",
                  "The voices evaluation's coupling metrics (`core/evaluation/voices.py`: loudness-wrist speed "
                  "correlation, best lag within +-0.5 s; pause ratio = wrist speed in pauses of >= 0.4 s / while "
                  f"speaking) on all {first['clips']} unseen voices (`../shared/data/voices`), 1 seed; styled: "
                  f"strength 1 with {', '.join(first['references'])} in turn, pooled. Target (issue 15): "
                  "styled no more than 10 % worse than plain.", "",
                  "| generator / method | loudness r plain | styled | change | pause ratio plain | styled | change |",
                  "|---|---|---|---|---|---|---|"]
        for label, c in couplings.items():
            cells = []
            for key, better in COUPLING.items():
                plain, styled = c["plain"][key], c["styled"][key]
                change = (styled - plain) / abs(plain) * 100 if plain else float("nan")
                worse = -change if better == "higher" else change
                cells.append(f"{plain:.3f} | {styled:.3f} | {change:+.0f} %{' ✗' if worse > 10 else ' ✓'}")
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines += ["", f"![reference against styled output, and joint-speed histograms]({meta['plot']})", ""]
    for label, result in results.items():
        plain = mean_stats(result["plain"])
        cells = fractions(result, top)
        lines += [f"## {label}: per reference", "",
                  "Plain output: " + ", ".join(f"{k} {plain[k]:+.2f}" for k in SCORED) + ".", "",
                  "| reference | " + " | ".join(f"{k}: ref / styled / fraction" for k in SCORED) + " |",
                  "|---|" + "---|" * len(SCORED)]
        for name, ref in result["ref"].items():
            out = mean_stats(result["styled"][top][name])
            cols = []
            for k in SCORED:
                f = cells[(name, k)]
                cols.append(f"{ref[k]:+.2f} / {out[k]:+.2f} / " + ("-" if f is None else f"{f:.2f}"))
            lines.append(f"| {name} | " + " | ".join(cols) + " |")
        lines.append("")
    if meta.get("notes"):
        lines += ["## Notes", ""] + meta["notes"] + [""]
    return "\n".join(lines)


def add_arguments(parser) -> None:
    parser.add_argument("--data", default=str(DEFAULT_DATA))
    parser.add_argument("--speech", default=None,
                        help="speech file (default: voices/fr_f_fleurs_fr-fr_01.wav in --data, an unseen voice)")
    parser.add_argument("--seconds", type=check.cli_float(0.0, minimum_inclusive=False), default=20.0,
                        help="length of speech used")
    parser.add_argument("--seeds", type=check.cli_int(1), default=2)
    parser.add_argument("--clips", type=check.cli_int(1), default=1, help="Bandai clips per (action, style), averaged")
    parser.add_argument("--strengths", default="0.5,1", help="style strengths (the largest is scored)")
    parser.add_argument("--runs", default="flow:swap,flow:guided,diffusion:guided",
                        help="generator:method pairs (method: guided, or swap = the flow's code swap alone)")
    parser.add_argument("--no-coupling", action="store_true", help="skip the unseen-voice coupling")
    parser.add_argument("--out", default=str(REPO / "docs" / "reports" / "STYLE_TRANSFER.md"))


def run(args) -> int:
    import torch

    from ..speech.audio import load_audio
    from ..models.generator import DEFAULT_CHECKPOINTS, load_generator

    torch.set_num_threads(1)
    started = time.time()
    data = Path(args.data)
    speech = Path(args.speech) if args.speech else data / "voices" / "fr_f_fleurs_fr-fr_01.wav"
    check.output_file(args.out, "--out", inputs=[speech], create_folder=True)
    try:
        strengths = sorted(check.number("--strengths", float(s), 0.0, 1.0) for s in args.strengths.split(","))
    except ValueError:
        raise ArgumentError(f"--strengths takes numbers separated by commas, got {args.strengths!r}") from None
    audio = load_audio(speech)[:int(args.seconds * 16000)]
    references = bandai_references(data / "bandai2", args.clips)
    if not references:
        raise GestureError(f"no Bandai dataset-2 clips in {data / 'bandai2'}")
    seeds = tuple(range(args.seeds))
    results, summaries, couplings, generators = {}, {}, {}, {}
    for run in args.runs.split(","):
        kind, method = run.split(":")
        generator = generators.get(kind) or generators.setdefault(kind, load_generator(kind))
        label = f"{kind} ({'code swap only, before' if method == 'swap' else 'guided'})"
        print(label)
        results[label] = evaluate(generator, method, audio, references, seeds, strengths)
        summaries[label] = summary(results[label], strengths)
        if not args.no_coupling and method == "guided":   # the code swap is the fractions' baseline only
            couplings[label] = coupling(generator, method, data, references)
        print(f"  median fraction {summaries[label]['median']:.2f}, rank {summaries[label]['rank']}")
    out = Path(args.out)
    plot = out.parent / "style_transfer" / "style_transfer.png"
    write_plot(plot, results, strengths)
    meta = {"command": command_line("style-eval", args),
            "machine": machine_description(), "seconds": time.time() - started,
            "speech": f"the first {len(audio) / 16000:g} s of `{relative(speech)}`",
            "seeds": f"0..{len(seeds) - 1}",
            "references": f"{len(references)} Bandai dataset-2 clips ({args.clips} per action and style) in "
                          f"`{relative(data / 'bandai2')}`",
            "checkpoints": ", ".join(f"{k} `{relative(DEFAULT_CHECKPOINTS[k])}`" for k in generators),
            "plot": str(plot.relative_to(out.parent))}
    write_text(out, markdown(results, summaries, couplings, meta, strengths))
    print(f"wrote {out} and {plot}")
    return 0

