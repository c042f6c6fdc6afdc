"""The unseen-voice evaluation: the `voices` section of `python -m core evaluate`.

Both generators speak with voices they never heard (`../shared/data/voices`) and with degraded
copies of the ZEGGS validation speech (pitch, formants, noise, reverb, gain; `core.speech.augment`), and
their wrists are compared with the real ZEGGS validation motion. Every quantity uses the wrist
positions in the hips' frame (R_hips^-1 (p_wrist - p_hips)) at 30 fps, both wrists pooled:

- mean wrist speed (cm/s);
- Hellinger distance of the wrist-speed histogram (0.05 m/s bins) to the real one;
- speed minima per second (local minima of the speed smoothed over 0.1 s: gesture phrase ends);
- wrist height distance: 1-D Wasserstein distance (cm) of the wrist heights to the real ones;
- jerk ratio: mean wrist jerk / the real motion's;
- pause ratio: mean wrist speed in pauses (core.speech.vad.pauses, >= 0.3 s) / while speaking; speech and pauses from
  the Silero VAD (`core.speech.vad`) on the clean speech;
- loudness-speed correlation: Pearson r of the loudness envelope (dB, 66 ms RMS, floor 50 dB
  below the peak) and the wrist speed, both smoothed over 0.1 s, best lag within +-0.5 s;
- hips drift: the largest horizontal distance of the hips from their first position (cm);
- seed diversity: mean distance between the wrists of takes with different seeds (cm); for real
  motion, between different validation takes over their common length.

For degraded copies the timing references (VAD, loudness) come from the clean speech: the question
is whether the motion still follows the speech when the recording changes.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.stats import wasserstein_distance

from ..errors import GestureError
from . import metrics as M
from ..paths import DEFAULT_DATA
from .common import command_line, machine_description, progress, relative
from ..pipeline.generate import generate

EVAL_FPS = 30.0
WRISTS = ("RightHand", "LeftHand")
MAX_LAG_S = 0.5
SMOOTH_S = 0.1
LOUDNESS_WINDOW_S = 2 / 30
LOUDNESS_FLOOR_DB = 50.0
SPEED_BIN = 0.05   # m/s
SPEED_MAX = 3.0
VOICES_DIR = DEFAULT_DATA / "voices"
BEGIN, END = "<!-- voices:begin -->", "<!-- voices:end -->"
# Not in the reference: the 067 take comes from a BVH whose arm channels were re-expressed inexactly
# (docs/DATA.md), which makes its wrists far jerkier than the other takes'
REFERENCE_EXCLUDED_GROUPS = ("067_Speech_2",)
SHIFTS = (0.25, 0.5, 0.75)
ALL_DEGRADED = "validation, all degradations pooled"
STYLED = "unseen voices, styled"   # with --voices-style: the same clips and seeds with each reference
COMPACT_ROWS = ("unseen voices", STYLED, "validation speech (the actor)", ALL_DEGRADED)  # rows of an ablation table

# the unseen-voice targets: (metric key, test on the value, text); "real" is the real motion's value
TARGETS = {
    "speed": (lambda v, real: abs(v / real - 1) <= 0.2, "within ±20 % of real"),
    "hellinger": (lambda v, real: v <= 0.20, "≤ 0.20"),
    "jerk_ratio": (lambda v, real: 0.7 <= v <= 1.4, "0.7–1.4"),
    "pause_ratio": (lambda v, real: v <= 0.45, "≤ 0.45"),
    "loudness_r": (lambda v, real: v >= 0.35, "≥ 0.35"),
    "drift_worst": (lambda v, real: v <= 40.0, "≤ 40 cm (worst clip)"),
    "diversity": (lambda v, real: v >= 0.7 * real, "≥ 0.7 × real"),
}
COLUMNS = [("speed", "wrist speed (cm/s)"), ("hellinger", "speed Hellinger"),
           ("minima", "speed minima /s"), ("height", "wrist height dist. (cm)"),
           ("jerk_ratio", "jerk / real"), ("pause_ratio", "pause ÷ speech speed"),
           ("loudness_r", "loudness–speed r"), ("drift", "hips drift (cm)"),
           ("drift_worst", "worst drift (cm)"), ("diversity", "seed diversity (cm)")]


def add_arguments(parser) -> None:
    group = parser.add_argument_group("voices section (unseen voices and degraded speech)")
    group.add_argument("--voices", default=str(VOICES_DIR),
                       help="folder of unseen-speaker recordings (default: ../shared/data/voices)")
    group.add_argument("--voices-seeds", type=int, default=2, help="takes (seeds) per clip (default 2)")
    group.add_argument("--voices-quick", action="store_true",
                       help="unseen voices and the clean validation speech only (no degraded copies)")
    group.add_argument("--voices-variants", nargs="*", default=None, metavar="LABEL=CHECKPOINT[@OPTIONS]",
                       help="instead of the two generators, compare these checkpoints (an ablation); "
                            "@1.5 sets a diffusion checkpoint's speech adherence (guidance scale), "
                            "@pause_calm=0,emphasis=0 the speech rhythm (core.pipeline.rhythm), "
                            "@smoothing_frames=1 the temporal smoothing (sigma in frames), "
                            "@steps=8 the diffusion sampler's steps")
    group.add_argument("--voices-style", nargs="*", default=[], metavar="REFERENCE.bvh",
                       help="style references: every system also runs on the unseen voices styled with each "
                            "of them (row 'unseen voices, styled'), to check that a style keeps the speech coupling")
    group.add_argument("--voices-style-strength", type=float, default=1.0,
                       help="style strength of the styled rows (default 1)")


# ------------------------------------------------------------------------------ measurements


@dataclass
class Take:
    """One motion on one speech clip, reduced to what the metrics need (30 fps)."""
    wrists: np.ndarray   # (T, 2, 3) m, in the hips' frame
    hips: np.ndarray     # (T, 3) m, global
    audio: np.ndarray    # the clean speech that times it


def take_of(motion, audio) -> Take:
    from ..motion import rotations as rot
    from ..speech.audio import n_frames
    from ..motion.skeleton import fk

    frames = n_frames(len(audio), EVAL_FPS)
    if motion.fps != EVAL_FPS or motion.num_frames != frames:
        motion = motion.resample(EVAL_FPS, frames)
    positions, rotations = fk(motion)
    names = motion.skeleton.names
    hips = positions[:, 0]
    inverse = rot.quat_inv(rotations[:, 0])
    wrists = np.stack([rot.quat_apply(inverse, positions[:, names.index(w)] - hips) for w in WRISTS], axis=1)
    return Take(wrists, hips, np.asarray(audio, np.float32))


def wrist_speed(take: Take) -> np.ndarray:
    """(T-1, 2) m/s; sample i lies between frames i and i+1."""
    return M.joint_speed(take.wrists, EVAL_FPS)


def _sample_times(count: int) -> np.ndarray:
    return (np.arange(count) + 0.5) / EVAL_FPS


def pause_mask(take: Take, count: int) -> tuple[np.ndarray, np.ndarray]:
    """(speech, pause) masks over the speed samples: pauses from core.speech.vad.pauses."""
    from ..speech.vad import pauses, speech_activity

    _, speech = speech_activity(take.audio, _sample_times(count))
    pause = np.zeros(count, dtype=bool)
    for start, stop in pauses(speech, EVAL_FPS):
        pause[start:stop] = True
    return speech, pause


def loudness_envelope(audio: np.ndarray, count: int) -> np.ndarray:
    """dB RMS of a LOUDNESS_WINDOW_S window around every speed sample, floored LOUDNESS_FLOOR_DB below the peak."""
    half = int(round(LOUDNESS_WINDOW_S * 16000 / 2))
    centres = np.round(_sample_times(count) * 16000).astype(np.int64)
    padded = np.pad(np.asarray(audio, np.float64), (half, half + 1))
    cumulative = np.concatenate([[0.0], np.cumsum(padded ** 2)])
    energy = (cumulative[centres + 2 * half] - cumulative[centres]) / (2 * half)
    db = 10 * np.log10(energy + 1e-12)
    return np.maximum(db, db.max() - LOUDNESS_FLOOR_DB)


def best_lag_correlation(a: np.ndarray, b: np.ndarray, max_lag: int) -> float:
    """max over lags |L| <= max_lag of Pearson r(a[t], b[t + L])."""
    best = -1.0
    for lag in range(-max_lag, max_lag + 1):
        x, y = (a[:len(a) - lag], b[lag:]) if lag >= 0 else (a[-lag:], b[:len(b) + lag])
        if len(x) < 3 or x.std() == 0 or y.std() == 0:
            continue
        best = max(best, float(np.corrcoef(x, y)[0, 1]))
    return best if best > -1.0 else float("nan")


def loudness_speed_r(take: Take) -> float:
    speed = wrist_speed(take).mean(axis=1)
    loudness = loudness_envelope(take.audio, len(speed))
    sigma = SMOOTH_S * EVAL_FPS
    return best_lag_correlation(gaussian_filter1d(loudness, sigma), gaussian_filter1d(speed, sigma),
                                int(round(MAX_LAG_S * EVAL_FPS)))


def hips_drift(take: Take) -> float:
    """Largest horizontal (x, z) distance of the hips from their first position, cm."""
    offset = take.hips[:, [0, 2]] - take.hips[:1, [0, 2]]
    return float(np.linalg.norm(offset, axis=1).max() * 100)


def seed_distance(a: Take, b: Take) -> float:
    frames = min(len(a.wrists), len(b.wrists))
    return float(np.linalg.norm(a.wrists[:frames] - b.wrists[:frames], axis=-1).mean() * 100)


def _histogram(takes) -> np.ndarray:
    return M.speed_histogram([t.wrists for t in takes], EVAL_FPS, SPEED_BIN, SPEED_MAX)


def _heights(takes) -> np.ndarray:
    return np.concatenate([t.wrists[..., 1].ravel() for t in takes]) * 100


def _pooled_jerk(takes) -> float:
    frames = [len(t.wrists) - 3 for t in takes]
    return float(np.average([M.jerk(t.wrists, EVAL_FPS) for t in takes], weights=frames))


@dataclass
class Reference:
    """The real validation motion with its own speech: what generated motion is compared with."""
    takes: list
    histogram: np.ndarray = None
    heights: np.ndarray = None
    jerk: float = None

    def __post_init__(self):
        self.histogram = _histogram(self.takes)
        self.heights = _heights(self.takes)
        self.jerk = _pooled_jerk(self.takes)


def summarise(takes_per_clip: list, reference: Reference) -> dict:
    """Metrics of a system on a set of clips: takes_per_clip[c] = the takes (seeds) on clip c."""
    flat = [t for takes in takes_per_clip for t in takes]
    speeds = [wrist_speed(t) for t in flat]
    pause_speed, speech_speed = [], []
    minima, seconds = 0, 0.0
    for take, speed in zip(flat, speeds):
        speech, pause = pause_mask(take, len(speed))
        pause_speed.append(speed[pause].ravel())
        speech_speed.append(speed[speech].ravel())
        minima += len(M.motion_beats(take.wrists, EVAL_FPS, SMOOTH_S))
        seconds += len(take.wrists) / EVAL_FPS
    pause_speed, speech_speed = np.concatenate(pause_speed), np.concatenate(speech_speed)
    diversity = [seed_distance(a, b) for takes in takes_per_clip
                 for i, a in enumerate(takes) for b in takes[i + 1:]]
    drifts = [hips_drift(t) for t in flat]
    return {
        "speed": float(np.concatenate([s.ravel() for s in speeds]).mean() * 100),
        "hellinger": M.hellinger_distance(_histogram(flat), reference.histogram),
        "minima": minima / seconds,
        "height": float(wasserstein_distance(_heights(flat), reference.heights)),
        "height_offset": float(_heights(flat).mean() - reference.heights.mean()),
        "jerk_ratio": _pooled_jerk(flat) / reference.jerk,
        "pause_ratio": (float(pause_speed.mean() / speech_speed.mean())
                        if pause_speed.size and speech_speed.size else float("nan")),
        "loudness_r": float(np.nanmean([loudness_speed_r(t) for t in flat])),
        "drift": float(np.mean(drifts)),
        "drift_worst": float(np.max(drifts)),
        "diversity": float(np.mean(diversity)) if diversity else float("nan"),
    }


def real_rows(reference: Reference) -> dict:
    """The real motion's own values: with its own speech, and with that speech shifted in time."""
    takes = reference.takes
    pairs = [(i, j) for i in range(len(takes)) for j in range(i + 1, len(takes))]
    own = summarise([[t] for t in takes], reference)
    own["hellinger"] = float(np.mean([M.hellinger_distance(_histogram([takes[i]]), _histogram([takes[j]]))
                                      for i, j in pairs]))
    own["height"] = float(np.mean([wasserstein_distance(_heights([takes[i]]), _heights([takes[j]]))
                                   for i, j in pairs]))
    own["diversity"] = float(np.mean([seed_distance(takes[i], takes[j]) for i, j in pairs]))
    # chance level of the coupling metrics: the same motion with its speech shifted circularly
    shifted = [[Take(t.wrists, t.hips, np.roll(t.audio, int(len(t.audio) * f))) for f in SHIFTS] for t in takes]
    mismatched = summarise(shifted, reference)
    for key in ("hellinger", "height", "diversity"):
        mismatched[key] = own[key]
    return {"real ZEGGS validation, own speech": own, "real ZEGGS validation, shifted speech": mismatched}


