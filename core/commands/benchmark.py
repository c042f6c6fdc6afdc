"""`python -m core benchmark`: time each stage of generation on this machine -> docs/reports/BENCHMARK.md.

Stages: load (checkpoint -> generator), features (speech features), sampling (the network),
conversion (output smoothing + pose vectors -> Motion), write (BVH). For each: seconds, network evaluations, ms per
evaluation and the peak resident memory of the process during the stage (sampled from
/proc/self/statm every 2 ms). Diffusion runs the fast sampler and the paper's DDPM-500; the flow
generator is timed too when its checkpoint exists (as one generate() call: its stages are internal).
"""
import datetime
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from .. import validation as check
from ..atomic import write_text
from ..speech.audio import SAMPLE_RATE
from ..errors import GestureError
from ..evaluation.common import machine_description
from ..paths import DEFAULT_DATA, REPO
from ..pipeline import shaping
from ..pipeline.generate import generate
from ..pipeline.rhythm import rhythm_map



THREADS_SECTION = "## Threads"


def add_arguments(parser):
    parser.add_argument("--audio", default=None,
                        help="speech file to cut the clips from (default: the ZEGGS 067 WAV in ../shared/data, "
                             "else assets/; repeated when shorter)")
    parser.add_argument("--seconds", type=check.cli_float(0.0, 3 * 3600.0, minimum_inclusive=False), nargs="+", default=[20.0, 60.0])
    parser.add_argument("--steps", type=check.cli_int(1, 500), nargs="+", default=None,
                        help="fast-sampler step counts (default: the checkpoint's default)")
    parser.add_argument("--no-ddpm", action="store_true", help="skip the 500-step DDPM reference")
    parser.add_argument("--generators", nargs="+", default=["diffusion", "flow"], choices=["diffusion", "flow"])
    parser.add_argument("--threads", type=check.cli_int(1, 1024), default=None, help="torch threads (default: torch's)")
    parser.add_argument("--repeats", type=check.cli_int(1), default=1, help="best of N for the fast runs")
    parser.add_argument("--out", default=None,
                        help="report path (default docs/reports/BENCHMARK.md, or docs/reports/DIFFUSION_STEPS.md with --quality)")
    parser.add_argument("--quality", action="store_true",
                        help="instead of timing: diffusion quality against sampler steps on the validation "
                             "clips of --data (raw-pose FGD, jerk and speed ratios, beat alignment)")
    parser.add_argument("--data", default=str(DEFAULT_DATA))
    parser.add_argument("--checkpoint", default=None, help="diffusion checkpoint for --quality")
    parser.add_argument("--seeds", type=check.cli_int(1), default=3, help="takes per clip for --quality")
    parser.add_argument("--process", action="store_true",
                        help="instead: whole `python -m core generate` processes on unseen speech (--voices), best "
                             "of --repeats with the load average, and one run's stages (core.commands.stages) "
                             "-> docs/reports/BENCHMARK_PROCESS.md and its picture")
    parser.add_argument("--voices", default=str(DEFAULT_DATA / "voices"),
                        help="folder of unseen speech for --process, joined in name order and cut to --seconds")


class PeakMemory:
    """Peak resident set size (MiB) of this process while the block runs."""

    def __init__(self):
        self.page = os.sysconf("SC_PAGE_SIZE")
        self.peak = 0

    def _rss(self):
        with open("/proc/self/statm") as handle:
            return int(handle.read().split()[1]) * self.page

    def _poll(self):
        while not self._stop.is_set():
            self.peak = max(self.peak, self._rss())
            time.sleep(0.002)

    def __enter__(self):
        self.peak = self._rss()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, self._rss())
        self.mib = self.peak / 2 ** 20


def timed(function):
    with PeakMemory() as memory:
        start = time.perf_counter()
        result = function()
        seconds = time.perf_counter() - start
    return result, seconds, memory.mib


