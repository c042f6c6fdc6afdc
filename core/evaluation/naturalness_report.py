"""The `naturalness` section of `python -m core evaluate`: joint limits on real capture and on the
generators' whole-body takes, the classifier two-sample test (core.evaluation.naturalness) and
where the violations come from (core.evaluation.body_checks). Writes NATURALNESS.md beside the
evaluation report (between its markers; text outside them is kept) and its plots in naturalness/."""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import validation as check
from ..errors import GestureError
from ..motion.limits import JOINT_LIMITS, TARGETS
from ..motion.measures import SIDES, VIOLATIONS, measure
from . import body_checks as B
from . import naturalness as N
from .common import command_line, machine_description, progress, relative

BEGIN, END = "<!-- naturalness:begin -->", "<!-- naturalness:end -->"
VOICES, ACTOR = "unseen voices", "the actor's held-out speech"
TOP_FEATURES = 8
NULL_SPLITS = 5   # random halves of the real takes: the test's own null level
# the features issue reports named as giveaways, shown real against generated
NAMED_FEATURES = ("RightHand speed 3-6 Hz share", "LeftHand speed 3-6 Hz share", "Spine2 speed mean",
                  "Spine3 speed p90", "RightArm speed p90", "RightHand speed mean", "RightHand jerk mean",
                  "RightHand z spread", "RightHand x mean", "Hips horizontal speed p90")
# body model variants: (fingers' wrist-following, fingers' own motion, head motion)
BODY_VARIANTS = {"as shipped": (True, True, True), "no wrist-following": (False, True, True),
                 "no own motion": (True, False, True), "relaxed fingers (mean only)": (False, False, True),
                 "relaxed head": (True, True, False)}
FINGER_PARTS = ("knuckles (MCP)", "middle joints (PIP)", "end joints (DIP)", "thumb")


def add_arguments(parser) -> None:
    group = parser.add_argument_group("naturalness section (joint limits, classifier two-sample test)")
    group.add_argument("--naturalness-out", default=None,
                       help="report path (default: NATURALNESS.md beside --out, docs/reports/NATURALNESS.md)")
    group.add_argument("--naturalness-plots", default=None,
                       help="plot folder (default: naturalness/ beside the report)")
    group.add_argument("--naturalness-seeds", type=check.cli_int(1), default=3, help="takes (seeds) per clip (default 3)")
    group.add_argument("--naturalness-quick", action="store_true",
                       help="no diagnosis (the generated takes' limits and the classifier test only)")


def report_paths(args) -> tuple[Path, Path]:
    out = Path(args.naturalness_out) if args.naturalness_out else Path(args.out).parent / "NATURALNESS.md"
    plots = Path(args.naturalness_plots) if args.naturalness_plots else out.parent / "naturalness"
    return out, plots


# ------------------------------------------------------------------------------ data


@dataclass
class RealTake:
    name: str
    motion: object         # at N.FPS
    native_speed: float    # the largest wrist speed at the capture's own rate (m/s)
    group: str


def real_takes(data_root) -> tuple[list, RealTake]:
    """The four zeggs_upper9 takes (the classifier's reference) and the full-body 067 take, at N.FPS."""
    from ..motion.zeggs import load_upper9, read_zeggs_bvh
    from ..training.dataset import group_name

    root = Path(data_root)
    files = sorted((root / "zeggs_upper9").glob("*.npy"))
    bvh = root / "zeggs" / "067_Speech_2_x_1_0.bvh"
    if not files or not bvh.is_file():
        raise GestureError(f"the naturalness section needs {root}/zeggs_upper9/*.npy and {bvh}")
    out = []
    for path in files:
        motion = load_upper9(path)
        out.append(RealTake(path.stem, motion.resample(N.FPS), float(measure(motion).wrist_speed.max()),
                            group_name(path.stem)))
    whole = read_zeggs_bvh(bvh)
    return out, RealTake(bvh.stem, whole.resample(N.FPS), float(measure(whole).wrist_speed.max()), group_name(bvh.stem))


def speech_clips(args) -> dict:
    """{condition: [(name, audio)]}: the unseen voices and the actor's held-out speech (the
    validation tails of the takes the voices section compares with)."""
    from ..training.dataset import load_dataset
    from .voices import REFERENCE_EXCLUDED_GROUPS, load_voices

    data = load_dataset(args.data, fps=N.FPS)
    actor = [(c.name, c.load_audio()) for c in data.val
             if not c.mirrored and c.group not in REFERENCE_EXCLUDED_GROUPS]
    return {VOICES: load_voices(args.voices), ACTOR: actor}


# ------------------------------------------------------------------------------ generation


