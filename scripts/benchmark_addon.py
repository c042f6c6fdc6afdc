"""Add-on benchmark: keyframe writing throughput and end-to-end Generate time for 20 s of speech,
cold and warm (each warm Generate with a new seed), in process and through the worker process, with
both key modes; where a warm Generate's time goes, stage by stage (core.commands.stages), and
Regenerate Range over 3 s.

    .venv/bin/python scripts/benchmark_addon.py [--generator diffusion flow] [--checkpoint-dir DIR]

Rewrites docs/reports/BENCHMARK_ADDON.md with this run (a command, not a test: timings depend on
the machine; earlier runs are in git history). 20 s of speech: the unseen voices of
../shared/data/voices joined (core.commands.benchmark.unseen_speech), else the bundled sample
followed by its first seconds again.
"""
import argparse
import os
import platform
import shlex
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "scripts"))


def best_time(fn, repeats, clock=time.perf_counter):
    """Least time of `fn` over `repeats` runs on `clock` (wall clock unless told)."""
    times = []
    for _ in range(repeats):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return min(times)


def keyframe_throughput(package, rig, frames, repeats=3):
    import importlib

    import bpy
    import numpy as np

    keyframes = importlib.import_module(f"{package}.gesture_addon.keyframes")
    bones = [b.name for b in rig.pose.bones]
    rng = np.random.default_rng(0)
    channels = {b: {"rotation_quaternion": rng.normal(size=(frames, 4)), "location": rng.normal(size=(frames, 3))}
                for b in bones}
    keys = len(bones) * 7 * frames
    made = []

    def once():
        action, _slot = keyframes.write_action(rig, "bench", np.arange(frames, dtype=float), channels)
        made.append(action)

    seconds = best_time(once, repeats)
    for action in made:
        bpy.data.actions.remove(action)
    return keys, seconds


def stage_profile(package, once):
    """{stage: own seconds} of one call of once(): the pipeline's stages and the add-on's own."""
    import importlib

    stages_module = importlib.import_module(f"{package}.core.commands.stages")
    stages = stages_module.Stages()
    stages_module.wrap_pipeline(stages, f"{package}.core")
    job = importlib.import_module(f"{package}.gesture_addon.job")
    keyframes = importlib.import_module(f"{package}.gesture_addon.keyframes")
    stages.wrap(job, "take_channels", "retargeting onto the rig, resampling")
    stages.wrap(keyframes, "_reduce", "key reduction")
    stages.wrap(keyframes, "write_result", "key writing")
    started = time.perf_counter()
    try:
        once()
    finally:
        stages.restore()
    whole = time.perf_counter() - started
    stages.add("other (reading the scene, the operator)", whole - sum(stages.own.values()))
    return stages.own


ADDON_STAGES = ("voice activity (Silero)", "pitch (Praat)", "speech features", "sampling", "speech rhythm",
                "style correction", "pipeline", "body model", "retargeting onto the rig, resampling",
                "key reduction", "key writing", "other (reading the scene, the operator)")