# ------------------------------------------------------------------------------ data


def load_reference(data_root) -> tuple[Reference, list]:
    """Real validation takes (not the mirrors: same speech) at 30 fps, and their clean speech."""
    from ..training.dataset import load_dataset

    data = load_dataset(data_root, fps=EVAL_FPS)
    clips = [c for c in data.val if not c.mirrored and c.group not in REFERENCE_EXCLUDED_GROUPS]
    if not clips:
        raise GestureError(f"the dataset at {data_root} has no validation clips")
    takes = [take_of(c.motion, c.load_audio()) for c in clips]
    return Reference(takes), [(c.name, t.audio) for c, t in zip(clips, takes)]


def load_voices(folder) -> list:
    from ..speech.audio import load_audio

    folder = Path(folder)
    files = sorted(p for p in folder.glob("*.wav")) if folder.is_dir() else []
    if not files:
        raise GestureError(f"no unseen-voice recordings (*.wav) in {folder}; pass --voices DIR")
    return [(p.stem, load_audio(p)) for p in files]


def conditions(voices, validation, degraded: bool = True) -> dict:
    """name -> list of (clip name, audio to generate from, clean audio that times it)."""
    from ..speech.augment import DEGRADATIONS

    out = {"unseen voices": [(n, a, a) for n, a in voices],
           "validation speech (the actor)": [(n, a, a) for n, a in validation]}
    for label, degrade in DEGRADATIONS.items() if degraded else ():
        out[f"validation, {label}"] = [(n, degrade(a), a) for n, a in validation]
    return out