@dataclass
class VariantRecord:
    """One pipeline variant's 9-joint takes on the unseen voices."""
    counts: B.Counts = field(default_factory=B.Counts)
    windows: list = field(default_factory=list)      # windows_of() of its whole body
    pop_shares: list = field(default_factory=list)   # (len(B.CHAIN),) per pop
    pops_outside: int = 0
    folds: int = 0
    folds_outside: int = 0
    frames_outside: int = 0
    fold_angles: list = field(default_factory=list)  # forearm angle from the reference pose per fold


@dataclass
class SystemRun:
    """What one generator gives."""
    kind: str
    counts: dict = field(default_factory=dict)      # condition -> Counts of the whole body
    windows: dict = field(default_factory=dict)     # condition -> [windows_of()]
    measures: list = field(default_factory=list)    # whole-body BodyMeasures on the unseen voices
    variants: dict = field(default_factory=dict)    # pipeline variant -> VariantRecord
    body: dict = field(default_factory=dict)        # body model variant -> [BodyMeasures]
    wrist_deviation: list = field(default_factory=list)   # (T, 2) per take
    finger_deviation: list = field(default_factory=list)  # (T, 40) per take
    seconds: float = 0.0


def _record_variant(record: VariantRecord, generator, motion, span):
    """Counts, pop shares and out-of-range channels of one variant's 9-joint take."""
    measures = measure(motion)
    record.counts.add(measures)
    outside = B.outside_real(generator, motion, span)
    pops = B.pops(measures)
    record.pop_shares += [B.pop_shares(motion, t, side) for t, side in pops]
    record.pops_outside += int(sum(outside[t] for t, _ in pops))
    folds = np.flatnonzero(measures.elbow_flexion.max(axis=1) > TARGETS.elbow_flexion)
    record.folds += len(folds)
    record.folds_outside += int(outside[folds].sum())
    record.frames_outside += int(outside.sum())
    for side in SIDES:
        folded = folds[measures.elbow_flexion[folds].argmax(axis=1) == SIDES.index(side)]
        if len(folded):
            record.fold_angles += list(B.relative_angles(generator, motion, f"{side}ForeArm")[folded])


def run_system(kind, path, clips, seeds, quick, span, threads) -> SystemRun:
    """Every take of one generator: whole-body counts and windows on both conditions and, unless
    quick, the pipeline and body model variants on the unseen voices."""
    from ..models.generator import load_generator
    from ..pipeline.generate import body_model, whole_body

    generator = load_generator(kind, path)
    run = SystemRun(kind)
    variants = {B.FULL: B.VARIANTS[B.FULL]} if quick else {
        label: steps for label, steps in B.VARIANTS.items() if not label.startswith("no gesture gain") or B.has_gain(generator)}
    model = body_model()
    bodies = {} if quick else {label: B.body_model_variant(model, *steps) for label, steps in BODY_VARIANTS.items()}
    started = time.time()
    for condition, items in clips.items():
        counts = run.counts.setdefault(condition, B.Counts())
        progress(f"naturalness: {kind}: {condition} ({len(items)} clips x {seeds} seeds)")
        for k, (name, audio) in enumerate(items):
            for s in range(seeds):
                seed = s + 1000 * k
                wanted = variants if condition == VOICES else {B.FULL: B.VARIANTS[B.FULL]}
                takes = B.staged_takes(generator, audio, seed, wanted, threads=threads)
                body = whole_body(takes[B.FULL], seed, audio16k=audio)
                measures = measure(body)
                counts.add(measures)
                run.windows.setdefault(condition, []).append(N.windows_of(body, f"{condition}:{name}"))
                if condition != VOICES:
                    continue
                run.measures.append(measures)
                for label, motion in takes.items():
                    record = run.variants.setdefault(label, VariantRecord())
                    _record_variant(record, generator, motion, span)
                    record.windows.append(N.windows_of(
                        body if label == B.FULL else whole_body(motion, seed, audio16k=audio, joints=N.JOINTS),
                        f"{label}:{name}"))
                if quick:
                    continue
                run.wrist_deviation.append(B.wrist_deviation(model, takes[B.FULL]))
                run.finger_deviation.append(B.finger_deviation_angles(model, takes[B.FULL], seed))
                for label, variant in bodies.items():
                    run.body.setdefault(label, []).append(measure(variant.whole_body(takes[B.FULL], audio, seed=seed)))
    run.seconds = time.time() - started
    return run


# ------------------------------------------------------------------------------ tests


@dataclass
class TestRow:
    label: str
    sizes: tuple
    auc: dict
    spread: dict = field(default_factory=dict)   # model -> (lowest, highest) over repeated splits


def two_sample(label, a: N.WindowSet, b: N.WindowSet) -> TestRow:
    return TestRow(label, (len(a), len(b)), {m: N.classifier_auc(a, b, m) for m in N.MODELS})


def reference_windows(reference) -> N.WindowSet:
    return N.WindowSet.of(N.windows_of(t.motion, t.group) for t in reference)


