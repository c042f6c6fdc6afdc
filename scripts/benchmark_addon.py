"""Add-on benchmark: keyframe writing throughput and end-to-end Generate time for 20 s of speech,
cold and warm, in process and through the worker process, with both key modes.

    .venv/bin/python scripts/benchmark_addon.py [--generator diffusion flow] [--checkpoint-dir DIR]

Rewrites docs/reports/BENCHMARK_ADDON.md with this run (a command, not a test: timings depend on
the machine; earlier runs are in git history). 20 s of speech = the bundled sample followed by its
first seconds again.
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

    speech, rate = sf.read(str(demo.SAMPLE), dtype="float32")
    need = int(args.seconds * rate)
    audio = np.concatenate([speech] * (need // len(speech) + 1))[:need]
    wav = demo.scratch_dir("gesture-speech-") / "speech20.wav"
    sf.write(str(wav), audio, rate)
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

                def once():
                    bpy.ops.anim.gesture_generate(armature=rig.name, generator=kind.upper(), seed=0, keys=keys)

                try:
                    seconds = best_time(once, 1 if label.endswith("cold") else 3)
                except RuntimeError as error:
                    print(f"{kind}: {error}", file=sys.stderr)
                    break
                curves = compat.action_fcurves(keyframes.playing_take(rig))
                count = sum(len(c.keyframe_points) for c in curves)
                per_curve = count / len(curves) / args.seconds
                lines.append(f"| Generate, {kind} ({source}), {label}, keys {keys.lower().replace('_', ' ')}, "
                             f"{args.seconds:.0f} s of speech -> {frames} frames | {count:,} keys, "
                             f"{per_curve:.1f} keys/s per F-curve | {seconds:.2f} s | {args.seconds / seconds:.2f}x real time |")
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
              "forced even though torch imports in process.\n\n"
              "| what | size | time | rate |\n|---|---|---|---|\n")
    report = Path(args.report)
    report.parent.mkdir(parents=True, exist_ok=True)
    report.write_text(header + "\n".join(lines) + "\n")
    print(f"wrote {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
