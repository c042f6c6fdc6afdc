"""Real capture and both generators side by side on the LaForge character:
`.venv/bin/python scripts/side_by_side.py [--out docs/side_by_side] [--seconds 4]`.

Needs ../shared/data (the ZEGGS take 067_Speech_2_x_1_0 .bvh + .wav and the LaForge FBX). Three
copies of the LaForge character stand side by side in one scene, on one sound strip holding the
take's speech around the span with the most arm motion in the real take (the span plus
`--context` seconds each side, so that the generators start before it):
- "real capture": the take's own motion (core.motion.zeggs.read_zeggs_bvh), put onto the rig by the
  add-on's own path for a whole body: gesture_addon.generate.prepare (the auto-detected bone
  mapping, the panel's defaults: feet planted, in place), gesture_addon.job.take_channels
  (core.rig.transfer.body_on_rig) and gesture_addon.generate.finish (the keys, on an NLA track);
- "diffusion", "flow": Generate (bpy.ops.anim.gesture_generate, the panel's defaults and the
  shipped checkpoints, seed 0) on the same strip.
Writes, in --out (Workbench, orthographic front views): strip.png (the span at 10 fps, a row of
10 frames per source for each second, hips up), hands.png (each hand close up, the camera
following it, at the fastest second of each take: a row per source), side_by_side.mp4 (the whole
strip with its sound, H.264 + AAC, 320 px high), frame.png (the video's frame mid-span) and
run.txt (the span, the checkpoints' digests, the wrists' speeds on the rig).
Prints the span and what it wrote.
"""
import argparse
import importlib
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "scripts"))
import body_figures  # noqa: E402
import demo  # noqa: E402

ZEGGS = REPO.parent / "shared" / "data" / "zeggs"
TAKE = ZEGGS / "067_Speech_2_x_1_0"
FPS = 30                 # the scene's (and the BVH's) frame rate
STRIP_FPS = 10           # frames per second in the strips
SOURCES = (("real", "real capture"), ("diffusion", "diffusion"), ("flow", "flow"))
MIN_SPACING = 1.2        # metres between the characters at least (wider when the hands reach further)
ARM_JOINTS = ("RightForeArm", "RightHand", "LeftForeArm", "LeftHand")
VIDEO_HEIGHT = 320
CELL_HEIGHT = 176        # pixels of one character's cell in strip.png (its width: as far as the hands reach)
HAND_CELL = (240, 120)   # one frame of hands.png: the right hand, then the left
HAND_SIZE = 0.3          # metres across each hand's close-up


def required_files() -> list:
    return [TAKE.with_suffix(".bvh"), TAKE.with_suffix(".wav"), body_figures.LAFORGE]


def check_data() -> None:
    missing = [str(p) for p in required_files() if not p.exists()]
    if missing:
        raise SystemExit("error: this script needs the ZEGGS data in ../shared/data (docs/DATA.md); "
                         "missing: " + ", ".join(missing))


# --- the span -----------------------------------------------------------------------------------

def arm_speed(motion, core) -> np.ndarray:
    """(T - 1,) summed speed (m/s) of the forearms and wrists in the hips' frame: the arms' own
    motion, not the body's turning or stepping."""
    skeleton = importlib.import_module(f"{core}.motion.skeleton")
    rotations = importlib.import_module(f"{core}.motion.rotations")
    positions, quats = skeleton.fk(motion)
    names = motion.skeleton.names
    hips = names.index("Hips")
    frame = rotations.quat_to_matrix(quats[:, hips])            # local -> global
    joints = [names.index(j) for j in ARM_JOINTS]
    local = np.einsum("tji,tkj->tki", frame, positions[:, joints] - positions[:, hips:hips + 1])
    return np.linalg.norm(np.diff(local, axis=0), axis=-1).sum(axis=1) * motion.fps


def busiest_span(speed: np.ndarray, fps: float, seconds: float) -> tuple:
    """(start in seconds, on a 0.1 s grid; mean arm speed) of the `seconds` with the most arm motion."""
    window = int(round(seconds * fps))
    mean = np.convolve(speed, np.ones(window) / window, mode="valid")
    starts = np.arange(0, len(mean), int(round(fps / 10)))          # 0.1 s steps
    best = starts[int(np.argmax(mean[starts]))]
    return best / fps, float(mean[best])