def generate_takes(generator, clips, seeds: int, **options) -> tuple[list, list]:
    """(takes per clip, seconds of generation per second of speech); options go to generate()."""
    out, spent, speech = [], 0.0, 0.0
    for k, (_, audio, clean) in enumerate(clips):
        takes = []
        for seed in range(seeds):
            started = time.perf_counter()
            motion = generate(generator, audio, seed=seed + 1000 * k, **options)[0]
            spent += time.perf_counter() - started
            speech += len(audio) / 16000
            takes.append(take_of(motion, clean))
        out.append(takes)
    return out, spent / max(speech, 1e-9)


def style_references(paths) -> list:
    """(name, Motion) of the --voices-style references."""
    from ..motion.bvh import read_bvh

    return [(Path(p).stem, read_bvh(p)) for p in paths]


def styled_row(generator, clips, styles, args, reference, options) -> dict:
    """The unseen-voice metrics with every style reference in turn (same seeds as the plain
    row), pooled: takes_per_clip holds one clip's takes per (clip, reference)."""
    takes = []
    for name, motion in styles:
        progress(f"voices: styled with {name} (strength {args.voices_style_strength:g})")
        styled, _ = generate_takes(generator, clips, max(1, args.voices_seeds), style=motion,
                                   style_strength=args.voices_style_strength, **options)
        takes += styled
    return summarise(takes, reference)