def speech_clip(path, seconds):
    from ..speech.audio import load_audio

    audio = load_audio(path)
    needed = int(round(seconds * SAMPLE_RATE))
    if len(audio) < needed:
        audio = np.tile(audio, int(np.ceil(needed / len(audio))))
    return audio[:needed]


def default_audio():
    candidates = [DEFAULT_DATA / "zeggs" / "067_Speech_2_x_1_0.wav"]
    candidates += sorted((REPO / "assets").glob("**/*.wav"))
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise GestureError("no speech file found for the benchmark; pass --audio SPEECH.wav")


def diffusion_rows(generator, audio, seconds, sampler, steps, repeats):
    from ..motion.bvh import write_bvh
    import torch

    from ..speech.features import compute_features
    from ..models.representation import settle_root

    rows = []
    # best of `repeats`, as the sampling: the first call also loads the VAD's weights
    features, t_features, m_features = min((timed(lambda: generator.speech_features(audio)) for _ in range(repeats)),
                                           key=lambda run: run[1])
    stages = {}  # a second, instrumented run: the cost of each feature stage
    compute_features(audio, generator.fps, generator.feature_config, timings=stages)
    best = None
    for _ in range(repeats):
        stats = {}
        with torch.inference_mode():
            poses, t_sampling, m_sampling = timed(lambda: _sample(generator, features, sampler, steps, stats))
        if best is None or t_sampling < best[1]:
            best = (poses, t_sampling, m_sampling, dict(stats))
    poses, t_sampling, m_sampling, stats = best
    frames = poses.shape[-2]
    speech_rhythm, t_rhythm, m_rhythm = timed(lambda: rhythm_map(generator, audio, frames, features=features))
    motion, t_convert, m_convert = timed(lambda: settle_root(generator.decode(shaping.with_rhythm(
        shaping.smooth(poses, generator.smoothing_frames), speech_rhythm, generator.fps)[0])))
    with tempfile.TemporaryDirectory() as folder:
        _, t_write, m_write = timed(lambda: write_bvh(Path(folder) / "take.bvh", motion))
    label = f"{sampler} {stats['evaluations']} steps"
    if generator.default_speech_adherence != 1.0:
        label += f", speech adherence {generator.default_speech_adherence:g} (2 network passes per step)"
    evals = stats["evaluations"]
    rows.append((seconds, label, "features", t_features, "", "", m_features))
    rows += [(seconds, label, f"&nbsp;&nbsp;features: {stage}", t, "", "", m_features) for stage, t in stages.items()]
    rows.append((seconds, label, "sampling", t_sampling, evals, 1000 * t_sampling / evals, m_sampling))
    rows.append((seconds, label, "speech rhythm (pauses, loudness: core.pipeline.rhythm)", t_rhythm, "", "", m_rhythm))
    rows.append((seconds, label, "conversion", t_convert, "", "", m_convert))
    rows.append((seconds, label, "write", t_write, "", "", m_write))
    total = t_features + t_sampling + t_rhythm + t_convert + t_write
    rows.append((seconds, label, "**total (after load)**", total, evals, "",
                 max(m_features, m_sampling, m_rhythm, m_convert, m_write)))
    return rows, stats


def _sample(generator, features, sampler, steps, stats):
    from ..models.diffusion import sample
    return sample(generator.model, features, sampler=sampler, steps=steps, stats=stats,
                  speech_adherence=generator.default_speech_adherence)