def fastest_second(positions: np.ndarray, fps: float) -> int:
    """First frame of the second in which both hands together move the most ((T, 2, 3) positions)."""
    speed = np.linalg.norm(np.diff(positions, axis=0), axis=-1).sum(axis=1)
    window = int(round(fps))
    return int(np.argmax(np.convolve(speed, np.ones(window), mode="valid")))


def hand_measures(hands: np.ndarray, fps: float) -> dict:
    """Wrist speeds (m/s) of (T, 2, 3) world positions: mean, 99th percentile and maximum over both
    hands, and the share of the wrist speed's power (mean removed) in the 3-6 Hz band."""
    speed = np.linalg.norm(np.diff(hands, axis=0), axis=-1) * fps          # (T - 1, 2)
    power = np.abs(np.fft.rfft(speed - speed.mean(axis=0), axis=0)) ** 2
    hz = np.fft.rfftfreq(len(speed), 1 / fps)
    band = power[(hz >= 3) & (hz <= 6)].sum() / max(power[1:].sum(), 1e-12)
    return dict(mean=float(speed.mean()), p99=float(np.percentile(speed, 99)), max=float(speed.max()),
                band=float(band))


def digest(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()[:12] if path.exists() else "absent"


# --- the scene ----------------------------------------------------------------------------------

def import_character(scene, name: str, x: float):
    """One LaForge copy: its armature renamed `name`, moved `x` metres along the row."""
    import bpy

    before = set(bpy.data.objects)
    bpy.ops.import_scene.fbx(filepath=str(body_figures.LAFORGE))
    new = [o for o in bpy.data.objects if o not in before]
    rig = next(o for o in new if o.type == "ARMATURE")
    rig.name = name
    top = rig
    while top.parent is not None:
        top = top.parent
    top.location.x += x
    bpy.context.view_layer.update()
    return rig, top, [o for o in new if o.type == "MESH"]


def real_onto_rig(context, rig, strip, motion, first: int) -> None:
    """The real take from BVH frame `first` on, through the add-on's own whole-body path."""
    gen = importlib.import_module(f"{body_figures.PACKAGE}.gesture_addon.generate")
    job_module = importlib.import_module(f"{body_figures.PACKAGE}.gesture_addon.job")
    prepared = gen.prepare(context, gen.Request(strip=strip.name, armature=rig.name))
    job = prepared.job
    frames = int(np.ceil(job.frame_count * motion.fps / job.scene_fps)) + 2
    part = motion.slice(first, min(first + frames, motion.num_frames))
    channels = job_module.take_channels(job, part)
    gen.finish(prepared, [job_module.TakeResult(channels, part, seed=0)])


def label(scene, text: str, x: float, z: float):
    import bpy

    curve = bpy.data.curves.new(text, "FONT")
    curve.body, curve.align_x, curve.size = text, "CENTER", 0.16
    obj = bpy.data.objects.new(f"label {text}", curve)
    scene.collection.objects.link(obj)
    obj.location, obj.rotation_euler = (x, 0.0, z), (1.5708, 0.0, 0.0)
    material = bpy.data.materials.new(f"label {text}")
    material.diffuse_color = (0.05, 0.05, 0.05, 1.0)
    curve.materials.append(material)
    return obj


def ortho_camera(scene, name: str):
    import bpy

    camera = bpy.data.objects.new(name, bpy.data.cameras.new(name))
    scene.collection.objects.link(camera)
    camera.data.type = "ORTHO"
    camera.rotation_euler = (1.5708, 0.0, 0.0)   # looking along +y at the characters' fronts
    return camera


def frame_box(scene, camera, low, high, pixels):
    """Point the front camera at the box [low, high] (x, z) and set the resolution to `pixels`."""
    width, height = pixels
    centre = (np.asarray(low) + np.asarray(high)) / 2
    camera.location = (float(centre[0]), -10.0, float(centre[1]))
    camera.data.ortho_scale = float(max(high[0] - low[0], (high[1] - low[1]) * width / height))
    camera.data.clip_end = 30.0
    scene.camera = camera
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100


def render_still(scene, frame: int, path: Path):
    import bpy

    scene.frame_set(frame)
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)


# --- the pictures ------------------------------------------------------------------------------

def font(size):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:        # Pillow < 10.1
        return ImageFont.load_default()


