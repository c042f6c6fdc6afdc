"""What the whole-body layers cost inside Generate: `.venv/bin/python scripts/benchmark_body.py`.

On the demo rig (Rigify meta-rig, 30 fps) with 60 s of speech (the bundled sample repeated, or --speech):
Generate end to end with the default settings, then the parts of one take: the body model (neck,
head, clavicles, fingers: core.rig.body), the conversion and key writing of the whole body (the
default: planted legs, head, hands) and of the generator's 9 joints alone, as before these
layers (no body model: the 9-joint motion itself transferred, legs untouched). The layers' cost
is the difference. Rewrites docs/reports/BENCHMARK_BODY.md with this run (a command, not a test:
timings depend on the machine; earlier runs are in git history).
"""
import argparse
import importlib
import os
import platform
import shlex
import sys
import time
from unittest import mock
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
# one thread for numpy's BLAS too (set before numpy loads): its idle threads spin after each call,
# and that CPU time counted against whatever ran last
for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")
sys.path.insert(0, str(REPO / "scripts"))


def _cpu_seconds(fn, repeats=1):
    """Least CPU time of this process over `repeats` runs: the machine is shared, and wall-clock
    times vary with the other jobs far more than CPU time does."""
    from benchmark_addon import best_time

    return best_time(fn, repeats, time.process_time)


def _fingertip_error(bpy, rig, scene, keyframes, compat, times, channels, options):
    """What the fingers' own tolerance costs in the evaluated pose: the fingertips (tails of the
    last finger bones) in the frame of their hand, keys as written against keys on every frame
    (every 3rd frame compared); mm at the median, 99th percentile and largest. Also the finger
    keys at the general tolerance and as written."""
    import numpy as np
    from dataclasses import replace

    tips = [b for b in options.finger_bones if b in channels and not any(
        c.name in options.finger_bones for c in rig.pose.bones[b].children)]

    hands = sorted({_hand(rig, b).name for b in tips})

    def pose(options_):
        action, slot, *_ = keyframes._write_take(rig, "bench", times, channels, options_)
        compat.assign_action(rig, action, slot)
        out, knuckles = [], []
        for frame in times[::3]:
            scene.frame_set(int(frame))
            out.append([np.array(_hand(rig, b).matrix.inverted() @ rig.pose.bones[b].tail) for b in tips])
            knuckles.append([np.array(rig.matrix_world @ rig.pose.bones[b].tail) for b in hands])
        count = sum(len(c.keyframe_points) for c in compat.slot_fcurves(action, slot)
                    if c.data_path.split('"')[1] in options.finger_bones)
        rig.animation_data.action = None
        bpy.data.actions.remove(action)
        return np.array(out), np.array(knuckles), count

    def spread(error):
        return float(np.median(error)), float(np.percentile(error, 99)), float(error.max())

    exact, exact_hands, _ = pose(replace(options, keys="EVERY_FRAME"))
    written, written_hands, count = pose(options)
    *_, general = pose(replace(options, finger_bones=()))
    error = 1000 * np.linalg.norm(written - exact, axis=2) * rig.matrix_world.to_scale()[0]
    hand_error = 1000 * np.linalg.norm(written_hands - exact_hands, axis=2)
    return spread(error), (general, count), spread(hand_error)


