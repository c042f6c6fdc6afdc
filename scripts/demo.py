"""The README's demo: `.venv/bin/python scripts/demo.py [--out out] [--generator diffusion|flow]`.

Builds a humanoid (Blender's Rigify Human meta-rig with a simple capsule body skinned to it),
loads the bundled speech sample (assets/speech_sample.wav) into a sound strip, generates gestures
with the default generator, saves out/demo.blend and renders out/demo.mp4 (Workbench, H.264 +
AAC with the speech). Prints what it did; exit code 0 on success.
"""
import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

_SCRATCH = []   # this process's temporary folders: removed when it exits

REPO = Path(__file__).resolve().parent.parent
SAMPLE = REPO / "assets" / "speech_sample.wav"
PACKAGE_FILES = ("__init__.py", "blender_manifest.toml", "core", "gesture_addon", "operators", "ui", "assets")


def scratch_dir(prefix: str) -> Path:
    """A temporary folder that goes when this process exits (Blender's user folder, the copy of
    the extension, a WAV): runs leave nothing behind in /tmp."""
    folder = tempfile.TemporaryDirectory(prefix=prefix)
    _SCRATCH.append(folder)
    return Path(folder.name)


def enable_extension(root: Path | None = None, repository: str = "gesture_demo"):
    """Install the working tree as an extension in a private repository (`root`, else a scratch
    folder; an isolated Blender user folder) and enable it as bl_ext.<repository>.gesture_addon,
    as the packaged zip would be. Returns the add-on's module."""
    import importlib

    import bpy

    root = root or scratch_dir("gesture-demo-ext-")
    target = root / "gesture_addon"
    target.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in PACKAGE_FILES:
        source = REPO / name
        if source.is_dir():
            shutil.copytree(source, target / name, ignore=ignore)
        elif source.exists():
            shutil.copy2(source, target / name)
    if (REPO / "checkpoints").is_dir():
        os.symlink(REPO / "checkpoints", target / "checkpoints")
    repo = bpy.context.preferences.extensions.repos.new(name=repository, module=repository,
                                                        custom_directory=str(root))
    repo.use_custom_directory = True
    module = f"bl_ext.{repository}.gesture_addon"
    bpy.ops.preferences.addon_enable(module=module)
    return importlib.import_module(module)


def new_metarig_scene(fps):
    """An empty file at `fps` frames per second holding Blender's Rigify Human meta-rig."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = fps, 1.0
    if "rigify" not in bpy.context.preferences.addons:
        bpy.ops.preferences.addon_enable(module="rigify")
    bpy.ops.object.armature_human_metarig_add()
    return scene, bpy.context.active_object


def build_body(rig):
    """One mesh of capsules, one per deforming bone of the meta-rig's body, skinned to its bone."""
    import bmesh
    import bpy
    from mathutils import Matrix, Vector

    skip = ("face", "eye", "ear", "nose", "lip", "jaw", "chin", "cheek", "brow", "lid", "teeth", "tongue",
            "temple", "forehead", "breast", "pelvis", "heel", "palm", "thumb", "f_index", "f_middle", "f_ring",
            "f_pinky")
    mesh = bpy.data.meshes.new("Body")
    body = bpy.data.objects.new("Body", mesh)
    bpy.context.scene.collection.objects.link(body)
    bm = bmesh.new()
    groups = []
    for bone in rig.data.bones:
        if bone.name.lower().startswith(skip) or not bone.use_deform:
            continue
        length = bone.length
        radius = max(0.025, min(0.12, 0.22 * length))
        if bone.name.startswith("spine"):
            radius = 0.13 if bone.name in ("spine.001", "spine.002", "spine.003") else 0.08
            if bone.name == "spine.006":
                radius = 0.1
        matrix = rig.matrix_world @ bone.matrix_local @ Matrix.Translation(Vector((0, length / 2, 0))) \
            @ Matrix.Rotation(1.5708, 4, "X")
        result = bmesh.ops.create_cone(bm, cap_ends=True, segments=10, radius1=radius, radius2=radius * 0.8,
                                       depth=length, matrix=matrix)
        bm.verts.index_update()
        groups.append((bone.name, [v.index for v in result["verts"]]))
    bm.to_mesh(mesh)
    bm.free()
    for name, indices in groups:
        group = body.vertex_groups.new(name=name)
        group.add(indices, 1.0, "REPLACE")
    modifier = body.modifiers.new("Armature", "ARMATURE")
    modifier.object = rig
    body.parent = rig
    body.matrix_parent_inverse = rig.matrix_world.inverted()
    return body


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(REPO / "out"))
    parser.add_argument("--generator", default="diffusion", choices=("diffusion", "flow"))
    parser.add_argument("--checkpoint", default=None, help="default: the bundled checkpoint")
    parser.add_argument("--render-frames", type=int, default=0, help="render only the first N frames")
    parser.add_argument("--resolution", type=int, nargs=2, default=(480, 360))
    args = parser.parse_args(argv)
    os.environ.setdefault("BLENDER_USER_RESOURCES", str(scratch_dir("gesture-demo-user-")))
    import bpy

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    package = enable_extension()
    scene, rig = new_metarig_scene(fps=25)
    rig.name = "Speaker"
    body = build_body(rig)
    print(f"built rig {rig.name!r} ({len(rig.data.bones)} bones) with body mesh {body.name!r} "
          f"({len(body.data.vertices)} vertices)")
    import importlib

    compat = importlib.import_module(f"{package.__name__}.gesture_addon.compat")
    if not compat.can_create_sound_strips():
        print("error: this Blender build has no Audaspace (sound strips cannot be created); "
              "use the bpy 5.0 environment (.venv)", file=sys.stderr)
        return 1
    strip = compat.new_sound_strip(scene, "speech", str(SAMPLE), 1, 1)
    scene.frame_start, scene.frame_end = strip.frame_final_start, strip.frame_final_end - 1
    print(f"sound strip {strip.name!r}: {SAMPLE.name}, frames {strip.frame_final_start}-{strip.frame_final_end - 1}"
          f" at {scene.render.fps} fps")
    # a front camera and light for the preview
    batch = importlib.import_module(f"{package.__name__}.gesture_addon.batch")
    batch.add_camera(scene, rig)
    batch_args = ["--armature", rig.name, "--strip", strip.name, "--generator", args.generator,
                  "--output", str(out / "demo.blend"), "--render", str(out / "demo.mp4"),
                  "--resolution", *map(str, args.resolution)]
    if args.checkpoint:
        batch_args += ["--checkpoint", args.checkpoint]
    if args.render_frames:
        batch_args += ["--frames", str(args.render_frames)]
    t0 = time.perf_counter()
    code = batch.run(batch_args)
    if code != 0:
        return code
    action = importlib.import_module(f"{package.__name__}.gesture_addon.keyframes").playing_take(rig)
    curves = compat.action_fcurves(action)
    print(f"generated Action {action.name!r}: {len(curves)} F-curves, "
          f"{sum(len(c.keyframe_points) for c in curves)} keys ({time.perf_counter() - t0:.1f} s incl. render)")
    print(f"saved {out / 'demo.blend'}, rendered {out / 'demo.mp4'}; total {time.perf_counter() - started:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
