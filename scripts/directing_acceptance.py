"""Acceptance of directing (Follow My Keys, Regenerate Range, Energy), measured from outside on the
evaluated pose: `.venv/bin/python scripts/directing_acceptance.py [--generator diffusion flow]
[--voice WAV] [--renders docs/directing] [--report docs/reports/DIRECTING.md]`.

Rigify meta-rig at 30 fps, speech the models never heard (../shared/data/voices), the panel's
defaults (Layer). Keys the left arm at two frames of the rig's own Action, Generates (the same
seed without the keys for comparison), regenerates frames 300-360 (undo brings the take back),
then keys the scene's Energy to 0.2 over frames 450-550. Also checks the edge cases of a new user
(an edited take is kept, the strip's edges, Replace then Layer, two rigs in a dialogue). Prints
each measure against its limit, writes them into the report between its acceptance markers, and
renders front and side views around the keyed pose and the regenerated range, before and after.
"""
import argparse
import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "scripts"))
import body_figures  # noqa: E402
import demo  # noqa: E402

VOICE = REPO.parent / "shared" / "data" / "voices" / "fr_f_fleurs_fr-fr_01.wav"
PACKAGE = "bl_ext.gesture_demo.gesture_addon"
FPS = 30
KEY_FRAMES = (150, 330)            # the second lies inside the regenerated range
KEYED = {"upper_arm.L": (0.9, 0.0, 0.4), "forearm.L": (0.0, 0.0, 0.9)}   # local rotation vectors
RANGE = (300, 360)
UNTOUCHED = (285, 375)            # frames outside this must not move
ENERGY = (450, 550)
ARMS = ("upper_arm.L", "forearm.L", "hand.L", "upper_arm.R", "forearm.R", "hand.R")
MARKERS = ("<!-- acceptance:begin -->", "<!-- acceptance:end -->")


def module(name):
    import importlib

    return importlib.import_module(f"{PACKAGE}.{name}")


def rotation(matrix):
    from scipy.spatial.transform import Rotation

    u, _s, vt = np.linalg.svd(np.asarray(matrix)[:3, :3])
    return Rotation.from_matrix(u @ vt)


def local_rotation(bone):
    """The bone's rotation relative to its parent, from the evaluated pose matrices (its basis
    rotation whatever wrote it)."""
    m, rest = np.array(bone.matrix), np.array(bone.bone.matrix_local)
    if bone.parent is None:
        return rotation(np.linalg.inv(rest) @ m)
    pm, prest = np.array(bone.parent.matrix), np.array(bone.parent.bone.matrix_local)
    return rotation(np.linalg.inv(np.linalg.inv(prest) @ rest) @ np.linalg.inv(pm) @ m)


def sample(scene, rig, frames):
    """Per frame: local and armature-space rotations (xyzw) of every bone, and the hands' world positions."""
    local, world, hands = [], [], []
    for f in frames:
        scene.frame_set(int(f))
        local.append([local_rotation(b).as_quat() for b in rig.pose.bones])
        world.append([rotation(b.matrix).as_quat() for b in rig.pose.bones])
        hands.append([np.array(rig.matrix_world @ rig.pose.bones[n].tail) for n in ("hand.L", "hand.R")])
    return dict(local=np.array(local), world=np.array(world), hands=np.array(hands), frames=np.array(frames))


def angle(a, b):
    """Degrees between quaternion arrays."""
    return np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0)))


def steps(poses, index):
    q = poses["local"][:, index]
    return angle(q[1:], q[:-1])


def setup(generator):
    """A fresh meta-rig scene with the speech, the left arm keyed at KEY_FRAMES (rig's own Action)."""
    import bpy
    from scipy.spatial.transform import Rotation

    scene, rig = demo.new_metarig_scene(fps=FPS)
    demo.build_body(rig)
    strip = module("gesture_addon.compat").new_sound_strip(scene, "speech", str(VOICE), 1, 1)
    scene.frame_start, scene.frame_end = strip.frame_final_start, strip.frame_final_end - 1
    scene.gesture.generator = generator.upper()
    for name, rotvec in KEYED.items():
        bone = rig.pose.bones[name]
        bone.rotation_quaternion = Rotation.from_rotvec(rotvec).as_quat()[[3, 0, 1, 2]]
        for frame in KEY_FRAMES:
            bone.keyframe_insert("rotation_quaternion", frame=frame)
    bpy.ops.ed.undo_push(message="scene")   # the undo system starts here headless
    return scene, rig, strip