def stage_picture(profiles, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    labels = list(profiles)
    figure, axes = plt.subplots(figsize=(9, 1.0 + 0.6 * len(labels)))
    colours = plt.get_cmap("tab20")(np.linspace(0, 1, len(ADDON_STAGES)))
    left = np.zeros(len(labels))
    for name, colour in zip(ADDON_STAGES, colours):
        widths = np.array([max(profiles[k].get(name, 0.0), 0.0) for k in labels])
        axes.barh(labels, widths, left=left, color=colour, label=name)
        left += widths
    axes.set_xlabel("seconds")
    axes.invert_yaxis()
    axes.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.35))
    figure.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=90)
    plt.close(figure)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--generator", nargs="*", default=["diffusion", "flow"], choices=("diffusion", "flow"))
    parser.add_argument("--checkpoint-dir", default=None,
                        help="folder with <generator>/model.safetensors (default: the bundled checkpoints)")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads, in process and in the worker")
    parser.add_argument("--report", default=str(REPO / "docs" / "reports" / "BENCHMARK_ADDON.md"))
    args = parser.parse_args(argv)
    import demo  # no bpy: Blender's user folder is set first
    os.environ.setdefault("BLENDER_USER_RESOURCES", str(demo.scratch_dir("gesture-bench-user-")))
    import importlib

    import bpy
    import numpy as np
    import soundfile as sf

    module = demo.enable_extension()
    package = module.__name__
    compat = importlib.import_module(f"{package}.gesture_addon.compat")
    keyframes = importlib.import_module(f"{package}.gesture_addon.keyframes")
    jobs = importlib.import_module(f"{package}.gesture_addon.job")
    runner = importlib.import_module(f"{package}.gesture_addon.runner")
    in_process = runner.torch_in_process
    bpy.context.preferences.addons[package].preferences.python_path = sys.executable
    import torch

    torch.set_num_threads(args.threads)
    os.environ["OMP_NUM_THREADS"] = str(args.threads)  # the worker process: the same threads
    scene, rig = demo.new_metarig_scene(fps=30)
    lines = []
    small = keyframe_throughput(package, rig, int(args.seconds * 30))
    large = keyframe_throughput(package, rig, 3000)
    for label, (keys, seconds) in (("20 s at 30 fps, every bone", small), ("3000 frames, every bone", large)):
        lines.append(f"| keyframe writing ({label}) | {keys:,} keys | {seconds:.3f} s | {keys / seconds:,.0f} keys/s |")
        print(lines[-1])

    wav = demo.scratch_dir("gesture-speech-") / "speech20.wav"
    voices = REPO.parent / "shared" / "data" / "voices"
    if voices.is_dir():
        benchmark = importlib.import_module(f"{package}.core.commands.benchmark")
        benchmark.unseen_speech(voices, args.seconds, wav)
        speech_name = f"{args.seconds:g} s of unseen speech (the voices of {voices.name}/ joined)"
    else:
        speech, rate = sf.read(str(demo.SAMPLE), dtype="float32")
        need = int(args.seconds * rate)
        sf.write(str(wav), np.concatenate([speech] * (need // len(speech) + 1))[:need], rate)
        speech_name = f"{args.seconds:g} s of the bundled sample"
    profiles, ranges = {}, []
    seeds = iter(range(1, 10 ** 6))
    if not compat.can_create_sound_strips():
        print("no Audaspace in this build: skipping Generate timings", file=sys.stderr)
    else:
        strip = compat.new_sound_strip(scene, "speech20", str(wav), 1, 1)
        frames = strip.frame_final_end - strip.frame_final_start
        for kind in args.generator:
            checkpoint = ""
            if args.checkpoint_dir:
                checkpoint = str(Path(args.checkpoint_dir) / kind / "model.safetensors")
            elif not (REPO / "checkpoints" / kind / "model.safetensors").is_file():
                print(f"{kind}: no bundled checkpoint yet, skipped", file=sys.stderr)
                continue
            scene.gesture.checkpoint = checkpoint
            source = "bundled checkpoint" if not checkpoint else checkpoint
            for label, runtime, keys in (("in process, cold", "in-process", "REDUCED"),
                                         ("in process, warm", "in-process", "REDUCED"),
                                         ("in process, warm", "in-process", "EVERY_FRAME"),
                                         ("worker process, cold", "worker", "REDUCED"),
                                         ("worker process, warm", "worker", "REDUCED")):
                if label.endswith("cold"):
                    jobs._loaded.clear()  # the model as on the first Generate of a session
                    runner.stop_worker()
                runner.torch_in_process = (lambda: True) if runtime == "in-process" else (lambda: False)

                def once():   # a new seed each time: what a warm Generate does for an animator
                    bpy.ops.anim.gesture_generate(armature=rig.name, generator=kind.upper(), seed=next(seeds), keys=keys)

                try:
                    seconds = best_time(once, 1 if label.endswith("cold") else 3)
                except RuntimeError as error:
                    print(f"{kind}: {error}", file=sys.stderr)
                    break
                if label == "in process, warm" and keys == "REDUCED":
                    profiles[f"{kind}, Generate"] = stage_profile(package, once)
                    first = strip.frame_final_start + 300

                    def regenerate():
                        bpy.ops.anim.gesture_regenerate_range(armature=rig.name, strip=strip.name, frame_start=first,
                                                              frame_end=first + 89, seed=next(seeds))

                    ranges.append((kind, best_time(regenerate, 3), os.getloadavg()[0]))
                    profiles[f"{kind}, Regenerate Range 3 s"] = stage_profile(package, regenerate)
                curves = compat.action_fcurves(keyframes.playing_take(rig))
                count = sum(len(c.keyframe_points) for c in curves)
                per_curve = count / len(curves) / args.seconds
                lines.append(f"| Generate, {kind} ({source}), {label}, keys {keys.lower().replace('_', ' ')}, "
                             f"{args.seconds:.0f} s of speech -> {frames} frames | {count:,} keys, "
                             f"{per_curve:.1f} keys/s per F-curve | {seconds:.2f} s | {args.seconds / seconds:.2f}x real time "
                             f"(load {os.getloadavg()[0]:.1f}) |")
                print(lines[-1])
            runner.torch_in_process = in_process
    runner.stop_worker()
    command = " ".join([".venv/bin/python", "scripts/benchmark_addon.py",
                        *map(shlex.quote, sys.argv[1:] if argv is None else argv)])
    header = ("# Add-on benchmark: keyframe writing and Generate\n\n"
              f"Written by `{command}`, which rewrites this file with its latest run (earlier runs: git "
              f"history). Last run: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} on Blender "
              f"{bpy.app.version_string}, {platform.processor() or platform.machine()}, {os.cpu_count()} CPU "
              f"threads, torch {torch.__version__} ({torch.get_num_threads()} threads), CPU only, load average "
              f"{os.getloadavg()[0]:.1f} (other jobs share the CPU).\n\n"
              "Best of 3 for keyframe writing and for warm Generates, one run for cold ones. Generate: "
              "including speech features, sampling, retargeting and writing the keys; cold = the model "
              "loaded first (and for the worker, its process started: torch imported), warm = the model "
              "already loaded; the worker is this venv's Python through the persistent worker process, "
              "forced even though torch imports in process. Each warm Generate uses a new seed (the speech "
              "features come from the speech cache). Speech: SPEECH.\n\n"
              "| what | size | time | rate |\n|---|---|---|---|\n")
    for kind, seconds, load in ranges:
        lines.append(f"| Regenerate Range, {kind}, in process, warm, 3 s (frames 300-389 of the strip) | | "
                     f"{seconds:.2f} s | (load {load:.1f}) |")
    report = Path(args.report)
    report.parent.mkdir(parents=True, exist_ok=True)
    picture = report.parent / "speed" / "addon_stages.png"
    text = header.replace("SPEECH", speech_name) + "\n".join(lines) + "\n"
    if profiles:
        stage_picture(profiles, picture)
        keys = list(profiles)
        text += ("\n## Where a warm Generate's time goes\n\nOne more warm Generate (new seed) and one Regenerate "
                 "Range of each generator, in process, keys reduced, its stages timed by wrapping the pipeline's "
                 "and the add-on's functions (`core.commands.stages`; each stage without the stages inside it). "
                 "Seconds:\n\n"
                 f"![stages](speed/{picture.name})\n\n| stage | " + " | ".join(keys) + " |\n|---|"
                 + "---|" * len(keys) + "\n")
        for name in ADDON_STAGES:
            text += f"| {name} | " + " | ".join(f"{profiles[k].get(name, 0.0):.3f}" for k in keys) + " |\n"
        text += "| **total** | " + " | ".join(f"{sum(profiles[k].values()):.3f}" for k in keys) + " |\n"
    report.write_text(text)
    print(f"wrote {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
