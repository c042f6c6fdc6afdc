"""Figures of the default Generate result (whole body, planted feet):
`.venv/bin/python scripts/body_figures.py [--out docs/body]`.

On the demo rig (Rigify meta-rig with the demo's capsule body) and, when ../shared/data is there,
the ZEGGS LaForge FBX character: Generate with the default settings on the bundled speech sample,
render front and side views at rest, at the most animated frame and in a pause (Workbench), and
plot the ankles' and hips' positions over the clip from the evaluated pose. Prints the measures.
"""
import argparse
import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "scripts"))
import demo  # noqa: E402

LAFORGE = REPO.parent / "shared" / "data" / "zeggs" / "characters" / "LaForgeMale.fbx"
RESOLUTION = (240, 320)
PACKAGE = "bl_ext.gesture_demo.gesture_addon"   # where demo.enable_extension installs the add-on


def _world(rig, bone):
    return np.array(rig.matrix_world @ rig.pose.bones[bone].head)


def generate(scene, rig, generator="DIFFUSION", sound=None, strip=None):
    """Generate with the panel's defaults (and `generator`) on the speech sample (or the file
    `sound`), in a new sound strip from frame 1 (or on the existing `strip`); returns the strip."""
    import importlib

    import bpy

    compat = importlib.import_module(f"{PACKAGE}.gesture_addon.compat")
    if strip is None:
        strip = compat.new_sound_strip(scene, "speech", str(sound or demo.SAMPLE), 1, 1)
    scene.frame_start, scene.frame_end = strip.frame_final_start, strip.frame_final_end - 1
    scene.gesture.generator = generator
    if bpy.ops.anim.gesture_generate(armature=rig.name, strip=strip.name) != {"FINISHED"}:
        raise SystemExit("Generate failed")
    return strip


def track(scene, rig, bones, frames):
    """World positions (frames, bones, 3) of the bones' heads in the evaluated pose."""
    out = []
    for f in frames:
        scene.frame_set(f)
        out.append([_world(rig, b) for b in bones])
    return np.array(out)


VIEWS = (("front", (0, -1, 0), (1.5708, 0, 0)), ("side", (1, 0, 0), (1.5708, 0, 1.5708)))


def aim(camera, heads, offset, rotation, distance: float) -> None:
    """The camera `distance` rig heights from the rig (its bones' heads (N, 3)) along the horizontal
    `offset`, level with the middle of its height, turned by `rotation` (Euler, radians)."""
    height, centre = float(np.ptp(heads[:, 2])), heads.mean(axis=0)
    camera.location = (centre[0] + offset[0] * distance * height, centre[1] + offset[1] * distance * height,
                       heads[:, 2].min() + 0.5 * height)
    camera.rotation_euler = rotation


def render_views(scene, rig, name, frames, out):
    """Front and side renders at each of `frames` ({label: scene frame or None for the rest pose})."""
    import bpy

    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = RESOLUTION
    scene.render.film_transparent = False
    camera = bpy.data.objects.new("Figure camera", bpy.data.cameras.new("Figure camera"))
    scene.collection.objects.link(camera)
    scene.camera = camera
    camera.data.lens = 50
    heads = np.array([rig.matrix_world @ b.head_local for b in rig.data.bones])
    written = []
    for label, frame in frames.items():
        if frame is None:  # the rest pose: no Action for a moment
            action, rig.animation_data.action = rig.animation_data.action, None
            for bone in rig.pose.bones:
                bone.matrix_basis.identity()
            bpy.context.view_layer.update()
        else:
            scene.frame_set(frame)
        for view, offset, rotation in VIEWS:
            aim(camera, heads, offset, rotation, 2.0)
            path = out / f"{name}_{label}_{view}.png"
            scene.render.filepath = str(path)
            bpy.ops.render.render(write_still=True)
            written.append(path)
        if frame is None:
            rig.animation_data.action = action
    return written


