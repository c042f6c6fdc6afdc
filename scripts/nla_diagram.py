"""docs/addon_nla_stack.png: the NLA stack Generate leaves on a rig with its own animation, drawn
from the real tracks (`.venv/bin/python scripts/nla_diagram.py`).

A Rigify meta-rig whose left leg and left arm an animator keyed (frames 1-420), the bundled speech
sample as a sound strip at frame 40, Generate with the bundled diffusion model, 3 takes, seed 0.
Each bar is an NLA strip with its frame range, muted strips hatched, blend in/out as ramps.
"""
import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "scripts"))


def animated_scene(demo):
    import bpy
    import math

    scene, rig = demo.new_metarig_scene(fps=24)
    scene.frame_start, scene.frame_end = 1, 420
    for frame, angle in ((1, 0.0), (100, 0.6), (200, 0.1), (300, 0.6), (420, 0.0)):
        for name, axis in (("thigh.L", 0), ("shin.L", 0), ("upper_arm.L", 2)):
            bone = rig.pose.bones[name]
            bone.rotation_mode = "XYZ"
            bone.rotation_euler[axis] = angle if name != "upper_arm.L" else -math.pi / 3 + angle
            bone.keyframe_insert("rotation_euler", frame=frame)
    rig.animation_data.action.name = "Walk cycle (user)"
    return scene, rig


def draw(anim, scene, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon, Rectangle

    tracks = list(anim.nla_tracks)
    fig, ax = plt.subplots(figsize=(10, 0.6 * len(tracks) + 1.2))
    for row, track in enumerate(tracks):
        for strip in track.strips:
            start, end = strip.frame_start, strip.frame_end
            muted = strip.mute or track.mute
            colour = "#bbbbbb" if muted else ("#e0a040" if "Gestures" in track.name else "#6a9fd8")
            if "Gestures: pose" == track.name:
                colour = "#9bc48a"
            ramp_in, ramp_out = strip.blend_in, strip.blend_out
            shape = [(start, row - 0.35), (start + ramp_in, row + 0.35), (end - ramp_out, row + 0.35),
                     (end, row - 0.35)]
            ax.add_patch(Polygon(shape, closed=True, facecolor=colour, edgecolor="black",
                                 hatch="//" if muted else None, lw=0.8))
            label = f"{strip.name}" + ("  (muted)" if muted else "") + f"  [{start:.0f}-{end:.0f}]"
            if strip.extrapolation == "HOLD":
                label += "  hold"
            ax.text(max(start, scene.frame_start) + 2, row, label, va="center", fontsize=8)
        ax.text(-4, row, track.name, va="center", ha="right", fontsize=9)
    ax.add_patch(Rectangle((scene.frame_start, -0.6), scene.frame_end - scene.frame_start, len(tracks) + 0.2,
                           fill=False, ls=":", lw=0.8))
    ax.set_xlim(scene.frame_start - 2, scene.frame_end + 5)
    ax.set_ylim(-0.7, len(tracks) - 0.3)
    ax.set_yticks([])
    ax.set_xlabel("scene frame (the dotted box is the scene range; NLA evaluates bottom to top)")
    ax.set_title("NLA stack after Generate (Layer placement, 3 takes): the rig's own Action below, "
                 "the gestures above", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main():
    import demo  # no bpy: Blender's user folder is set first
    os.environ.setdefault("BLENDER_USER_RESOURCES", str(demo.scratch_dir("gesture-diagram-user-")))
    import bpy

    module = demo.enable_extension()
    compat = __import__(f"{module.__name__}.gesture_addon.compat", fromlist=["compat"])
    scene, rig = animated_scene(demo)
    compat.new_sound_strip(scene, "speech", str(demo.SAMPLE), 1, 40)
    result = bpy.ops.anim.gesture_generate(armature=rig.name, takes=3, seed=0)
    if result != {"FINISHED"}:
        return 1
    out = REPO / "docs" / "addon_nla_stack.png"
    draw(rig.animation_data, scene, out)
    print(f"wrote {out}: tracks {[t.name for t in rig.animation_data.nla_tracks]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
