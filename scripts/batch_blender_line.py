"""One line of `python -m core batch --blend`: the add-on's batch entry on a scene with the line's
speech. Run by a Python with the bpy module (`python THIS -- ARGS`) or by Blender
(`blender -b --python THIS -- ARGS`), in a private Blender user folder (BLENDER_USER_RESOURCES):

    -- --scene SCENE.blend --audio SPEECH [gesture_addon.batch's arguments: --armature, --seed,
       --generator, --takes, --checkpoint, --style-action, --output FILE ...]

This checkout's add-on is enabled as an extension (a copy in a temporary extension repository,
so the worker's core and the add-on are the same code), the scene is opened, the speech is added
as a sound strip at the scene's first frame and packed into the file, and gesture_addon.batch
runs on that strip. Exit status: the batch entry's (0 done, 1 with `error: ...` on stderr).
"""
import argparse
import importlib
import os
import sys
import tempfile
from pathlib import Path

import bpy

REPO = Path(__file__).resolve().parent.parent
REPOSITORY = "gesture_batch"
PACKAGE = f"bl_ext.{REPOSITORY}.gesture_addon"
sys.path.insert(0, str(REPO / "scripts"))
import demo  # noqa: E402  (the demo's extension install, under this repository's name)


def main(argv) -> int:
    parser = argparse.ArgumentParser(prog="batch_blender_line")
    parser.add_argument("--scene", required=True)
    parser.add_argument("--audio", required=True)
    args, batch_arguments = parser.parse_known_args(argv)
    with tempfile.TemporaryDirectory(prefix="gesture-batch-ext-") as folder:
        try:
            demo.enable_extension(Path(folder), REPOSITORY)
            bpy.ops.wm.open_mainfile(filepath=str(Path(args.scene).resolve()))
            compat = importlib.import_module(f"{PACKAGE}.gesture_addon.compat")
            scene = bpy.context.scene
            channel = 1 + max((strip.channel for strip in compat.all_strips(scene)), default=0)
            strip = compat.new_sound_strip(scene, Path(args.audio).stem, str(Path(args.audio).resolve()), channel,
                                           scene.frame_start)
            strip.sound.pack()   # the .blend keeps its speech when the worker's copy is gone
        except Exception as error:   # the scene or the speech: one line, as the batch entry reports
            print(f"error: {error}", file=sys.stderr)
            return 1
        batch = importlib.import_module(f"{PACKAGE}.gesture_addon.batch")
        return batch.run(["--strip", strip.name, *batch_arguments])


if __name__ == "__main__":
    code = main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else [])
    sys.stdout.flush()
    sys.stderr.flush()
    # Blender's module can crash while the interpreter tears down; the status is decided here
    os._exit(code)
