"""How far the hips go from where they started: `.venv/bin/python scripts/hips_excursion.py [--report docs/reports/HIPS.md]`.

Real ZEGGS hips (the three distinct takes in ../shared/data, 20 fps): their sway about a running
centre for several centre widths, and how far they get from any start within 60 s; the
constants of core.models.representation.settle_root come from these. Generated: 60 s clips of the
unseen voices (../shared/data/voices, concatenated in seeded orders), each generator, the
largest distance of the hips from their first frame within the clip, as decoded (before
settle_root) and in the CLI's BVH (`python -m core generate`); then Generate in Blender with Keep
Hips Translation on the demo rig (Rigify meta-rig), the hips bone in the evaluated pose.
Writes the tables to the report (a command, not a test).
"""
import argparse
import glob
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "scripts"))

from core.speech.audio import SAMPLE_RATE, load_audio  # noqa: E402
from core.motion.bvh import read_bvh  # noqa: E402
from core.paths import DEFAULT_DATA  # noqa: E402
from core.models.representation import ROOT_SWAY_SECONDS  # noqa: E402
from core.motion.zeggs import load_upper9, read_zeggs_bvh  # noqa: E402
from core.pipeline import shaping  # noqa: E402
from core.pipeline.rhythm import rhythm_map  # noqa: E402

FPS = 20.0
WINDOW_S = 60.0
CLIPS = 4
CENTRE_WIDTHS = (1.0, 2.0, 4.0, 8.0)


def excursion(xz, fps, window_s=WINDOW_S):
    """Largest distance (m) from the position at any start within `window_s` seconds after it."""
    window = int(window_s * fps)
    starts = range(0, max(1, len(xz) - window + 1), max(1, int(fps)))
    return max(np.linalg.norm(xz[s:s + window] - xz[s], axis=1).max() for s in starts)


def sway(xz, fps, seconds):
    return xz - gaussian_filter1d(xz, seconds * fps, axis=0, mode="nearest")


def real_takes(data):
    takes = {Path(p).stem: load_upper9(p).resample(FPS) for p in sorted(glob.glob(str(data / "zeggs_upper9" / "*.npy")))
             if "_mirror" not in p}   # a mirror's hips path is its original's, mirrored
    full = data / "zeggs" / "067_Speech_2_x_1_0.bvh"
    takes[full.stem] = read_zeggs_bvh(full).resample(FPS)
    return {name: motion.root_positions[:, [0, 2]] for name, motion in takes.items()}


def voice_clips(data, count=CLIPS, seconds=WINDOW_S):
    """`count` clips of `seconds` s: the unseen voices one after another, in seeded orders."""
    paths = sorted(glob.glob(str(data / "voices" / "*.wav")))
    rng = np.random.default_rng(0)
    clips = []
    for _ in range(count):
        parts = []
        for index in rng.permutation(len(paths)):
            parts.append(load_audio(paths[index]))
            if sum(map(len, parts)) >= seconds * SAMPLE_RATE:
                break
        clips.append(np.concatenate(parts)[:int(seconds * SAMPLE_RATE)])
    return clips


def decoded_without_settling(generator, audio, seed):
    """The generator's decoded root x/z before core.models.representation.settle_root (its default
    smoothing and speech rhythm, core.pipeline.rhythm, applied as generate does)."""
    import torch

    with torch.inference_mode():
        poses = generator.sample(generator.speech_features(audio), seed=seed)
        speech_rhythm = rhythm_map(generator, audio, poses.shape[-2])
        poses = shaping.with_rhythm(shaping.smooth(poses, generator.smoothing_frames), speech_rhythm, generator.fps)[0]
    motion = generator.encoding.decode(poses.numpy()) if generator.kind == "diffusion" else generator.decode(poses)
    return motion.root_positions[:, [0, 2]], motion.fps


def cli_hips(kind, wav, seed, folder):
    out = folder / f"{kind}_{seed}.bvh"
    subprocess.run([sys.executable, "-m", "core", "generate", "--audio", str(wav), "--out", str(out),
                    "--generator", kind, "--seed", str(seed), "--threads", "1", "--quiet"], cwd=REPO, check=True)
    motion = read_bvh(out)
    return motion.root_positions[:, [0, 2]], motion.fps