def generate(rig, **options):
    import bpy

    if bpy.ops.anim.gesture_generate(armature=rig.name, **options) != {"FINISHED"}:
        raise SystemExit("Generate failed")


def measure_keys(scene, rig, strip, results):
    """Follow My Keys: the keyed poses hit, no snap near a key, the arms still move elsewhere."""
    from scipy.spatial.transform import Rotation

    names = [b.name for b in rig.pose.bones]
    frames = list(range(strip.frame_final_start, strip.frame_final_end))
    generate(rig, follow_keys=False)
    free = sample(scene, rig, frames)
    generate(rig)
    keyed = sample(scene, rig, frames)
    worst_hit = 0.0
    for name, rotvec in KEYED.items():
        target = Rotation.from_rotvec(rotvec).as_quat()
        for frame in KEY_FRAMES:
            worst_hit = max(worst_hit, float(angle(keyed["local"][frame - frames[0], names.index(name)], target)))
    worst_ratio, snap_detail = 0.0, ""
    for name in KEYED:
        s = steps(keyed, names.index(name))
        p99 = np.percentile(s, 99)
        for frame in KEY_FRAMES:
            k = frame - frames[0]
            near = s[max(k - 10, 0):k + 10].max()
            if near / p99 > worst_ratio:
                worst_ratio, snap_detail = near / p99, f"{name} at {frame}: {near:.2f} deg/frame, p99 {p99:.2f}"
    far = np.ones(len(frames) - 1, dtype=bool)
    for frame in KEY_FRAMES:
        far[max(frame - frames[0] - 30, 0):frame - frames[0] + 30] = False
    moving = min(steps(keyed, names.index(n))[far].mean() / steps(free, names.index(n))[far].mean() for n in ARMS)
    results["keys"] = dict(hit=worst_hit, snap=worst_ratio, snap_detail=snap_detail, moving=moving)
    results["naturalness"] = naturalness(free, keyed, frames)
    return free, keyed