def figures(scene, rig, name, out, plot=False, generator="DIFFUSION"):
    from importlib import import_module

    rig_module = import_module(f"{PACKAGE}.gesture_addon.rig")
    legs = import_module(f"{PACKAGE}.core.rig.legs")
    gen = import_module(f"{PACKAGE}.gesture_addon.generate")
    strip = generate(scene, rig, generator)
    mapping = rig_module.mapping_for(rig, gen.model_skeleton())
    skeleton = rig_module.export_rest(rig).skeleton()
    found = legs.find_legs(skeleton)
    feet = [skeleton.names[leg.foot] for leg in found]
    frames = list(range(strip.frame_final_start, strip.frame_final_end))
    positions = track(scene, rig, [mapping["Hips"]] + feet, frames)
    hips, ankles = positions[:, 0], positions[:, 1:]
    fps = scene.render.fps / scene.render.fps_base
    ankle_move = np.linalg.norm(ankles - ankles[:1], axis=-1).max()
    vertical = np.ptp(ankles[..., 2], axis=0).max()
    drift = np.linalg.norm((hips - hips[:1])[:, :2], axis=-1).max()
    print(f"{name}: ankles move {100 * ankle_move:.2f} cm at most ({100 * vertical:.2f} cm vertically), "
          f"hips drift {100 * drift:.2f} cm horizontally over {len(frames) / fps:.1f} s")
    # the most animated frame and the stillest one (speed of the hands)
    hands = track(scene, rig, [mapping["RightHand"], mapping["LeftHand"]], frames)
    speed = np.linalg.norm(np.diff(hands, axis=0), axis=-1).sum(axis=1)
    speed = np.convolve(speed, np.ones(5) / 5, mode="same")
    margin = min(10, len(speed) // 4)
    busy = frames[int(np.argmax(speed[margin:-margin])) + margin]
    still = frames[int(np.argmin(speed[margin:-margin])) + margin]
    render_views(scene, rig, name, {"rest": None, "gesture": busy, "pause": still}, out)
    if plot:
        import bpy
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        # the same take with the legs following the hips, for comparison
        scene.gesture.legs = "FOLLOW"
        assert bpy.ops.anim.gesture_generate(armature=rig.name) == {"FINISHED"}
        swinging = track(scene, rig, feet, frames)
        scene.gesture.legs = "PLANTED"
        t = (np.array(frames) - frames[0]) / fps
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.2), sharex=True)
        for k, foot in enumerate(feet):
            axes[0].plot(t, 100 * np.linalg.norm(ankles[:, k] - ankles[0, k], axis=-1), label=f"{foot}, Planted")
            axes[0].plot(t, 100 * np.linalg.norm(swinging[:, k] - swinging[0, k], axis=-1), "--",
                         label=f"{foot}, Follow Hips")
        axes[0].axhline(1.0, color="grey", lw=0.8, ls=":")
        axes[0].set(title="ankle distance from the first frame", xlabel="s", ylabel="cm")
        for axis, label in ((0, "x (side)"), (1, "y (front)"), (2, "z (height)")):
            axes[1].plot(t, 100 * (hips[:, axis] - hips[0, axis]), label=f"hips {label}")
        axes[1].set(title="hips since the first frame (In Place)", xlabel="s", ylabel="cm")
        for ax in axes:
            ax.legend(fontsize=6)
            ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / f"{name}_feet_and_hips.png", dpi=90)
        plt.close(fig)
    return dict(ankle_cm=100 * ankle_move, vertical_cm=100 * vertical, drift_cm=100 * drift)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(REPO / "docs" / "body"))
    parser.add_argument("--generator", default="diffusion", choices=("diffusion", "flow"))
    args = parser.parse_args(argv)
    os.environ.setdefault("BLENDER_USER_RESOURCES", str(demo.scratch_dir("gesture-figures-user-")))
    import bpy

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    demo.enable_extension()
    scene, rig = demo.new_metarig_scene(fps=25)
    demo.build_body(rig)
    kind = args.generator.upper()
    figures(scene, rig, "metarig", out, plot=True, generator=kind)
    if LAFORGE.exists():
        bpy.ops.wm.read_homefile(use_empty=True)
        scene = bpy.context.scene
        scene.render.fps, scene.render.fps_base = 25, 1.0
        bpy.ops.import_scene.fbx(filepath=str(LAFORGE))
        rig = next(o for o in scene.objects if o.type == "ARMATURE")
        figures(scene, rig, "laforge", out, generator=kind)
    else:
        print(f"skipped the LaForge character: {LAFORGE} is absent")
    return 0


if __name__ == "__main__":
    sys.exit(main())