def addon_hips(wav):
    """Generate with Keep Hips Translation on the demo rig: world x/y of the hips bone per frame."""
    import importlib

    import bpy

    import demo

    package = demo.enable_extension().__name__
    compat = importlib.import_module(f"{package}.gesture_addon.compat")
    scene, rig = demo.new_metarig_scene(fps=30)
    strip = compat.new_sound_strip(scene, "speech", str(wav), 1, 1)
    scene.frame_start, scene.frame_end = strip.frame_final_start, strip.frame_final_end - 1
    scene.gesture.root_motion = "KEEP"
    if bpy.ops.anim.gesture_generate(armature=rig.name) != {"FINISHED"}:
        raise SystemExit("Generate failed")
    hips = []
    for frame in range(strip.frame_final_start, strip.frame_final_end):
        scene.frame_set(frame)
        hips.append(np.array(rig.matrix_world @ rig.pose.bones["spine"].head)[:2])
    return np.array(hips), scene.render.fps / scene.render.fps_base


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(DEFAULT_DATA))
    parser.add_argument("--report", default=str(REPO / "docs" / "reports" / "HIPS.md"))
    parser.add_argument("--no-blender", action="store_true", help="skip the add-on measurement")
    args = parser.parse_args(argv)
    import soundfile as sf
    import torch

    from core.models.generator import load_generator

    torch.set_num_threads(1)
    data = Path(args.data)
    lines = ["# Where the hips go", "",
             f"`python scripts/hips_excursion.py` on {platform.processor() or platform.machine()}, "
             f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}. Excursion = the largest horizontal "
             f"distance of the hips from their position at a start, within {WINDOW_S:.0f} s after it "
             "(real takes: every start, one second apart; generated clips: their first frame).", "",
             "## Real ZEGGS hips (20 fps)", "",
             "Sway = hips minus their running centre (Gaussian over sigma seconds): its std (cm) and "
             "99th percentile of its radius for each sigma, and the real excursion.", "",
             "| take | seconds | " + " | ".join(f"sway std / p99, {s:g} s" for s in CENTRE_WIDTHS)
             + " | excursion within 60 s |", "|---|---|" + "---|" * len(CENTRE_WIDTHS) + "---|"]
    real = real_takes(data)
    for name, xz in real.items():
        cells = []
        for seconds in CENTRE_WIDTHS:
            radius = np.linalg.norm(sway(xz, FPS, seconds), axis=1)
            cells.append(f"{100 * radius.std():.1f} / {100 * np.percentile(radius, 99):.1f}")
        lines.append(f"| {name} | {len(xz) / FPS:.0f} | " + " | ".join(cells) + f" | {100 * excursion(xz, FPS):.1f} cm |")
    pooled = np.concatenate([np.linalg.norm(sway(xz, FPS, ROOT_SWAY_SECONDS), axis=1) for xz in real.values()])
    lines += ["", f"All takes pooled, sway about the {ROOT_SWAY_SECONDS:g} s centre: radius "
              + ", ".join(f"p{p:g} {100 * np.percentile(pooled, p):.1f} cm" for p in (50, 90, 99, 100)) + "."]

    clips = voice_clips(data)
    folder = Path(tempfile.mkdtemp(prefix="hips-"))
    lines += ["", f"## Generated, {len(clips)} clips of {WINDOW_S:.0f} s of unseen voices", "",
              "| generator | clip (seed) | decoded, before settle_root | CLI BVH |", "|---|---|---|---|"]
    worst = {}
    for kind in ("diffusion", "flow"):
        generator = load_generator(kind)
        for seed, audio in enumerate(clips):
            wav = folder / f"clip{seed}.wav"
            sf.write(str(wav), audio, SAMPLE_RATE)
            before, fps = decoded_without_settling(generator, audio, seed)
            cli, cli_fps = cli_hips(kind, wav, seed, folder)
            a, b = excursion(before, fps), np.linalg.norm(cli - cli[0], axis=1).max()
            worst[kind] = max(worst.get(kind, 0.0), b)
            lines.append(f"| {kind} | {seed} | {100 * a:.1f} cm | {100 * b:.1f} cm |")
            print(lines[-1], flush=True)
    if not args.no_blender:
        hips, fps = addon_hips(folder / "clip0.wav")
        lines += ["", "Add-on, Generate (diffusion, defaults) with Keep Hips Translation on the Rigify meta-rig, "
                  f"clip 0 at {fps:g} fps: the hips bone moves at most "
                  f"{100 * np.linalg.norm(hips - hips[0], axis=1).max():.1f} cm from its first frame."]
        print(lines[-1])
    Path(args.report).write_text("\n".join(lines) + "\n")
    print(f"wrote {args.report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