def per_clip(takes_per_clip, clips, reference) -> list:
    return [(name, summarise([takes], reference)) for (name, _, _), takes in zip(clips, takes_per_clip)]


# ------------------------------------------------------------------------------ run + report


@dataclass
class SystemResult:
    label: str
    rows: dict = field(default_factory=dict)      # condition -> metrics
    voices: list = field(default_factory=list)    # (clip, metrics) on the unseen voices
    seconds_per_second: float = float("nan")


VARIANT_OPTIONS = ("speech_adherence", "pause_calm", "emphasis", "smoothing_frames", "steps")


def variant_options(spec: str) -> dict:
    """'1.5' (a speech adherence), 'pause_calm=0,emphasis=0' or 'steps=8' (a diffusion checkpoint's
    sampler steps) -> generate() options."""
    options = {}
    for item in spec.split(","):
        key, _, value = item.rpartition("=")
        key = key or "speech_adherence"
        if key not in VARIANT_OPTIONS:
            raise GestureError(f"--voices-variants: unknown option {key!r} (use {', '.join(VARIANT_OPTIONS)})")
        try:
            options[key] = int(value) if key == "steps" else float(value)
        except ValueError:
            raise GestureError(f"--voices-variants: {key} takes a number, got {value!r}") from None
    return options