def real_floors(reference: list, extra: RealTake) -> list:
    """Real against real: the actor's two sessions (each with its mirror), random halves of the
    same four takes (the test's own null level), the full-body take against the four, and the
    four through the generators' path (their 9 joints on rigid links, as a generator outputs
    them, then the body model): the level a generator that moved exactly like them would reach."""
    from ..pipeline.generate import body_model

    sessions = sorted({t.group for t in reference})
    first, second = (N.WindowSet.of(N.windows_of(t.motion, t.group) for t in reference if t.group == session)
                     for session in sessions[:2])
    rows = [two_sample(f"real against real: session {sessions[0]} against {sessions[1]} (each with its mirror)",
                       first, second)]
    pooled = reference_windows(reference)
    groups = sorted(set(pooled.groups))
    halves = []
    for split in range(NULL_SPLITS):
        half = set(np.random.default_rng(split).permutation(groups)[: len(groups) // 2])
        chosen = np.array([g in half for g in pooled.groups])
        halves.append(two_sample("", N.WindowSet(pooled.features[chosen], pooled.groups[chosen]),
                                 N.WindowSet(pooled.features[~chosen], pooled.groups[~chosen])))
    rows.append(TestRow(f"real against real: random halves of the four takes by 20 s group (mean of {NULL_SPLITS} "
                        "splits, lowest–highest)", halves[0].sizes,
                        {m: float(np.mean([h.auc[m] for h in halves])) for m in N.MODELS},
                        {m: (min(h.auc[m] for h in halves), max(h.auc[m] for h in halves)) for m in N.MODELS}))
    rows.append(two_sample(f"real {extra.group} (the full-body take, Speech style) against the four takes",
                           pooled, N.WindowSet.of([N.windows_of(extra.motion, extra.group)])))
    model = body_model()
    through = [model.whole_body(t.motion.rigid(), None, seed=0) for t in reference]
    rows.append(two_sample("the four takes' 9 joints on rigid links (what a generator outputs) through the body "
                           "model, against the four takes", pooled,
                           N.WindowSet.of(N.windows_of(m, t.group) for m, t in zip(through, reference))))
    return rows


# ------------------------------------------------------------------------------ report


def _f(value, digits=1):
    return "–" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def _limits_table() -> list:
    lines = ["| joint | movement | range (degrees, + / −) | source |", "|---|---|---|---|"]
    for joint, moves in JOINT_LIMITS.items():
        for move, r in moves.items():
            lines.append(f"| {joint} | {move} | {r.positive:g} / {r.negative:g} | {r.source} |")
    return lines


def _real_table(reference, extra) -> list:
    lines = ["| take | frames (20 fps) | elbow max (deg) | wrist speed max, 20 fps / capture rate (m/s) | "
             "nearest wrist or fingertip to the head (cm) | nearest wrist / forearm to the chest axis (cm) | "
             "finger joint p99 / max (deg) | frames over: " + " / ".join(VIOLATIONS) + " |",
             "|---|---|---|---|---|---|---|---|"]
    for take in reference + [extra]:
        m = measure(take.motion)
        counts = B.Counts().add(m)
        head = f"{m.hand_head().min() * 100:.1f}" + (" (head estimated)" if m.estimated_head else "")
        fingers = ("–" if m.finger_bend is None else
                   f"{np.percentile(np.nanmax(m.finger_bend, axis=(1, 2, 3)), 99):.0f} / {np.nanmax(m.finger_bend):.0f}")
        lines.append(f"| `{take.name}` | {m.num_frames} | {m.elbow_flexion.max():.1f} | "
                     f"{m.wrist_speed.max():.2f} / {take.native_speed:.2f} | {head} | "
                     f"{m.wrist_chest.min() * 100:.1f} / {m.forearm_chest.min() * 100:.1f} | {fingers} | "
                     + " / ".join(str(counts.broken[k]) for k in VIOLATIONS) + " |")
    return lines


# (label, range of JOINT_LIMITS or None, how to read it from a list of BodyMeasures)
ANGLES = (
    ("elbow flexion", ("elbow", "flexion"), lambda ms: [m.elbow_flexion for m in ms]),
    ("wrist flexion (+) / extension (−)", ("wrist", "flexion/extension"), lambda ms: [m.wrist_flexion for m in ms]),
    ("wrist radial (+) / ulnar (−) deviation", ("wrist", "radial/ulnar deviation"),
     lambda ms: [m.wrist_deviation for m in ms]),
    ("wrist bend, any direction", ("wrist", "bend (any direction)"), lambda ms: [m.wrist_bend for m in ms]),
    ("shoulder flexion (+) / extension (−)", ("shoulder", "flexion/extension"),
     lambda ms: [m.shoulder_flexion for m in ms]),
    ("shoulder abduction", ("shoulder", "abduction"), lambda ms: [m.shoulder_abduction for m in ms]),
    ("neck flexion (+) / extension (−)", ("neck", "flexion/extension"),
     lambda ms: [m.neck["flexion"] for m in ms if m.neck]),
    ("neck lateral flexion", ("neck", "lateral flexion"), lambda ms: [m.neck["lateral"] for m in ms if m.neck]),
    ("neck rotation", ("neck", "rotation"), lambda ms: [m.neck["rotation"] for m in ms if m.neck]),
    ("finger MCP flexion", ("finger MCP", "flexion/extension"),
     lambda ms: [m.finger_flexion[:, :, 1:, 0] for m in ms if m.finger_flexion is not None]),
    ("finger MCP spread (+ toward the thumb)", ("finger MCP", "spread (abduction/adduction)"),
     lambda ms: [m.finger_spread[:, :, 1:, 0] for m in ms if m.finger_spread is not None]),
    ("finger PIP flexion", ("finger PIP", "flexion/extension"),
     lambda ms: [m.finger_flexion[:, :, 1:, 1] for m in ms if m.finger_flexion is not None]),
    ("finger DIP flexion", ("finger DIP", "flexion/extension"),
     lambda ms: [m.finger_flexion[:, :, 1:, 2] for m in ms if m.finger_flexion is not None]),
)


def _angle_table(sources) -> list:
    """Each measured angle's p0.5 / p99.5 [min / max] per source, beside its anatomical range."""
    lines = ["| angle | anatomical range | " + " | ".join(label for label, _ in sources) + " |",
             "|---|---|" + "---|" * len(sources)]
    for label, (joint, move), read in ANGLES:
        r = JOINT_LIMITS[joint][move]
        cells = []
        for _, measures in sources:
            values = read(measures)
            if not values:
                cells.append("–")
                continue
            v = np.concatenate([np.ravel(x) for x in values])
            v = v[np.isfinite(v)]
            cells.append(f"{np.percentile(v, 0.5):.0f} / {np.percentile(v, 99.5):.0f} [{v.min():.0f} / {v.max():.0f}]")
        low = f"−{r.negative:g}" if r.negative else "0"
        lines.append(f"| {label} | {low} … {r.positive:g} | " + " | ".join(cells) + " |")
    return lines


def _counts_row(label, counts: B.Counts) -> str:
    p = counts.peaks
    cells = [str(counts.broken[k]) for k in VIOLATIONS]
    cells.append(f"{counts.broken['any']} ({counts.takes_broken['any']}/{counts.takes})")
    cells += [_f(p.get("elbow")), _f(p.get("wrist")), _f(p.get("finger")), _f(p.get("speed"), 2),
              _f(p.get("head", np.nan) * 100), _f(p.get("chest", np.nan) * 100)]
    return f"| {label} | {counts.frames} | " + " | ".join(cells) + " |"


def _violation_header() -> list:
    peaks = ["elbow max", "wrist bend max", "finger max", "wrist speed max (m/s)", "head min (cm)", "chest min (cm)"]
    head = "| takes | frames | " + " | ".join(VIOLATIONS) + " | any (takes) | " + " | ".join(peaks) + " |"
    return [head, "|" + "---|" * (len(VIOLATIONS) + len(peaks) + 3)]


def _giveaways(real: N.WindowSet, generated: N.WindowSet) -> list:
    aucs = N.feature_aucs(real, generated)
    names = N.feature_names()
    return [(names[i], float(aucs[i]), float(np.median(real.features[:, i])), float(np.median(generated.features[:, i])))
            for i in np.argsort(-aucs)[:TOP_FEATURES]]


def write_plots(folder: Path, real: N.WindowSet, runs: list, reference_measures: list) -> dict:
    """{name: path}: per generator the distributions of its giveaway features; elbow flexion and
    wrist speed per frame."""
    import warnings

    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        progress("matplotlib is not installed: no plots")
        return {}
    from ..atomic import atomic_path

    folder.mkdir(parents=True, exist_ok=True)
    names = N.feature_names()
    written = {}

    def save(fig, name):
        fig.tight_layout()
        path = folder / f"{name}.png"
        with warnings.catch_warnings():   # matplotlib with a newer pyparsing: deprecation noise only
            warnings.simplefilter("ignore", DeprecationWarning)
            with atomic_path(path) as temporary:
                fig.savefig(temporary, dpi=90, format="png")
        plt.close(fig)
        written[name] = path

    for run in runs:
        generated = N.WindowSet.of(run.windows[VOICES])
        fig, axes = plt.subplots(2, TOP_FEATURES // 2, figsize=(16, 6.5))
        for ax, (name, auc, _, _) in zip(axes.ravel(), _giveaways(real, generated)):
            i = names.index(name)
            both = np.concatenate([real.features[:, i], generated.features[:, i]])
            bins = np.linspace(*np.percentile(both, [0.5, 99.5]), 30)
            ax.hist(real.features[:, i], bins, density=True, alpha=0.55, label="real capture")
            ax.hist(generated.features[:, i], bins, density=True, alpha=0.55, label=f"{run.kind}, unseen voices")
            ax.set_title(f"{name}\nAUC {auc:.2f}", fontsize=9)
            ax.tick_params(labelsize=7)
        axes.ravel()[0].legend(fontsize=7)
        fig.suptitle(f"{run.kind}: the features that give it away (2 s windows)", fontsize=11)
        save(fig, f"giveaways_{run.kind}")
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4))
    sources = [("real capture (4 takes)", reference_measures)] + [(f"{r.kind}, unseen voices", r.measures) for r in runs]
    for label, measures in sources:
        left.hist(np.concatenate([m.elbow_flexion.ravel() for m in measures]), np.linspace(0, 180, 61),
                  density=True, histtype="step", label=label)
        right.hist(np.concatenate([m.wrist_speed.ravel() for m in measures]), np.linspace(0, 6, 61),
                   density=True, histtype="step", label=label)
    left.axvline(TARGETS.elbow_flexion, color="k", linestyle="--", label="target")
    right.axvline(TARGETS.wrist_speed, color="k", linestyle="--")
    left.set_xlabel("elbow flexion per frame (deg)")
    right.set_xlabel("wrist speed per frame (m/s)")
    right.set_yscale("log")
    left.legend(fontsize=7)
    save(fig, "elbow_and_wrist_speed")
    return written


@dataclass
class Results:
    clips: dict
    reference: list
    extra: RealTake
    floors: list
    rows: list
    runs: list
    plots: dict
    real_bodies: dict      # label -> [BodyMeasures] of the body model on real wrists (and the capture)
    real_deviations: list  # (label, wrist deviation angles)


def section(args, res: Results, seconds: float) -> list:
    out, _ = report_paths(args)

    def link(name):
        return f"[{name}]({os.path.relpath(Path(res.plots[name]).resolve(), out.resolve().parent)})" \
            if name in res.plots else name

    lines = [BEGIN, "# Naturalness: joint limits and a classifier two-sample test", "",
             f"Command: `{command_line('evaluate', args)}`  ",
             f"Machine: {machine_description()}. Written {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} "
             f"in {seconds / 60:.1f} min.", "",
             f"Speech: {len(res.clips[VOICES])} recordings of unseen speakers (`{relative(args.voices)}`) and "
             f"{len(res.clips[ACTOR])} clips of {ACTOR} (the validation tails the voices section uses), "
             f"{args.naturalness_seeds} seeds each (seed = k + 1000 × clip index), each generator's default setting, "
             "whole body (`core.pipeline.generate.whole_body`, what `python -m core generate` writes before it "
             "plants the legs), 20 fps.", "",
             "## Joint limits", "",
             "`core/motion/limits.py` (sources in its docstring: AAOS average ranges as tabulated in Norkin & White, "
             "*Measurement of Joint Motion: A Guide to Goniometry*, Appendix A; Kapandji, *The Physiology of the "
             "Joints*). Neutral = arm hanging, elbow straight, hand in line with the forearm, fingers straight, "
             "head upright.", ""]
    lines += _limits_table()
    lines += ["", f"Targets of every generated frame (`core.motion.limits.TARGETS`): elbow flexion ≤ {TARGETS.elbow_flexion:g}°, "
              f"the wrist's bend (the hand's long axis off the forearm's line, any direction) ≤ {TARGETS.wrist_bend:g}°, "
              f"every finger joint's bend ≤ {TARGETS.finger_bend:g}°, wrist speed ≤ {TARGETS.wrist_speed:g} m/s, "
              f"wrists and fingertips ≥ {TARGETS.head_clearance * 100:g} cm from the middle of the head, wrists and "
              f"forearms ≥ {TARGETS.chest_clearance * 100:g} cm from the chest's axis (hips to the neck's base). "
              "Measures: `core/motion/measures.py` (geometric angles; a finger joint's bend is its bone's swing "
              "from the rest direction in the parent bone's frame; the middle of the head is halfway between "
              "Head and HeadEnd; a skeleton without a head gets it from the chest's pose).", "",
              "## The measures on real capture", "",
              "Every take at 20 fps (the generators' rate; Catmull-Rom resampling, as for training). The four "
              "`zeggs_upper9` takes (Neutral style, 9 joints: the head is estimated, no fingers) are the classifier's "
              "reference; `067_Speech_2` is the one full-body take (Speech style, the body model's fitting data, read "
              "with the arm-channel inverse).", ""]
    lines += _real_table(res.reference, res.extra)
    sources = [("real 067 (full body)", [measure(res.extra.motion)]),
               ("real, four takes (9 joints)", [measure(t.motion) for t in res.reference])]
    sources += [(f"{r.kind}, unseen voices", r.measures) for r in res.runs]
    lines += ["", "Every measured angle, p0.5 / p99.5 [min / max] in degrees, against its anatomical range (zero is "
              "the skeleton's rest pose, which stands upright with straight fingers):", ""]
    lines += _angle_table(sources)
    lines += ["", "## Violations of the generated whole body", "",
              "Frames breaking each target (a frame counts once per criterion); in brackets, takes with any "
              "broken frame.", ""]
    lines += _violation_header()
    for run in res.runs:
        for condition, counts in run.counts.items():
            lines.append(_counts_row(f"{run.kind}, {condition}", counts))
    lines += ["", f"Plot: {link('elbow_and_wrist_speed')} (per-frame elbow flexion and wrist speed, real against "
              "the unseen voices).", ""]
    lines += _classifier_section(res, link)
    if not args.naturalness_quick and res.runs:
        lines += _diagnosis(res)
    return lines + ["", END]


def _classifier_section(res: Results, link) -> list:
    real = reference_windows(res.reference)
    names = N.feature_names()
    lines = ["## Classifier two-sample test", "",
             f"{N.WINDOW_S:g} s windows at {N.FPS:g} fps, {len(names)} features per window "
             "(`core/evaluation/naturalness.py`: mean and spread of the position, speed mean/spread/90th percentile, "
             "acceleration and jerk mean/90th percentile of Spine2, Spine3, both shoulders, elbows and wrists in the "
             "hips' frame; the hips' height, horizontal speed and turning speed; each wrist speed's spectral shares "
             f"in {', '.join(f'{a:g}-{b:g}' for a, b in N.BANDS)} Hz). Real: the four `zeggs_upper9` takes "
             f"({len(real)} windows). Classifiers: gradient-boosted trees (`HistGradientBoostingClassifier`, 150 "
             "iterations, 15 leaves) and logistic regression (standardised, C = 1); "
             f"{N.FOLDS}-fold `StratifiedGroupKFold` over {N.GROUP_S:g} s groups (all seeds of a clip, and a take with "
             "its mirror, in one group); AUC of the out-of-fold scores (0.5 = indistinguishable).", "",
             "| test | windows (a / b) | AUC trees | AUC logistic |", "|---|---|---|---|"]
    for row in res.floors + res.rows:
        cells = [f"{row.auc[m]:.3f}" + (" ({:.2f}–{:.2f})".format(*row.spread[m]) if m in row.spread else "")
                 for m in N.MODELS]
        lines.append(f"| {row.label} | {row.sizes[0]} / {row.sizes[1]} | " + " | ".join(cells) + " |")
    for run in res.runs:
        generated = N.WindowSet.of(run.windows[VOICES])
        lines += ["", f"### What gives {run.kind} away (unseen voices)", "",
                  "Each feature's own AUC (direction-free) and its median in real and generated windows; "
                  f"distributions: {link('giveaways_' + run.kind)}.", "",
                  "| feature | AUC alone | real median | generated median | generated / real |", "|---|---|---|---|---|"]
        for name, auc, r, g in _giveaways(real, generated):
            lines.append(f"| {name} | {auc:.3f} | {r:.4g} | {g:.4g} | " + (f"{g / r:.2f}" if r else "–") + " |")
    if res.runs:
        lines += ["", "Features the issue named, medians on the unseen voices (each feature's AUC alone in brackets):",
                  "", "| feature | real | " + " | ".join(r.kind for r in res.runs) + " |",
                  "|---|---|" + "---|" * len(res.runs)]
        sets = {r.kind: N.WindowSet.of(r.windows[VOICES]) for r in res.runs}
        aucs = {kind: N.feature_aucs(real, s) for kind, s in sets.items()}
        for name in NAMED_FEATURES:
            i = names.index(name)
            cells = [f"{np.median(sets[r.kind].features[:, i]):.4g} ({aucs[r.kind][i]:.2f})" for r in res.runs]
            lines.append(f"| {name} | {np.median(real.features[:, i]):.4g} | " + " | ".join(cells) + " |")
    return lines


def _finger_row(label, measures) -> str:
    s = B.finger_summary(measures)
    cells = [" / ".join(f"{v:.0f}" for v in s[k]) for k in FINGER_PARTS]
    return (f"| {label} | " + " | ".join(cells) + f" | {s['frames over']} of {s['frames']} | "
            f"{s['frames over backwards']} |")


def _diagnosis(res: Results) -> list:
    real = reference_windows(res.reference)
    lines = ["", "## Where the violations come from (measured)", "",
             "### Pipeline stages switched off", "",
             "Unseen voices, the same samplings (`core.evaluation.body_checks.staged_takes`: one sampling per clip and "
             "seed, finished by the pipeline's own steps with some switched off; the full variant is `generate()`'s "
             "take bit for bit). Counts on the generators' 9 joints (hand in head: the wrists, the head estimated from the chest); AUCs on "
             "the whole body of each variant against the real takes.", "",
             "| generator | variant | frames | elbow | wrist | wrist speed | hand in head | arm in chest | elbow max | "
             "wrist bend max | wrist speed max (m/s) | AUC trees | AUC logistic |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for run in res.runs:
        for label, rec in run.variants.items():
            auc = {m: N.classifier_auc(real, N.WindowSet.of(rec.windows), m) for m in N.MODELS}
            c = rec.counts
            lines.append(f"| {run.kind} | {label} | {c.frames} | {c.broken['elbow']} | {c.broken['wrist']} | "
                         f"{c.broken['wrist speed']} | {c.broken['hand in head']} | {c.broken['arm in chest']} | "
                         f"{_f(c.peaks['elbow'])} | {_f(c.peaks['wrist'])} | {_f(c.peaks['speed'], 2)} | "
                         f"{auc['trees']:.3f} | {auc['logistic']:.3f} |")
    lines += ["", "### Wrist pops: which joint moves the wrist", "",
              f"Frames with a wrist over {TARGETS.wrist_speed:g} m/s: the wrist's displacement from the frame before, "
              "split along the chain (the root's translation, then each joint's rotation change, top down; the shares "
              "sum to 1; mean over the pops). Out of range: frames where an arm channel of the normalised pose lies "
              "outside the range all real takes span (the four, and 067 with its mirror: the training data) in the "
              "model's own encoding.", "",
              "| generator | variant | pops | " + " | ".join(B.CHAIN) + " | pops out of range | frames out of range |",
              "|---|---|---|" + "---|" * (len(B.CHAIN) + 2)]
    for run in res.runs:
        for label, rec in run.variants.items():
            cells = ([f"{v:.2f}" for v in np.mean(rec.pop_shares, axis=0)] if rec.pop_shares
                     else ["–"] * len(B.CHAIN))
            lines.append(f"| {run.kind} | {label} | {len(rec.pop_shares)} | " + " | ".join(cells) +
                         f" | {rec.pops_outside} | {rec.frames_outside} of {rec.counts.frames} |")
    lines += ["", "### Elbow folds: the model's channels", "",
              f"Frames with an elbow over {TARGETS.elbow_flexion:g}°: how many have an arm channel outside the real "
              "range, and how far the folded forearm's rotation lies from the encoding's reference pose (the angle "
              "of the exp-map the model samples, which would wrap at 180°).", "",
              "| generator | variant | folds | out of range | forearm angle from the reference pose, median / max (deg) |",
              "|---|---|---|---|---|"]
    for run in res.runs:
        for label, rec in run.variants.items():
            angles = rec.fold_angles
            lines.append(f"| {run.kind} | {label} | {rec.folds} | {rec.folds_outside} | "
                         + (f"{np.median(angles):.0f} / {np.max(angles):.0f}" if angles else "–") + " |")
    lines += ["", "### Fingers and head: the body model's parts", "",
              "Finger joint bends (p50 / p99 / max, degrees) and frames over the target, of the whole body on the "
              "unseen voices' takes (full pipeline) with parts of the body model (`core.rig.body`) switched off "
              "(`core.evaluation.body_checks.body_model_variant`): *wrist-following* is the fingers' linear map from the "
              "wrist's deviation from its mean, *own motion* their smooth Gaussian noise along the fitted principal "
              "axes; what stays is the relaxed mean.", "",
              "| generator | body model | " + " | ".join(FINGER_PARTS) + f" | frames over {TARGETS.finger_bend:g}° | "
              "of them with a finger bent backwards past it |", "|---|---|---|---|---|---|---|---|"]
    for run in res.runs:
        for label, measures in run.body.items():
            if label != "relaxed head":
                lines.append(_finger_row(f"{run.kind} | {label}", measures))
    lines += ["", "Real wrists through the same body model (seed 0), and the real capture's own fingers:", "",
              "| source | " + " | ".join(FINGER_PARTS) + " | frames over | bent backwards |", "|---|---|---|---|---|---|---|"]
    for label, measures in res.real_bodies.items():
        lines.append(_finger_row(label, measures))
    lines += ["", "The exp-maps that wrap: the wrist's deviation from the body model's mean wrist (the input of the "
              "fingers' wrist-following; its exp-map lies in [0, 180°] and its axis turns round as it passes 180°), "
              "and each finger joint's drawn deviation from its relaxed mean (past 180° the joint turns the other way "
              "round). p50 / p99 / max in degrees, and the share of frames past the mark:", "",
              "| source | wrist deviation | wrist over 150° | finger deviation | finger over 180° |", "|---|---|---|---|---|"]
    rows = [(label, values, None) for label, values in res.real_deviations]
    rows += [(f"{r.kind}, unseen voices", np.concatenate(r.wrist_deviation).ravel(),
              np.concatenate(r.finger_deviation).ravel()) for r in res.runs if r.wrist_deviation]
    for label, wrist, finger in rows:
        cells = [f"{np.median(wrist):.0f} / {np.percentile(wrist, 99):.0f} / {wrist.max():.0f}",
                 f"{(wrist > 150).mean() * 100:.2f} %"]
        cells += (["–", "–"] if finger is None else
                  [f"{np.median(finger):.0f} / {np.percentile(finger, 99):.0f} / {finger.max():.0f}",
                   f"{(finger > 180).mean() * 100:.3f} %"])
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines += ["", "Hands in the head with the head's motion switched off (the body model's relaxed head), whole "
              "body, unseen voices:", "", "| generator | head as shipped | relaxed head | nearest hand to the head, "
              "shipped / relaxed (cm) |", "|---|---|---|---|"]
    for run in res.runs:
        shipped, relaxed = (B.Counts(), B.Counts())
        for m in run.body.get("as shipped", []):
            shipped.add(m)
        for m in run.body.get("relaxed head", []):
            relaxed.add(m)
        lines.append(f"| {run.kind} | {shipped.broken['hand in head']} | {relaxed.broken['hand in head']} | "
                     f"{_f(shipped.peaks.get('head', np.nan) * 100)} / {_f(relaxed.peaks.get('head', np.nan) * 100)} |")
    return lines


def _body_model_on_real(reference, extra) -> tuple[dict, list]:
    """The body model's fingers on real wrists ({label: [BodyMeasures]}) and the real wrists'
    deviations from its mean wrist."""
    from ..motion.zeggs import zeggs_bvh_to_upper9
    from ..pipeline.generate import body_model

    model = body_model()
    upper = zeggs_bvh_to_upper9(extra.motion)
    bodies = {"real 067 capture": [measure(extra.motion)],
              "body model on the real 067 upper body": [measure(model.whole_body(upper, None, seed=0))],
              "body model on the four real takes": [measure(model.whole_body(t.motion, None, seed=0)) for t in reference]}
    deviations = [("real 067", B.wrist_deviation(model, upper).ravel()),
                  ("real, four takes", np.concatenate([B.wrist_deviation(model, t.motion).ravel() for t in reference]))]
    return bodies, deviations


def current_outside(report: Path) -> tuple[str, str]:
    """The report's text before BEGIN and after END (kept when the section is rewritten); a
    report without the markers keeps its text before the section."""
    text = report.read_text() if report.is_file() else ""
    if BEGIN in text and END in text:
        before, rest = text.split(BEGIN, 1)
        return before, rest.split(END, 1)[1]
    return (text.rstrip() + "\n\n" if text.strip() else ""), "\n"


def run(args) -> int:
    from ..atomic import write_text
    from ..models.generator import DEFAULT_CHECKPOINTS, load_generator

    out, plots_folder = report_paths(args)
    check.output_file(out, "--naturalness-out", create_folder=True)
    started = time.time()
    progress("naturalness: real capture")
    reference, extra = real_takes(args.data)
    clips = speech_clips(args)
    threads = max(1, getattr(args, "threads", 1) or 1)
    import torch

    torch.set_num_threads(threads)
    # every real take the generators trained on, as the dataset has them (the 067 take mirrored too)
    from ..motion.zeggs import zeggs_bvh_to_upper9

    upper = zeggs_bvh_to_upper9(extra.motion)
    trained = [t.motion for t in reference] + [upper, upper.mirrored(keep_skeleton=True)]
    runs = []
    for kind in getattr(args, "generators", ["diffusion", "flow"]):
        path = getattr(args, kind, None) or str(DEFAULT_CHECKPOINTS[kind])
        span = B.channel_range(load_generator(kind, path), trained)
        runs.append(run_system(kind, path, clips, args.naturalness_seeds, args.naturalness_quick, span, threads))
        progress(f"naturalness: {kind} generated and measured in {runs[-1].seconds:.0f} s")
    progress("naturalness: classifiers")
    real = reference_windows(reference)
    rows = [two_sample(f"{r.kind}, {condition}, against real", real, N.WindowSet.of(r.windows[condition]))
            for r in runs for condition in (VOICES, ACTOR)]
    bodies, deviations = _body_model_on_real(reference, extra)
    res = Results(clips, reference, extra, real_floors(reference, extra), rows, runs,
                  write_plots(plots_folder, real, runs, [measure(t.motion) for t in reference]), bodies, deviations)
    lines = section(args, res, time.time() - started)
    before, after = current_outside(out)
    write_text(out, before + "\n".join(lines) + after)
    progress(f"naturalness: wrote {relative(out)} in {time.time() - started:.0f} s")
    return 0