def write_strip(stills, cell, span_start: float, seconds: int, path: Path):
    """stills: [PIL image of the three characters side by side, each `cell` (w, h) pixels] per strip frame."""
    from PIL import Image, ImageDraw

    per_row = STRIP_FPS
    left, top, gap = 120, 22, 8
    rows = seconds * len(SOURCES)
    width = left + per_row * cell[0]
    height = top + rows * cell[1] + (seconds - 1) * gap
    sheet = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(sheet)
    for column in range(per_row):
        draw.text((left + column * cell[0] + 4, 4), f"+{column / STRIP_FPS:.1f} s", fill="black", font=font(13))
    for k, still in enumerate(stills):
        second, column = divmod(k, per_row)
        for s, (_, name) in enumerate(SOURCES):
            y = top + (second * len(SOURCES) + s) * cell[1] + second * gap
            piece = still.crop((s * cell[0], 0, (s + 1) * cell[0], cell[1]))
            sheet.paste(piece, (left + column * cell[0], y))
            if column == 0:
                draw.text((6, y + cell[1] // 2 - 16), name, fill="black", font=font(14))
                draw.text((6, y + cell[1] // 2 + 2), f"{span_start + second:.1f} s", fill="dimgray", font=font(13))
    sheet.save(path, optimize=True)


def write_hands(rows, path: Path):
    """rows: [(label, first second, [PIL images, HAND_CELL])]."""
    from PIL import Image, ImageDraw

    left, top = 150, 22
    sheet = Image.new("RGB", (left + STRIP_FPS * HAND_CELL[0], top + len(rows) * HAND_CELL[1]), "white")
    draw = ImageDraw.Draw(sheet)
    draw.text((6, 4), "right | left hand", fill="black", font=font(13))
    for column in range(STRIP_FPS):
        draw.text((left + column * HAND_CELL[0] + 4, 4), f"+{column / STRIP_FPS:.1f} s", fill="black", font=font(13))
    for r, (name, second, images) in enumerate(rows):
        y = top + r * HAND_CELL[1]
        draw.text((6, y + HAND_CELL[1] // 2 - 16), name, fill="black", font=font(14))
        draw.text((6, y + HAND_CELL[1] // 2 + 2), f"from {second:.1f} s", fill="dimgray", font=font(13))
        for column, image in enumerate(images):
            sheet.paste(image, (left + column * HAND_CELL[0], y))
    sheet.save(path, optimize=True)


# --- main ---------------------------------------------------------------------------------------

def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(REPO / "docs" / "side_by_side"))
    parser.add_argument("--seconds", type=int, default=4, help="length of the span in the strip (whole seconds)")
    parser.add_argument("--context", type=float, default=3.0,
                        help="seconds of the take's speech before and after the span (generated and in the video)")
    parser.add_argument("--start", type=float, default=None, help="span start in seconds (default: most arm motion)")
    args = parser.parse_args(argv)
    check_data()
    started = time.perf_counter()
    os.environ.setdefault("BLENDER_USER_RESOURCES", str(demo.scratch_dir("gesture-side-user-")))
    import bpy
    import soundfile
    from mathutils import Vector
    from PIL import Image

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scratch = demo.scratch_dir("gesture-side-")
    demo.enable_extension()
    core = f"{body_figures.PACKAGE}.core"
    zeggs = importlib.import_module(f"{core}.motion.zeggs")
    audio_module = importlib.import_module(f"{core}.speech.audio")

    real = zeggs.read_zeggs_bvh(TAKE.with_suffix(".bvh"))
    if abs(real.fps - FPS) > 1e-6:
        real = real.resample(FPS)
    if args.start is None:
        span_start, span_speed = busiest_span(arm_speed(real, core), FPS, args.seconds)
    else:
        span_start, span_speed = args.start, float("nan")
    audio = audio_module.load_audio(str(TAKE.with_suffix(".wav")))
    duration = min(len(audio) / audio_module.SAMPLE_RATE, real.num_frames / FPS)
    if span_start + args.seconds > duration:
        raise SystemExit(f"error: the span {span_start}-{span_start + args.seconds} s lies beyond the take ({duration:.1f} s)")
    clip_start = max(0.0, round((span_start - args.context) * FPS) / FPS)
    clip_end = min(duration, span_start + args.seconds + args.context)
    print(f"span: {span_start:.1f}-{span_start + args.seconds:.1f} s of {TAKE.name} (mean forearm + wrist speed "
          f"{span_speed:.2f} m/s, summed over the four joints); generated and in the video: "
          f"{clip_start:.1f}-{clip_end:.1f} s")
    # the speech of that stretch, sample for sample, as the sound strip's file
    speech = scratch / f"{TAKE.name}_{clip_start:.1f}-{clip_end:.1f}.wav"
    rate = audio_module.SAMPLE_RATE
    soundfile.write(str(speech), audio[int(round(clip_start * rate)):int(round(clip_end * rate))], rate)

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    rigs, tops, meshes, labels = {}, {}, {}, {}
    for k, (key, name) in enumerate(SOURCES):
        rigs[key], tops[key], meshes[key] = import_character(scene, key, (k - 1) * MIN_SPACING)
    # after the imports: the FBX importer sets the scene's frame rate to the file's (24 fps)
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    compat = importlib.import_module(f"{body_figures.PACKAGE}.gesture_addon.compat")
    strip = compat.new_sound_strip(scene, "speech", str(speech), 1, 1)
    scene.frame_start, scene.frame_end = strip.frame_final_start, strip.frame_final_end - 1
    expected = int(round((clip_end - clip_start) * FPS))
    if abs(strip.frame_final_duration - expected) > 1:
        raise SystemExit(f"error: the sound strip spans {strip.frame_final_duration} frames, not {expected} at {FPS} fps")
    t0 = time.perf_counter()
    real_onto_rig(bpy.context, rigs["real"], strip, real, int(round(clip_start * FPS)))
    for key in ("diffusion", "flow"):
        body_figures.generate(scene, rigs[key], key.upper(), strip=strip)
    print(f"real take transferred, both generated ({time.perf_counter() - t0:.1f} s)")

    gen = importlib.import_module(f"{body_figures.PACKAGE}.gesture_addon.generate")
    rig_module = importlib.import_module(f"{body_figures.PACKAGE}.gesture_addon.rig")
    mapping = rig_module.mapping_for(rigs["real"], gen.model_skeleton())
    frames = list(range(scene.frame_start, scene.frame_end + 1))
    bones = [mapping[j] for j in ("Hips", "Head", "RightHand", "LeftHand", "RightHandMiddle1", "LeftHandMiddle1")]
    tracks = {key: body_figures.track(scene, rig, bones, frames) for key, rig in rigs.items()}
    # far enough apart that no hand reaches into a neighbour's picture (fingers: 0.25 m past the wrist)
    reach = max(float(np.abs(tracks[key][:, 2:4, 0] - tracks[key][:, :1, 0]).max()) for key in rigs)
    half = max(MIN_SPACING / 2, reach + 0.25)
    spacing = 2 * half
    for k, key in enumerate(rigs):
        shift = (k - 1) * (spacing - MIN_SPACING)
        tops[key].location.x += shift
        tracks[key][..., 0] += shift
    bpy.context.view_layer.update()
    heads = np.concatenate([tracks[key][:, 1] for key in rigs])
    hips = np.concatenate([tracks[key][:, 0] for key in rigs])
    floor = min((m.matrix_world @ Vector(c)).z for m in meshes["real"] for c in m.bound_box)
    top = float(heads[:, 2].max()) + 0.25

    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.film_transparent = False
    if scene.world is None:
        scene.world = bpy.data.worlds.new("World")
    scene.world.color = (1.0, 1.0, 1.0)
    scene.view_settings.view_transform = "Standard"   # white stays white
    camera = ortho_camera(scene, "side by side")
    first = scene.frame_start + int(round((span_start - clip_start) * FPS))
    step = FPS // STRIP_FPS
    strip_frames = [first + step * k for k in range(args.seconds * STRIP_FPS)]

    # strip.png: hips up (from 0.25 m below the lowest hips to above the highest head)
    low = (-1.5 * spacing, float(hips[:, 2].min()) - 0.25)
    high = (1.5 * spacing, top)
    cell = (int(round(CELL_HEIGHT * spacing / (high[1] - low[1]))), CELL_HEIGHT)
    frame_box(scene, camera, low, high, (3 * cell[0], cell[1]))
    stills = []
    for frame in strip_frames:
        path = scratch / f"strip_{frame:04d}.png"
        render_still(scene, frame, path)
        stills.append(Image.open(path).convert("RGB"))
    write_strip(stills, cell, span_start, args.seconds, out / "strip.png")
    print(f"wrote {out / 'strip.png'} ({len(stills)} frames)")

    # hands.png: each hand close up (the camera follows it) at the fastest second of each take
    rows = []
    for key in ("real", "diffusion", "flow"):
        start = fastest_second(tracks[key][:, 2:4], FPS)
        images = []
        for k in range(STRIP_FPS):
            frame = start + step * k
            pair = Image.new("RGB", HAND_CELL, "white")
            for side in range(2):   # the right hand (the picture's left), then the left hand
                centre = tracks[key][frame, 4 + side, [0, 2]]
                frame_box(scene, camera, centre - HAND_SIZE / 2, centre + HAND_SIZE / 2,
                          (HAND_CELL[0] // 2, HAND_CELL[1]))
                path = scratch / f"hands_{key}_{k:02d}_{side}.png"
                render_still(scene, frames[frame], path)
                pair.paste(Image.open(path).convert("RGB"), (side * HAND_CELL[0] // 2, 0))
            pair.paste((255, 255, 255), (HAND_CELL[0] // 2 - 1, 0, HAND_CELL[0] // 2 + 1, HAND_CELL[1]))
            images.append(pair)
        rows.append((SOURCES[[k for k, _ in SOURCES].index(key)][1], clip_start + start / FPS, images))
        print(f"{key}: fastest second of the hands from {clip_start + start / FPS:.1f} s")
    write_hands(rows, out / "hands.png")
    print(f"wrote {out / 'hands.png'}")
    # what was made, and from what (the checkpoints change: rerun this script after a retraining)
    lines = [f"made by scripts/side_by_side.py on {time.strftime('%Y-%m-%d %H:%M')}",
             f"take {TAKE.name}; span {span_start:.1f}-{span_start + args.seconds:.1f} s; generated and in the "
             f"video {clip_start:.1f}-{clip_end:.1f} s; {FPS} fps; seed 0, the panel's defaults",
             f"checkpoints (sha256, first 12): diffusion {digest(REPO / 'checkpoints/diffusion/model.safetensors')}, "
             f"flow {digest(REPO / 'checkpoints/flow/model.safetensors')}, "
             f"body {digest(REPO / 'checkpoints/body/body_model.json')}",
             "fastest second of the hands: " + ", ".join(f"{name} from {second:.1f} s" for name, second, _ in rows),
             f"wrists on the rig over {clip_start:.1f}-{clip_end:.1f} s (m/s; 3-6 Hz: share of the wrist speed's power):"]
    for key, name in SOURCES:
        m = hand_measures(tracks[key][:, 2:4], FPS)
        lines.append(f"  {name:13s} mean {m['mean']:.2f}  p99 {m['p99']:.2f}  max {m['max']:.2f}  3-6 Hz {m['band']:.2f}")
    (out / "run.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))

    # side_by_side.mp4: the whole strip with the sound, the three labelled
    for k, (key, name) in enumerate(SOURCES):
        labels[key] = label(scene, name, (k - 1) * spacing, floor - 0.2)
    height = VIDEO_HEIGHT
    low, high = (-1.5 * spacing, floor - 0.25), (1.5 * spacing, top)
    width = int(round(height * (high[0] - low[0]) / (high[1] - low[1]) / 2)) * 2
    frame_box(scene, camera, low, high, (width, height))
    middle = first + args.seconds * FPS // 2
    render_still(scene, middle, out / "frame.png")   # one frame of the video, mid-span
    render = scene.render
    compat.use_mp4_video(render)
    render.ffmpeg.constant_rate_factor = "MEDIUM"
    render.use_sequencer = False   # the picture is the 3D scene; the strip's sound is mixed in
    render.filepath = str(out / "side_by_side.mp4")
    render.use_file_extension = False
    bpy.ops.render.render(animation=True)
    video = out / "side_by_side.mp4"
    if not video.is_file() or video.stat().st_size == 0:
        raise SystemExit(f"error: the render wrote no video at {video}")
    print(f"wrote {video} ({width}x{height}, {len(frames)} frames, {video.stat().st_size / 1e6:.2f} MB)")
    print(f"total {time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