def _hand(rig, bone):
    """The finger's hand: the first ancestor that is not a finger or palm bone."""
    pose_bone = rig.pose.bones[bone].parent
    while pose_bone.parent is not None and pose_bone.name.lower().startswith(("f_", "thumb", "palm")):
        pose_bone = pose_bone.parent
    return pose_bone


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--speech", nargs="+", default=None,
                        help="WAV files played one after another (repeated to --seconds); default: the bundled sample")
    parser.add_argument("--rounds", type=int, default=4,
                        help="repeat the whole measurement, at least twice (the first Generate also loads the model)")
    parser.add_argument("--report", default=str(REPO / "docs" / "reports" / "BENCHMARK_BODY.md"))
    args = parser.parse_args(argv)
    import demo  # no bpy: Blender's user folder is set first
    os.environ.setdefault("BLENDER_USER_RESOURCES", str(demo.scratch_dir("gesture-bench-user-")))
    import bpy
    import numpy as np
    import soundfile as sf
    import torch

    torch.set_num_threads(1)   # timings comparable while other jobs share the CPU

    package = demo.enable_extension().__name__
    compat = importlib.import_module(f"{package}.gesture_addon.compat")
    generate = importlib.import_module(f"{package}.gesture_addon.generate")
    job_module = importlib.import_module(f"{package}.gesture_addon.job")
    pipeline = importlib.import_module(f"{package}.core.pipeline.generate")
    rig_channels = importlib.import_module(f"{package}.gesture_addon.rig_channels")
    joints = importlib.import_module(f"{package}.core.motion.joints")
    scene, rig = demo.new_metarig_scene(fps=30)
    if not compat.can_create_sound_strips():
        print("no Audaspace in this build: use the Blender 5.0 environment (.venv)", file=sys.stderr)
        return 1
    clips = [sf.read(str(path), dtype="float32") for path in (args.speech or [demo.SAMPLE])]
    if len({rate for _clip, rate in clips}) != 1:
        print("the --speech files need one sample rate", file=sys.stderr)
        return 1
    speech, rate = np.concatenate([clip if clip.ndim == 1 else clip.mean(axis=1) for clip, _rate in clips]), clips[0][1]
    speech_name = ("the bundled sample" if not args.speech else
                   f"{len(args.speech)} recordings: {', '.join(Path(p).stem for p in args.speech)}") + ", repeated"
    need = int(args.seconds * rate)
    audio = np.concatenate([speech] * (need // len(speech) + 1))[:need]
    wav = demo.scratch_dir("gesture-speech-") / "speech.wav"
    sf.write(str(wav), audio, rate)
    strip = compat.new_sound_strip(scene, "speech", str(wav), 1, 1)

    keyframes = importlib.import_module(f"{package}.gesture_addon.keyframes")
    curves = importlib.import_module(f"{package}.gesture_addon.curves")
    settings = scene.gesture
    take_channels = job_module.take_channels

    def no_body(motion, seed, **_options):
        return motion

    def generate_without_layers():
        """Generate as before the layers: Legs Untouched, Head and Hands off, and each take the
        generator's 9 joints transferred as they come (no body model)."""
        def nine_joints(job, motion, target=None):
            upper = {j: b for j, b in job.mapping.items() if j in joints.UPPER9_NAMES}
            return take_channels(replace(job, mapping=upper), motion, target)

        switches = settings.legs, settings.head, settings.hands
        settings.legs, settings.head, settings.hands = "UNTOUCHED", False, False
        try:
            with mock.patch.object(job_module, "take_channels", nine_joints), \
                    mock.patch.object(pipeline, "whole_body", no_body):
                bpy.ops.anim.gesture_generate(armature=rig.name)
        finally:
            settings.legs, settings.head, settings.hands = switches

    rounds = []   # per round: Generate (CPU s, wall s) and the parts (each the least of 5)
    for _round in range(max(2, args.rounds)):
        wall = time.perf_counter()
        total = _cpu_seconds(lambda: bpy.ops.anim.gesture_generate(armature=rig.name))
        wall = time.perf_counter() - wall
        without = _cpu_seconds(generate_without_layers)

        prepared = generate.prepare(bpy.context, generate.Request(armature=rig.name, strip=strip.name))
        job = prepared.job
        generator = job_module.load_generator_hook(job.generator, job.checkpoint)
        motion = pipeline.generate(generator, job.audio, seed=0)[0]
        target = rig_channels.armature_skeleton(job.rig)
        body = _cpu_seconds(lambda: pipeline.whole_body(motion, 0, audio16k=job.audio, joints=job.mapping), 5)
        whole = pipeline.whole_body(motion, 0, audio16k=job.audio, joints=job.mapping)
        full = _cpu_seconds(lambda: job_module.take_channels(job, whole, target), 5)
        # as before the whole-body layers: the generator's 9 joints transferred as they come (the
        # job's body model replaced by the motion itself), mapped as on the rig, legs untouched
        upper = {j: b for j, b in job.mapping.items() if j in joints.UPPER9_NAMES}
        bare_job = replace(job, mapping=upper, legs="UNTOUCHED", head=False, hands=False, ik_controls=[])

        def bare_channels():
            return job_module.take_channels(bare_job, motion, target)

        bare = _cpu_seconds(bare_channels, 5)
        frames = job.frame_count
        times = np.arange(frames, dtype=np.float64)

        def write(channels, options):
            """The keys as Generate writes them (its key options: reduced keys, the planted legs'
            tighter tolerance), without the NLA placement."""
            def once():
                action, *_counts = keyframes._write_take(rig, "bench", times, channels, options)
                bpy.data.actions.remove(action)
            return _cpu_seconds(once, 5)

        keys_full = write(job_module.take_channels(job, whole, target), prepared.options)
        keys_bare = write(bare_channels(), replace(prepared.options, chain_bones=(), finger_bones=()))

        def replay(generator, audio, takes=1, **_options):
            """The generator's take of this round played back: the operator end to end without
            the sampling, whose run-to-run variation (tenths of a second here) hides the layers'."""
            return [motion] * takes

        with mock.patch.object(pipeline, "generate", replay):
            replayed = _cpu_seconds(lambda: bpy.ops.anim.gesture_generate(armature=rig.name), 5)
            replayed_without = _cpu_seconds(generate_without_layers, 5)
        rounds.append(dict(total=total, wall=wall, without=without, body=body, full=full, bare=bare,
                           keys_full=keys_full, keys_bare=keys_bare, replayed=replayed,
                           replayed_without=replayed_without))

    def layers_of(r):
        return max(r["full"] - r["bare"], 0.0) + max(r["keys_full"] - r["keys_bare"], 0.0)

    # the least over the rounds (Generate: over the warm ones; the first also loads the model): the
    # machine is shared, and a single Generate's CPU time varied 1.2-1.7 s with the other jobs
    warm = rounds[1:]
    least = {k: min(r[k] for r in (warm if k in ("total", "wall", "without") else rounds)) for k in rounds[0]}
    replayed_layers = max(least["replayed"] - least["replayed_without"], 0.0)
    paired = sorted(r["total"] - r["without"] for r in warm)   # each round's two Generates
    total, body, full, bare = least["total"], least["body"], least["full"], least["bare"]
    keys_full, keys_bare = least["keys_full"], least["keys_bare"]
    layers = max(full - bare, 0.0) + max(keys_full - keys_bare, 0.0)
    shares = [100 * layers_of(r) / r["total"] for r in rounds]
    tip_error, finger_keys, hand_error = _fingertip_error(bpy, rig, scene, keyframes, compat, times,
                                              job_module.take_channels(job, whole, target),
                                              prepared.options)
    rows = [
        f"| Generate, diffusion, default settings, {args.seconds:.0f} s of speech ({speech_name}) -> {frames} frames: the least "
        f"of {len(warm)} warm runs ({least['wall']:.2f} s wall clock; the first run, loading the model: "
        f"{rounds[0]['total']:.2f} s) | {total:.2f} s | 100 % |",
        f"| the body model alone (neck, head, clavicles, fingers; core.rig.body; part of the next row) | {body:.3f} s | {100 * body / total:.1f} % |",
        f"| one take's conversion, whole body (body model, planted legs, head, hands) | {full:.3f} s | {100 * full / total:.1f} % |",
        f"| one take's conversion, the generator's 9 joints alone (no body model, no legs) | {bare:.3f} s | {100 * bare / total:.1f} % |",
        f"| writing the keys as Generate does (reduced), whole body / 9 joints alone | {keys_full:.3f} / {keys_bare:.3f} s | |",
        f"| **IK and head/hand layers** (both differences) | **{layers:.3f} s** | **{100 * layers / total:.1f} %** |",
        f"| finger keys as written (tolerance {curves.FINGER_TOLERANCE_SCALE * prepared.options.tolerance_deg:g} deg): {finger_keys[1]:,} keys "
        f"({finger_keys[0]:,} at the general {prepared.options.tolerance_deg:g} deg); fingertips in the hand's frame "
        f"against keys on every frame, median / 99th percentile / largest | "
        f"{tip_error[0]:.2f} / {tip_error[1]:.2f} / {tip_error[2]:.2f} mm | |",
        f"| the hands themselves (tails of the hand bones, the general tolerance on the arms) in the world, the same "
        f"way | {hand_error[0]:.2f} / {hand_error[1]:.2f} / {hand_error[2]:.2f} mm | |",
        f"| end to end: Generate as before the layers (Legs Untouched, Head and Hands off, the 9 joints without "
        f"the body model), the least of {len(warm)} warm runs, each beside a default one | {least['without']:.2f} s | "
        f"{100 * least['without'] / total:.1f} % |",
        f"| end to end: default Generate minus the one before it, per round (warm), median | "
        f"**{np.median(paired):.3f} s** | **{100 * np.median(paired) / total:.1f} %** |",
        f"| end to end, the generator's take played back (the operator without the sampling, the least of 5 "
        f"runs per round): default {least['replayed']:.3f} s, as before the layers {least['replayed_without']:.3f} s; "
        f"the difference against the Generate above | **{replayed_layers:.3f} s** | **{100 * replayed_layers / total:.1f} %** |",
        f"| the layers' share in each round, each with its own Generate (the first: cold) | | "
        f"{', '.join(f'{share:.1f}' for share in shares)} % |",
    ]
    for row in rows:
        print(row)
    command = " ".join([".venv/bin/python", "scripts/benchmark_body.py",
                        *map(shlex.quote, sys.argv[1:] if argv is None else argv)])
    header = ("# Whole-body layers: what they cost inside Generate\n\n"
              f"Written by `{command}`, which rewrites this file with its latest run (earlier runs: git "
              f"history). Last run: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} on Blender "
              f"{bpy.app.version_string}, {platform.processor() or platform.machine()}, {os.cpu_count()} CPU "
              f"threads, torch {torch.__version__} ({torch.get_num_threads()} threads), CPU only, load average "
              f"{os.getloadavg()[0]:.1f} (other jobs share the CPU).\n\n"
              "The Rigify meta-rig at 30 fps, 1 torch thread; CPU seconds of the process (the machine is "
              "shared); in each round Generate is one run (features, sampling, conversion, keys; the first "
              "round also loads the model) and the parts are the least of 5; the table gives the least over "
              "the rounds (Generate: over the warm ones).\n\n"
              "| what | CPU time | share of Generate |\n|---|---|---|\n")
    report = Path(args.report)
    report.parent.mkdir(parents=True, exist_ok=True)
    report.write_text(header + "\n".join(rows) + "\n")
    print(f"wrote {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