def quality_rows(generator, segments, settings, seeds):
    """Per sampler setting: metrics of generated motion against the real validation motion."""
    from ..evaluation.common import positions_of
    from ..evaluation.fgd import raw_pose_fgd
    from ..evaluation.metrics import beat_alignment, jerk, joint_speed, motion_beats, speech_onsets

    fps = generator.fps
    real = [positions_of(motion) for _, motion in segments]
    onsets = [speech_onsets(audio) for audio, _ in segments]

    def summary(positions_list):
        frames = np.array([len(p) for p in positions_list], dtype=np.float64)
        jerks = np.array([jerk(p, fps) for p in positions_list])
        speeds = np.array([joint_speed(p, fps).mean() for p in positions_list])
        beats = [beat_alignment(o, motion_beats(p, fps)) for o, p in
                 zip(onsets * (len(positions_list) // len(onsets)), positions_list)]
        return (float((jerks * frames).sum() / frames.sum()), float((speeds * frames).sum() / frames.sum()),
                float(np.nanmean(beats)))

    real_jerk, real_speed, real_beat = summary(real)
    rows = [("real validation motion", "", "", 0.0, 1.0, 1.0, real_beat, "")]
    smoothings = sorted({0.0, generator.smoothing_frames})
    for sampler, steps in settings:
        samples, evaluations, seconds = [], 0, 0.0
        for seed in range(seeds):
            for audio, _ in segments:
                stats = {}
                start = time.perf_counter()
                samples.append(generator.sample(generator.speech_features(audio), seed=seed, sampler=sampler,
                                                steps=steps, stats=stats))
                seconds += time.perf_counter() - start
                evaluations = stats["evaluations"]
        label = "DDPM (Algorithm 2)" if sampler == "ddpm" else {"dpmpp": "DPM-Solver++(2M)", "ddim": "DDIM"}[sampler]
        for sigma in smoothings:   # the same samples, with and without the output filter
            generated = [positions_of(generator.decode(shaping.smooth(p, sigma)[0]))
                         for p in samples]
            g_jerk, g_speed, g_beat = summary(generated)
            fgd = raw_pose_fgd(generated, real)
            rows.append((label, evaluations, f"{sigma:g}", fgd, g_jerk / real_jerk, g_speed / real_speed, g_beat,
                         seconds))
            print(rows[-1], flush=True)
    return rows


def run_quality(args) -> int:
    from ..training.dataset import load_dataset
    from ..models.diffusion import DiffusionGenerator
    from ..evaluation.scoring import clip_audio
    from ..models.generator import DEFAULT_CHECKPOINTS

    checkpoint = Path(args.checkpoint) if args.checkpoint else DEFAULT_CHECKPOINTS["diffusion"]
    generator = DiffusionGenerator.from_checkpoint(checkpoint)
    dataset = load_dataset(args.data, fps=generator.fps, features=generator.feature_config)
    clips = [c for c in dataset.val if not c.mirrored]
    if not clips:
        raise GestureError(f"no validation clips in {args.data}")
    segments = [(clip_audio(c, generator.fps), c.motion) for c in clips]
    step_list = args.steps or [5, 10, 20, 50]
    settings = [("dpmpp", k) for k in step_list] + [("ddim", k) for k in step_list if k in (10, 20)]
    if not args.no_ddpm:
        settings.append(("ddpm", None))
    rows = quality_rows(generator, segments, settings, args.seeds)
    seconds_total = sum(c.motion.duration for c in clips)
    lines = ["# Diffusion generator: quality against sampler steps", "",
             f"Command: `python -m core benchmark --quality {' '.join(_argv_for_doc(args))}`  ",
             f"Run: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC  ",
             f"Machine: {machine_description()}  ",
             f"Checkpoint: {checkpoint.relative_to(REPO) if checkpoint.is_relative_to(REPO) else checkpoint}  ",
             f"Data: the {len(clips)} unmirrored validation clips of {args.data} ({seconds_total:.0f} s: "
             + ", ".join(c.name for c in clips) + f"), {args.seeds} seeds each.", "",
             "Raw-pose FGD: Fréchet distance between per-frame joint-position distributions (root x/z "
             "removed; core.evaluation.fgd.raw_pose_fgd) of generated and real validation motion; lower "
             "is better, the real row is 0 by definition. Jerk and speed: generated / real (target 1). "
             "Beat alignment: speech onsets against motion beats, sigma 0.1 s (core.evaluation.metrics). "
             "Seconds: total sampling time for all clips and seeds on this machine (shared CPU: "
             "indicative only; see BENCHMARK.md for stage timings).", "",
             "Smoothing: sigma in frames of the Gaussian output filter (0 = raw samples; the checkpoint's "
             f"default is {generator.smoothing_frames:g}); both rows of a sampler use the same samples.", "",
             "| sampler | network evaluations | smoothing | raw-pose FGD | jerk ratio | speed ratio | beat alignment | sampling seconds |",
             "|---|---|---|---|---|---|---|---|"]
    for label, evals, sigma, fgd, jr, sr, beat, seconds in rows:
        lines.append(f"| {label} | {evals} | {sigma} | {fgd:.4f} | {jr:.2f} | {sr:.2f} | {beat:.3f} | "
                     f"{'' if seconds == '' else f'{seconds:.1f}'} |")
    out = Path(args.out or REPO / "docs" / "reports" / "DIFFUSION_STEPS.md")
    out.parent.mkdir(parents=True, exist_ok=True)
    write_text(out, "\n".join(lines) + "\n")
    print(f"wrote {out}")
    return 0


def run(args) -> int:
    import torch

    from ..models.diffusion import WindowedDenoiser
    from ..models.generator import DEFAULT_CHECKPOINTS, load_generator

    if args.audio:
        check.input_file(args.audio, "--audio")
    if args.out:
        check.output_file(args.out, "--out", inputs=[args.audio, args.checkpoint], create_folder=True)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.quality:
        return run_quality(args)
    if args.process:
        return run_process(args)
    args.out = args.out or str(REPO / "docs" / "reports" / "BENCHMARK.md")
    audio_path = Path(args.audio) if args.audio else default_audio()
    clips = {s: speech_clip(audio_path, s) for s in args.seconds}
    rows = []
    notes = []
    for kind in args.generators:
        if not DEFAULT_CHECKPOINTS[kind].is_file():
            notes.append(f"{kind}: no checkpoint at {DEFAULT_CHECKPOINTS[kind].relative_to(REPO)}, not timed")
            continue
        generator, t_load, m_load = timed(lambda: load_generator(kind))
        rows.append(("-", f"{kind}", "load", t_load, "", "", m_load))
        if kind == "diffusion":
            step_list = args.steps or [generator.default_steps]
            for seconds, audio in clips.items():
                for steps in step_list:
                    new_rows, _ = diffusion_rows(generator, audio, seconds, "dpmpp", steps, args.repeats)
                    rows += new_rows
                    print(new_rows[-1], flush=True)
                if not args.no_ddpm:
                    new_rows, _ = diffusion_rows(generator, audio, seconds, "ddpm", None, 1)
                    rows += new_rows
                    print(new_rows[-1], flush=True)
        else:
            for seconds, audio in clips.items():
                motions, t_gen, m_gen = timed(lambda: generate(generator, audio, seed=0))
                from ..motion.bvh import write_bvh
                with tempfile.TemporaryDirectory() as folder:
                    _, t_write, m_write = timed(lambda: write_bvh(Path(folder) / "take.bvh", motions[0]))
                rows.append((seconds, kind, "generate (features + sampling + conversion)", t_gen, "", "", m_gen))
                rows.append((seconds, kind, "write", t_write, "", "", m_write))
                rows.append((seconds, kind, "**total (after load)**", t_gen + t_write, "", "", max(m_gen, m_write)))
                print(rows[-1], flush=True)

    def cell(value, digits):
        return value if isinstance(value, str) else f"{value:.{digits}f}"

    lines = ["# Benchmark: speech -> gestures, per stage", "",
             f"Command: `python -m core benchmark {' '.join(_argv_for_doc(args))}`  ",
             f"Run: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC  ",
             f"Machine: {machine_description()}  ",
             f"Speech: {audio_path.name} (cut to length; repeated when shorter). Memory: peak resident set of "
             "the whole process during the stage (includes everything loaded before). Network evaluations: "
             f"one per denoising step; each runs the windows in batches of at most {WindowedDenoiser.batch_windows}, "
             "every take on its own.", "",
             "| speech (s) | generator / sampler | stage | seconds | network evaluations | ms / evaluation | peak RSS (MiB) |",
             "|---|---|---|---|---|---|---|"]
    for seconds, label, stage, t, evals, ms, mib in rows:
        lines.append(f"| {seconds} | {label} | {stage} | {t:.3f} | {evals} | {cell(ms, 1)} | {mib:.0f} |")
    lines += [""] + [f"- {note}" for note in notes]
    lines.append("")
    # the hand-run measurements (threads: scripts/measure_threads.py; memory on long input) are
    # the sections from "## Threads" on: a rerun keeps them
    previous = Path(args.out).read_text() if Path(args.out).is_file() else ""
    if THREADS_SECTION in previous:
        lines.append(previous[previous.index(THREADS_SECTION):].rstrip("\n") + "\n")
    write_text(args.out, "\n".join(lines))
    print(f"wrote {args.out}")
    return 0


# the stages of the picture, in pipeline order: core.commands.stages' labels, each without the
# stages inside it ("speech features" is then the log-mel spectrum and the per-utterance parts,
# "pipeline" the smoothing, decoding and settling of the take)
PROCESS_STAGES = ("Python start", "import numpy", "import torch", "import core and scipy", "model load",
                  "voice activity (Silero)", "pitch (Praat)", "speech features", "sampling", "speech rhythm",
                  "style correction", "pipeline", "body model", "leg IK", "resampling", "write BVH", "other")


def process_stages(seconds: dict) -> dict:
    return {name: seconds.get(name, 0.0) for name in PROCESS_STAGES}


def unseen_speech(folder, seconds: float, path):
    """The recordings of `folder`, joined in name order (repeated when shorter) and cut to `seconds`,
    written to `path` as 16-bit 16 kHz WAV."""
    import soundfile as sf

    from ..speech.audio import load_audio

    files = sorted(Path(folder).glob("*.wav"))
    if not files:
        raise GestureError(f"no WAV files in {folder}; pass --voices FOLDER")
    audio = np.concatenate([load_audio(f) for f in files])
    audio = np.tile(audio, int(np.ceil(seconds * SAMPLE_RATE / len(audio))))[:int(round(seconds * SAMPLE_RATE))]
    sf.write(str(path), audio, SAMPLE_RATE, subtype="PCM_16")
    return [f.name for f in files]


def run_process(args) -> int:
    import json
    import subprocess
    import sys

    out = Path(args.out or REPO / "docs" / "reports" / "BENCHMARK_PROCESS.md")
    picture = out.parent / "speed" / "cli_stages.png"
    rows, stages = [], {}
    with tempfile.TemporaryDirectory(prefix="gesture-process-") as folder:
        for seconds in args.seconds:
            wav = Path(folder) / f"speech{seconds:g}.wav"
            names = unseen_speech(args.voices, seconds, wav)
            for kind in args.generators:
                command = ["generate", "--audio", str(wav), "--out", str(Path(folder) / "take.bvh"),
                           "--generator", kind, "--quiet", "--threads", str(args.threads or 1)]
                runs = []
                for _ in range(args.repeats):
                    load = os.getloadavg()[0]
                    started = time.perf_counter()
                    subprocess.run([sys.executable, "-m", "core", *command], cwd=REPO, check=True,
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                    runs.append((time.perf_counter() - started, load))
                best, load = min(runs)
                result = subprocess.run([sys.executable, "-m", "core.commands.stages", *command], cwd=REPO,
                                        check=True, capture_output=True, text=True)
                line = next(x for x in result.stdout.splitlines() if x.startswith("STAGES "))
                stages[(kind, seconds)] = process_stages(json.loads(line[len("STAGES "):]))
                rows.append((kind, seconds, best, load, runs))
                print(f"{kind} {seconds:g} s: best {best:.2f} s (RTF {best / seconds:.3f}, load {load:.2f})", flush=True)
    process_picture(stages, picture)
    lines = ["# Benchmark: the whole command-line process", "",
             f"Command: `python -m core benchmark --process --seconds {' '.join(f'{s:g}' for s in args.seconds)} "
             f"--repeats {args.repeats}`, which rewrites this file with its latest run.  ",
             f"Run: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC  ",
             f"Machine: {machine_description()}  ",
             f"Speech: the {len(names)} unseen voices of `{args.voices}` joined in name order and cut to length "
             "(16 kHz, 16-bit WAV).  ",
             f"Each row: `python -m core generate --audio SPEECH.wav --out TAKE.bvh --generator G --quiet --threads "
             f"{args.threads or 1}` as a new process, wall clock from outside, best of {args.repeats}; the load average "
             "(1 minute) read before each run, that of the best beside it.", "",
             "| generator | speech (s) | whole process, best (s) | real-time factor | load average | all runs (s) |",
             "|---|---|---|---|---|---|"]
    for kind, seconds, best, load, runs in rows:
        lines.append(f"| {kind} | {seconds:g} | {best:.2f} | {best / seconds:.3f} | {load:.2f} | "
                     + ", ".join(f"{t:.2f} ({l:.1f})" for t, l in runs) + " |")
    lines += ["", "## Where the time goes", "",
              "One more run of each, its stages timed inside the process (`core.commands.stages`: the "
              "pipeline's functions wrapped with a clock, each stage without the stages inside it: "
              "*speech features* is the log-mel spectrum and the per-utterance parts, *pipeline* the "
              "smoothing, decoding and settling of the take, *other* reading the speech, checking the "
              "options and what no stage names). Seconds:", "",
              f"![stages](speed/{picture.name})", "",
              "| stage | " + " | ".join(f"{k} {s:g} s" for k, s in stages) + " |",
              "|---|" + "---|" * len(stages)]
    for name in PROCESS_STAGES:
        lines.append(f"| {name} | " + " | ".join(f"{stages[key][name]:.3f}" for key in stages) + " |")
    lines.append("| **whole process (this run)** | " + " | ".join(f"{sum(stages[key].values()):.3f}" for key in stages) + " |")
    write_text(out, "\n".join(lines) + "\n")
    print(f"wrote {out} and {picture}")
    return 0


def process_picture(stages: dict, path):
    """Stacked bars: one per (generator, seconds), the stages in pipeline order."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    labels = [f"{k}\n{s:g} s" for k, s in stages]
    figure, axes = plt.subplots(figsize=(9, 0.6 + 0.7 * len(labels)))
    colours = plt.get_cmap("tab20")(np.linspace(0, 1, len(PROCESS_STAGES)))
    left = np.zeros(len(labels))
    for name, colour in zip(PROCESS_STAGES, colours):
        widths = np.array([max(stages[key][name], 0.0) for key in stages])
        axes.barh(labels, widths, left=left, color=colour, label=name)
        left += widths
    axes.set_xlabel("seconds, whole process")
    axes.invert_yaxis()
    axes.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.25 if len(labels) > 2 else -0.4))
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)


def _argv_for_doc(args):
    parts = []
    if args.steps:
        parts += ["--steps"] + [str(s) for s in args.steps]
    if args.no_ddpm:
        parts.append("--no-ddpm")
    if args.threads:
        parts += ["--threads", str(args.threads)]
    if args.repeats != 1:
        parts += ["--repeats", str(args.repeats)]
    if getattr(args, "quality", False) and args.seeds != 3:
        parts += ["--seeds", str(args.seeds)]
    return parts