def systems_to_run(args) -> list:
    """(label, kind, checkpoint, generate options) per system: the two generators, or the --voices-variants."""
    from ..checkpoint import load_checkpoint
    from ..models.generator import DEFAULT_CHECKPOINTS

    if getattr(args, "voices_variants", None):
        out = []
        for item in args.voices_variants:
            if "=" not in item:
                raise GestureError(f"--voices-variants takes LABEL=CHECKPOINT, got {item!r}")
            label, path = item.split("=", 1)
            options = {}
            if "@" in path:
                path, spec = path.rsplit("@", 1)
                options = variant_options(spec)
            _, config = load_checkpoint(path)
            out.append((label, config.get("kind", "diffusion"), path, options))
        return out
    return [(kind, kind, getattr(args, kind, None) or str(DEFAULT_CHECKPOINTS[kind]), {})
            for kind in getattr(args, "generators", ["diffusion", "flow"])]


def evaluate(args) -> tuple[dict, list, Reference]:
    from ..models.generator import load_generator

    progress("voices: real validation motion")
    reference, validation = load_reference(args.data)
    real = real_rows(reference)
    clips = conditions(load_voices(args.voices), validation, degraded=not args.voices_quick)
    styles = style_references(getattr(args, "voices_style", None) or [])
    results = []
    for label, kind, path, options in systems_to_run(args):
        generator = load_generator(kind, path)
        result = SystemResult(label)
        degraded = []
        for condition, items in clips.items():
            progress(f"voices: {label}: {condition} ({len(items)} clips x {args.voices_seeds} seeds)")
            takes, sps = generate_takes(generator, items, max(1, args.voices_seeds), **options)
            result.rows[condition] = summarise(takes, reference)
            if condition == "unseen voices":
                result.voices = per_clip(takes, items, reference)
                result.seconds_per_second = sps
                if styles:
                    result.rows[STYLED] = styled_row(generator, items, styles, args, reference, options)
            elif condition.startswith("validation, "):
                degraded += takes
        if degraded:
            result.rows[ALL_DEGRADED] = summarise(degraded, reference)
        results.append(result)
    return real, results, reference


def _fmt(value, digits=2):
    return "–" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def _mark(key, value, real_value):
    if key not in TARGETS or value is None or not np.isfinite(value):
        return ""
    return " ✓" if TARGETS[key][0](value, real_value) else " ✗"