def naturalness(free, keyed, frames, fps=FPS):
    """Wrist speed and jerk within 0.5 s of the keys against elsewhere, with and without the keys."""
    near = np.zeros(len(frames), dtype=bool)
    for frame in KEY_FRAMES:
        near[max(frame - frames[0] - fps // 2, 0):frame - frames[0] + fps // 2 + 1] = True
    out = {}
    for label, poses in (("without keys", free), ("with keys", keyed)):
        hands = poses["hands"]
        speed = np.linalg.norm(np.diff(hands, axis=0), axis=-1).mean(axis=1) * fps          # m/s
        jerk = np.linalg.norm(np.diff(hands, 3, axis=0), axis=-1).mean(axis=1) * fps ** 3    # m/s^3
        out[label] = dict(speed_near=speed[near[1:]].mean(), speed_far=speed[~near[1:]].mean(),
                          jerk_near=jerk[near[3:]].mean(), jerk_far=jerk[~near[3:]].mean(),
                          speeds_near=speed[near[1:]], speeds_far=speed[~near[1:]])
    return out


def measure_regenerate(scene, rig, strip, results):
    """Regenerate Range 300-360: outside untouched, inside new, joins smooth, keys held; undo."""
    import bpy
    from scipy.spatial.transform import Rotation

    names = [b.name for b in rig.pose.bones]
    frames = list(range(strip.frame_final_start, strip.frame_final_end))
    keyed = sample(scene, rig, frames)
    bpy.ops.ed.undo_push(message="generated")
    if bpy.ops.anim.gesture_regenerate_range(armature=rig.name, frame_start=RANGE[0], frame_end=RANGE[1]) != {"FINISHED"}:
        raise SystemExit("Regenerate Range failed")
    bpy.ops.ed.undo_push(message="regenerated")   # the step the UI pushes after the operator
    after = sample(scene, rig, frames)
    change = angle(after["world"], keyed["world"]).max(axis=1)
    t = np.array(frames)
    outside = (t < UNTOUCHED[0]) | (t > UNTOUCHED[1])
    inside = (t >= RANGE[0]) & (t <= RANGE[1])
    joins = 0.0
    for name in ARMS:
        s = steps(after, names.index(name))
        p99 = np.percentile(s, 99)
        for edge in RANGE:
            k = edge - frames[0]
            joins = max(joins, s[k - 10:k + 10].max() / p99)
    held = 0.0
    for name, rotvec in KEYED.items():
        target = Rotation.from_rotvec(rotvec).as_quat()
        for frame in KEY_FRAMES:
            held = max(held, float(angle(after["local"][frame - frames[0], names.index(name)], target)))
    changed = t[change > 1e-4]   # more than float rounding
    rig_name, strip_name = rig.name, strip.name
    bpy.ops.ed.undo()   # Python's references to the file's data go with it
    scene = bpy.context.scene
    rig = bpy.data.objects[rig_name]
    strip = next(s for s in module("gesture_addon.compat").all_strips(scene) if s.name == strip_name)
    undone = sample(scene, rig, frames[RANGE[0] - 20:RANGE[1] + 20])
    restored = angle(undone["world"], keyed["world"][RANGE[0] - 20:RANGE[1] + 20]).max()
    results["regenerate"] = dict(outside=float(change[outside].max()), inside=float(change[inside].max()),
                                 joins=joins, held=held, first=int(changed.min()) if len(changed) else None,
                                 last=int(changed.max()) if len(changed) else None, undo=float(restored))
    return scene, rig, strip


def measure_energy(scene, rig, strip, results):
    """Energy keyed to 0.2 over 450-550 against the same take at energy 1."""
    frames = list(range(strip.frame_final_start, strip.frame_final_end))
    generate(rig)
    plain = sample(scene, rig, frames)
    settings = scene.gesture
    for frame, value in ((ENERGY[0] - 10, 1.0), (ENERGY[0], 0.2), (ENERGY[1], 0.2), (ENERGY[1] + 10, 1.0)):
        settings.energy = value
        settings.keyframe_insert("energy", frame=frame)
    generate(rig)
    calm = sample(scene, rig, frames)
    scene.animation_data.action = None
    settings.energy = 1.0

    def speed(poses):
        return np.linalg.norm(np.diff(poses["hands"], axis=0), axis=-1).mean(axis=1)

    t = np.array(frames[1:])
    inside = (t >= ENERGY[0]) & (t <= ENERGY[1])
    outside = (t < ENERGY[0] - 10) | (t > ENERGY[1] + 10)
    results["energy"] = dict(inside=speed(calm)[inside].mean() / speed(plain)[inside].mean(),
                             outside=speed(calm)[outside].mean() / speed(plain)[outside].mean())


def edge_cases(generator, results):
    """Item 5 as a new user meets it: an edited take survives a Generate of two takes, the strip's
    edges hold the take's pose (no bind pose), Replace then Layer plays the user's Action again,
    and a listener between its lines holds a pose."""
    import bpy

    keyframes = module("gesture_addon.keyframes")
    scene, rig = demo.new_metarig_scene(fps=FPS)
    compat = module("gesture_addon.compat")
    strip = compat.new_sound_strip(scene, "speech", str(VOICE), 1, 1)
    scene.gesture.generator = generator.upper()
    generate(rig)
    take = keyframes.playing_take(rig)
    curve = next(c for c in compat.action_fcurves(take) if "forearm.L" in c.data_path)
    curve.keyframe_points[3].co[1] += 0.2          # the user's edit
    edited_name = take.name
    generate(rig, takes=2)
    kept = [a.name for a in bpy.data.actions if a.get(keyframes.TAG_KEPT)]
    results["edited"] = dict(kept=kept, was=edited_name)
    # the edges: a rig with no animation of its own; the arms at the strip's ends and beyond
    bpy.ops.wm.read_homefile(use_empty=True)
    scene, rig = demo.new_metarig_scene(fps=FPS)
    strip = compat.new_sound_strip(scene, "speech", str(VOICE), 1, 20)
    scene.gesture.generator = generator.upper()
    generate(rig)
    first, last = strip.frame_final_start, strip.frame_final_end - 1
    names = [b.name for b in rig.pose.bones]
    poses = sample(scene, rig, [1, first, first + 8, last - 8, last, last + 30])
    arms = [names.index(n) for n in ("upper_arm.L", "upper_arm.R")]
    rest = np.zeros(4)
    rest[3] = 1.0
    edge = max(angle(poses["local"][0, arms], poses["local"][1, arms]).max(),
               angle(poses["local"][-1, arms], poses["local"][-2, arms]).max())
    t_pose = min(angle(poses["local"][:, arms], rest).min(axis=1))
    results["edges"] = dict(hold=float(edge), from_bind=float(t_pose))
    # Replace, then Layer: the user's own animation plays again outside the strip
    bpy.ops.wm.read_homefile(use_empty=True)
    scene, rig = demo.new_metarig_scene(fps=FPS)
    strip = compat.new_sound_strip(scene, "speech", str(VOICE), 1, 100)
    scene.frame_start, scene.frame_end = 1, strip.frame_final_end + 50
    arm = rig.pose.bones["upper_arm.R"]
    for frame, x in ((1, 0.3), (60, -0.4), (strip.frame_final_end + 40, 0.5)):
        arm.rotation_quaternion = (np.cos(x / 2), np.sin(x / 2), 0, 0)
        arm.keyframe_insert("rotation_quaternion", frame=frame)
    own = sample(scene, rig, [30, 60])
    generate(rig, placement="REPLACE")
    generate(rig, placement="LAYER")
    again = sample(scene, rig, [30, 60])
    user = [b.name for b in rig.pose.bones].index("upper_arm.R")
    results["replace_layer"] = dict(difference=float(angle(own["local"][:, user], again["local"][:, user]).max()),
                                    tracks=[(t.name, t.mute) for t in rig.animation_data.nla_tracks])
    # a dialogue: two rigs, two strips; the listener between its lines
    bpy.ops.wm.read_homefile(use_empty=True)
    scene, speaker = demo.new_metarig_scene(fps=FPS)
    bpy.ops.object.armature_human_metarig_add()
    listener = bpy.context.active_object
    a = compat.new_sound_strip(scene, "line 1", str(VOICE), 1, 1)
    a.frame_final_end = 200
    b = compat.new_sound_strip(scene, "line 2", str(VOICE), 2, 200)
    b.frame_final_end = 400
    c = compat.new_sound_strip(scene, "line 3", str(VOICE), 3, 400)
    c.frame_final_end = 600
    scene.gesture.generator = generator.upper()
    for rig, strip in ((speaker, a), (listener, b), (speaker, c)):
        if bpy.ops.anim.gesture_generate(armature=rig.name, strip=strip.name) != {"FINISHED"}:
            raise SystemExit("Generate failed")
    names = [bn.name for bn in listener.pose.bones]
    arms = [names.index(n) for n in ("upper_arm.L", "upper_arm.R")]
    waiting = sample(scene, listener, [50, 150, 450, 550])
    results["dialogue"] = dict(from_bind=float(angle(waiting["local"][:, arms], rest).min()))


def render(scene, rig, frames, label, out, views=body_figures.VIEWS):
    """Workbench renders of `frames`, front and side; returns {(frame, view): image array}."""
    import bpy
    from PIL import Image

    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = 150, 220
    scene.render.resolution_percentage = 100
    if scene.world is None:
        scene.world = bpy.data.worlds.new("Directing")
    scene.world.color = (0.75, 0.75, 0.75)
    scene.display.shading.background_type = "WORLD"
    camera = scene.camera
    if camera is None:
        camera = bpy.data.objects.new("Directing camera", bpy.data.cameras.new("Directing camera"))
        scene.collection.objects.link(camera)
        scene.camera = camera
        camera.data.lens = 50
    heads = np.array([rig.matrix_world @ b.head_local for b in rig.data.bones])
    images = {}
    for frame in frames:
        scene.frame_set(frame)
        for view, offset, rotation_euler in views:
            body_figures.aim(camera, heads, offset, rotation_euler, 1.75)
            path = out / f"_{label}_{frame}_{view}.png"
            scene.render.filepath = str(path)
            bpy.ops.render.render(write_still=True)
            images[(frame, view)] = np.array(Image.open(path).convert("RGB"))
            path.unlink()
    return images


def sheet(rows, frames, path, title):
    """One PNG: a row per (label, images), a column per frame and view."""
    from PIL import Image, ImageDraw

    cells = [(f, v) for f in frames for v in ("front", "side")]
    h, w, _ = rows[0][1][cells[0]].shape
    top, left = 30, 96
    canvas = Image.new("RGB", (left + w * len(cells), top + h * len(rows)), "white")
    draw = ImageDraw.Draw(canvas)
    draw.text((4, 2), title, fill="black")
    for c, (frame, view) in enumerate(cells):
        draw.text((left + c * w + 4, 16), f"frame {frame} {view}", fill="black")
    for r, (label, images) in enumerate(rows):
        draw.text((4, top + r * h + h // 2), label, fill="black")
        for c, cell in enumerate(cells):
            canvas.paste(Image.fromarray(images[cell]), (left + c * w, top + r * h))
    canvas.convert("P", palette=Image.Palette.ADAPTIVE, colors=64).save(path, optimize=True)   # small PNGs


def histogram(nat, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.0))
    bins = np.linspace(0, 1.6, 33)
    for label, style in (("without keys", "-"), ("with keys", "--")):
        entry = nat[label]
        ax.hist(entry["speeds_near"], bins, histtype="step", ls=style, density=True, label=f"{label}, near keys")
        ax.hist(entry["speeds_far"], bins, histtype="step", ls=style, density=True, label=f"{label}, elsewhere")
    ax.set(xlabel="wrist speed (m/s)", ylabel="density", title="wrist speed within 0.5 s of a key and elsewhere")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def table(all_results) -> str:
    lines = ["| measure | limit | " + " | ".join(all_results) + " |", "|---|---|" + "---|" * len(all_results)]

    def row(name, limit, fn):
        lines.append(f"| {name} | {limit} | " + " | ".join(fn(r) for r in all_results.values()) + " |")

    row("keyed pose hit (worst of 2 bones x 2 keys)", "<= 5 deg", lambda r: f"{r['keys']['hit']:.2f} deg")
    row("largest step within 10 frames of a key / bone's p99 step", "<= 1.5", lambda r: f"{r['keys']['snap']:.2f}")
    row("arm movement far from keys / without keys (least arm bone)", "moves", lambda r: f"{r['keys']['moving']:.2f}")
    row("regenerate 300-360: largest change outside 285-375", "<= 0.5 deg", lambda r: f"{r['regenerate']['outside']:.2g} deg")
    row("regenerate: frames that changed (by more than 1e-4 deg)", "within 285-375",
        lambda r: f"{r['regenerate']['first']}-{r['regenerate']['last']}")
    row("regenerate: largest change inside", "changes", lambda r: f"{r['regenerate']['inside']:.1f} deg")
    row("regenerate: largest step near a join / p99 (arms)", "<= 1.5", lambda r: f"{r['regenerate']['joins']:.2f}")
    row("regenerate: keyed poses after (key 330 inside)", "<= 5 deg", lambda r: f"{r['regenerate']['held']:.2f} deg")
    row("undo: largest difference to the take before", "0", lambda r: f"{r['regenerate']['undo']:.2g} deg")
    row("energy 0.2 over 450-550: wrist speed / energy 1", "<= 0.45", lambda r: f"{r['energy']['inside']:.2f}")
    row("energy elsewhere: wrist speed / energy 1", "0.85-1.15", lambda r: f"{r['energy']['outside']:.3f}")
    row("an edited take, then Generate 2 takes", "kept", lambda r: ", ".join(r["edited"]["kept"]) or "LOST")
    row("no animation: arm change from the strip's edge to beyond it", "holds (0)", lambda r: f"{r['edges']['hold']:.2g} deg")
    row("no animation: closest an upper arm comes to the bind pose", "far from 0", lambda r: f"{r['edges']['from_bind']:.1f} deg")
    row("Replace, then Layer: the user's arm outside the strip vs before", "0", lambda r: f"{r['replace_layer']['difference']:.2g} deg")
    row("dialogue: listener's upper arms, closest to the bind pose", "far from 0", lambda r: f"{r['dialogue']['from_bind']:.1f} deg")
    near = []
    for kind, r in all_results.items():
        for label in ("without keys", "with keys"):
            n = r["naturalness"][label]
            near.append(f"| {kind} | {label} | {n['speed_near']:.3f} | {n['speed_far']:.3f} | {n['jerk_near']:.1f} | "
                        f"{n['jerk_far']:.1f} |")
    return "\n".join(lines + ["", "Naturalness (both hands, the same take with and without the keys; near = within "
                                  "0.5 s of a key):", "",
                              "| generator | take | speed near (m/s) | speed elsewhere | jerk near (m/s³) | jerk elsewhere |",
                              "|---|---|---|---|---|---|"] + near)


def main(argv=None) -> int:
    global VOICE
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--generator", nargs="+", default=["diffusion", "flow"], choices=("diffusion", "flow"))
    parser.add_argument("--voice", default=str(VOICE))
    parser.add_argument("--renders", default=str(REPO / "docs" / "directing"))
    parser.add_argument("--report", default=str(REPO / "docs" / "reports" / "DIRECTING.md"))
    args = parser.parse_args(argv)
    VOICE = Path(args.voice)
    if not VOICE.is_file():
        raise SystemExit(f"no speech at {VOICE}: pass --voice")
    os.environ.setdefault("BLENDER_USER_RESOURCES", str(demo.scratch_dir("gesture-directing-user-")))
    out = Path(args.renders)
    out.mkdir(parents=True, exist_ok=True)
    demo.enable_extension()
    all_results = {}
    for number, generator in enumerate(args.generator):
        results = {}
        scene, rig, strip = setup(generator)
        free, keyed = measure_keys(scene, rig, strip, results)
        if number == 0:
            around = [KEY_FRAMES[0] - 10, KEY_FRAMES[0], KEY_FRAMES[0] + 10]
            with_keys = render(scene, rig, around, "keyed", out)
            generate(rig, follow_keys=False)
            without = render(scene, rig, around, "free", out)
            tracks = [t for t in rig.animation_data.nla_tracks if t.name.startswith("Gestures")]
            for track in tracks:   # the rig's own Action alone: the pose it keys
                track.mute = True
            key = render(scene, rig, [KEY_FRAMES[0]], "key", out)
            for track in tracks:
                track.mute = False
            key = {(f, v): key[(KEY_FRAMES[0], v)] for f in around for v in ("front", "side")}
            generate(rig)
            sheet([("the key alone", key), ("without keys", without), ("with keys", with_keys)], around,
                  out / "keyed_pose.png", f"Follow My Keys: left arm keyed at frames {KEY_FRAMES} ({generator})")
            histogram(results["naturalness"], out / "naturalness_speed.png")
        scene, rig, strip = measure_regenerate(scene, rig, strip, results)
        if number == 0:
            import bpy

            frames = [UNTOUCHED[0], RANGE[0], (RANGE[0] + RANGE[1]) // 2, RANGE[1], UNTOUCHED[1]]
            old = render(scene, rig, frames, "old", out)
            bpy.ops.anim.gesture_regenerate_range(armature=rig.name, frame_start=RANGE[0], frame_end=RANGE[1])
            new = render(scene, rig, frames, "new", out)
            sheet([("before", old), ("regenerated", new)], frames, out / "regenerated_range.png",
                  f"Regenerate Range {RANGE[0]}-{RANGE[1]} ({generator}); {UNTOUCHED[0]} and {UNTOUCHED[1]} stay")
        measure_energy(scene, rig, strip, results)
        edge_cases(generator, results)
        all_results[generator] = results
        print(generator, {k: v for k, v in results.items() if k != "naturalness"})
    text = table(all_results)
    print(text)
    report = Path(args.report)
    if report.is_file() and all(m in report.read_text() for m in MARKERS):
        content = report.read_text()
        head, rest = content.split(MARKERS[0], 1)
        _old, tail = rest.split(MARKERS[1], 1)
        report.write_text(f"{head}{MARKERS[0]}\n{text}\n{MARKERS[1]}{tail}")
        print(f"wrote the measures into {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