def section(args, real, results, plots) -> list:
    own = real["real ZEGGS validation, own speech"]
    title = "Ablation on unseen voices" if args.voices_variants else "Unseen voices and degraded speech"
    lines = [BEGIN, f"## {title} (`--sections voices`)", "",
             f"Command: `{command_line('evaluate', args)}`  ",
             f"Machine: {machine_description()}. Written {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
             "",
             f"Speech: {len(results[0].voices) if results else 0} recordings of unseen speakers "
             f"(`{relative(args.voices)}`), the ZEGGS validation speech of the training actor, and "
             "degraded copies of it (`core.speech.augment.DEGRADATIONS`). Motion: each generator's default "
             f"setting, {args.voices_seeds} seeds per clip. Reference: the real ZEGGS validation motion "
             "(non-mirrored tails of the takes; not 067_Speech_2, see `REFERENCE_EXCLUDED_GROUPS`). Wrist positions in the hips' frame at 30 fps; "
             "definitions in `core/evaluation/voices.py`. ✓/✗: issue 12's targets "
             "(" + "; ".join(f"{k.replace('_', ' ')} {t[1]}" for k, t in TARGETS.items()) + ").", ""]
    if getattr(args, "voices_style", None):
        lines += [f"\"{STYLED}\": the same clips and seeds with style strength {args.voices_style_strength:g} "
                  "and each of " + ", ".join(f"`{Path(p).stem}`" for p in args.voices_style) + " in turn.", ""]
    header = "| system | speech | " + " | ".join(title for _, title in COLUMNS) + " |"
    lines += [header, "|" + "---|" * (len(COLUMNS) + 2)]
    for name, row in real.items():
        lines.append(f"| real motion | {name.split(', ', 1)[1]} | "
                     + " | ".join(_fmt(row[k]) for k, _ in COLUMNS) + " |")
    for result in results:
        for condition, row in result.rows.items():
            if args.voices_variants and condition not in COMPACT_ROWS:
                continue
            lines.append(f"| {result.label} | {condition} | "
                         + " | ".join(_fmt(row[k]) + _mark(k, row[k], own.get(k)) for k, _ in COLUMNS) + " |")
    lines += ["", "Real-motion row: Hellinger, height distance and diversity are between different real takes "
              "(the floor); jerk ratio is 1 by definition. \"Shifted speech\" pairs each real take with its own "
              "speech shifted circularly by 1/4, 1/2 and 3/4 of its length: the coupling metrics' chance level.", ""]
    for result in results:
        if not result.voices or args.voices_variants:
            continue
        lines += [f"Per voice, {result.label} ({result.seconds_per_second:.3f} s of generation per second "
                  "of speech, features included, 1 thread):", "",
                  "| voice | wrist speed (cm/s) | Hellinger | jerk / real | pause ratio | loudness–speed r | hips drift (cm) |",
                  "|---|---|---|---|---|---|---|"]
        for clip, row in result.voices:
            lines.append(f"| `{clip}` | " + " | ".join(_fmt(row[k]) for k in (
                "speed", "hellinger", "jerk_ratio", "pause_ratio", "loudness_r", "drift")) + " |")
        lines.append("")
    if plots:
        # links relative to the report's folder (docs/reports/EVALUATION.md, VOICES_STYLE.md, ...)
        lines += ["Plots: " + ", ".join(f"[{p.stem}]({os.path.relpath(Path(p).resolve(), Path(args.out).resolve().parent)})"
                                        for p in plots), ""]
    return lines + [END]


def write_plots(folder: Path, real, results) -> list:
    import warnings

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    own = real["real ZEGGS validation, own speech"]
    for key, title in COLUMNS:
        if key == "drift_worst":
            continue
        fig, ax = plt.subplots(figsize=(10, 4))
        conditions_ = list(results[0].rows) if results else []
        width = 0.8 / max(1, len(results))
        for i, result in enumerate(results):
            values = [result.rows[c][key] for c in conditions_]
            ax.bar(np.arange(len(conditions_)) + i * width, values, width, label=result.label)
        if np.isfinite(own[key]):
            ax.axhline(own[key], color="g", linestyle="--", label="real motion, own speech")
        mismatched = real["real ZEGGS validation, shifted speech"][key]
        if key in ("pause_ratio", "loudness_r") and np.isfinite(mismatched):
            ax.axhline(mismatched, color="r", linestyle=":", label="real motion, unrelated speech")
        ax.set_xticks(np.arange(len(conditions_)) + width * (len(results) - 1) / 2)
        ax.set_xticklabels([c.replace("validation, ", "val: ") for c in conditions_], rotation=30,
                           ha="right", fontsize=8)
        ax.set_title(title + (f" — target {TARGETS[key][1]}" if key in TARGETS else ""), fontsize=10)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, axis="y")
        fig.tight_layout()
        path = folder / f"voices_{key}.png"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    return written


def current_section(report: Path) -> list:
    """The voices section now in the report (lines), or []."""
    text = report.read_text() if report.is_file() else ""
    if BEGIN not in text or END not in text:
        return []
    return (BEGIN + text.split(BEGIN, 1)[1].split(END, 1)[0] + END).split("\n")


def replace_section(report: Path, lines: list) -> None:
    """Put the section into the report, replacing an earlier voices section."""
    text = report.read_text() if report.is_file() else ""
    block = "\n".join(lines)
    if BEGIN in text and END in text:
        before, rest = text.split(BEGIN, 1)
        after = rest.split(END, 1)[1]
        text = before + block + after
    else:
        text = (text.rstrip() + "\n\n" if text else "") + block + "\n"
    report.write_text(text)


def run(args) -> int:
    import torch

    torch.set_num_threads(max(1, getattr(args, "threads", 1)))
    started = time.time()
    real, results, _ = evaluate(args)
    plots = write_plots(Path(args.plots), real, results) if not args.voices_variants else []
    replace_section(Path(args.out), section(args, real, results, plots))
    progress(f"voices: wrote the voices section of {relative(args.out)} in {time.time() - started:.0f} s")
    return 0

