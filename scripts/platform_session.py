"""One phase of a user's sessions with a platform zip, run in a bpy-only environment (no torch,
scipy or soundfile; scripts/bpy_only_env.py), each phase in a fresh process, as a user would do it
across Blender sessions (tests/test_platform_extension.py, scripts/benchmark_platform_zip.py):

  platform_session.py install ZIP        install + enable the platform zip, save the preferences
  platform_session.py generate WAV       a new session: Generate on a meta-rig, in process
  platform_session.py generate-preloaded WAV   the same after the model's background preloading
  platform_session.py generate-preloading WAV  the same while it preloads (clicked at once)
  platform_session.py uninstall          a new session: remove the extension

Each phase prints one `REPORT {json}` line. BLENDER_USER_RESOURCES is set by the caller."""
import importlib.util
import json
import os
import sys
import time
from pathlib import Path

import bpy
import addon_utils  # Blender's own module: importable once bpy is

PACKAGE_ID = "gesture_addon"
MODULE = f"bl_ext.user_default.{PACKAGE_ID}"
ARM_BONES = ("upper_arm.L", "forearm.L", "upper_arm.R", "forearm.R")


def wheels_site_packages() -> Path:
    """Where Blender installs extension wheels (addon_utils: <extensions>/.local/lib/pythonX.Y/site-packages)."""
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    return Path(bpy.utils.user_resource("EXTENSIONS")) / ".local" / "lib" / version / "site-packages"


def importable(name: str):
    """The file `import name` would load (None when it cannot be imported), without importing it."""
    spec = importlib.util.find_spec(name)
    return spec.origin if spec is not None else None


def dependencies():
    return {name: importable(name) for name in ("torch", "scipy", "soundfile", "safetensors")}


def installed_names():
    site = wheels_site_packages()
    return sorted(p.name for p in site.iterdir()) if site.is_dir() else []


def install(zip_path):
    before = dependencies()
    start = time.perf_counter()
    bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    seconds = time.perf_counter() - start
    bpy.ops.wm.save_userpref()
    return {"before": before, "install_seconds": seconds, "enabled": addon_utils.check(MODULE)[1],
            "site_packages": str(wheels_site_packages()), "installed": installed_names()}


def start_session() -> bool | None:
    """What Blender's startup does: read the saved preferences, which enables the saved add-ons
    (the bpy module itself starts on factory preferences). bpy 4.2's module build crashes in
    wm.read_userpref (seen here), so there the add-on is enabled by hand, as its startup would.
    Returns whether the extension came up enabled from the saved preferences (None on 4.2)."""
    if bpy.app.version >= (4, 3, 0):
        bpy.ops.wm.read_userpref()
        return addon_utils.check(MODULE)[1]
    addon_utils.enable(MODULE, default_set=True)
    return None


def sound_strip_stand_in(scene, wav):
    """Blender 4.2's module build has no Audaspace, so it cannot create sound strips: stand in for
    the strip lookup with a Sound datablock loaded from the file (the add-on decodes it itself)."""
    import wave
    from types import SimpleNamespace

    sound_module = sys.modules[f"{MODULE}.gesture_addon.sound"]
    with wave.open(wav) as handle:
        seconds = handle.getnframes() / handle.getframerate()
    frames = int(seconds * scene.render.fps / scene.render.fps_base)
    strip = SimpleNamespace(name="speech", type="SOUND", mute=False, sound=bpy.data.sounds.load(wav),
                            frame_start=1, frame_final_start=1, frame_final_end=1 + frames, channel=1)
    sound_module.find_strip = lambda _scene, name: strip if name == strip.name else None


def generate(wav, preloaded=None):
    """preloaded: first what enabling the add-on does in a session with a UI (the model loaded in
    the background, gesture_addon.job.preloader); "done": timed to its end, then the Generate;
    "started": the Generate at once, while it loads (the earliest click)."""
    enabled_at_start = start_session()
    prefs = bpy.context.preferences.addons[MODULE].preferences
    found = dependencies()  # before anything imports torch
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = 30
    if "rigify" not in bpy.context.preferences.addons:
        addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_human_metarig_add()
    rig = bpy.context.active_object
    stand_in = not bpy.app.build_options.audaspace
    if stand_in:
        sound_strip_stand_in(scene, wav)
    else:
        sys.modules[f"{MODULE}.gesture_addon.compat"].new_sound_strip(scene, "speech", wav, 1, 1)
    runner = sys.modules[f"{MODULE}.gesture_addon.runner"]
    status = runner.probe(prefs.python_path)  # what the preferences show, before torch is imported
    preload_seconds = None
    if preloaded:   # what the add-on's enabling starts where Blender has a UI (never under -b)
        preloader = sys.modules[f"{MODULE}.gesture_addon.job"].preloader
        start = time.perf_counter()
        preloader.start("diffusion", "")
        if preloaded == "done":
            preloader.join()
            preload_seconds = time.perf_counter() - start
    start = time.perf_counter()
    result = bpy.ops.anim.gesture_generate(strip="speech", armature=rig.name)
    seconds = time.perf_counter() - start
    torch = sys.modules.get("torch")
    # the evaluated pose of the arm bones across the generated frames
    generated = sys.modules[f"{MODULE}.gesture_addon.keyframes"].playing_take(rig)
    frames = [1, 30, 60, 90]  # the speech covers frames 1-120 (4 s at 30 fps) in the test
    poses = {}
    for frame in frames:
        scene.frame_set(frame)
        poses[frame] = {name: [list(row) for row in rig.pose.bones[name].matrix] for name in ARM_BONES}
    return {"enabled_at_start": enabled_at_start, "worker_python": prefs.python_path, "found": found,
            "result": sorted(result), "generate_seconds": seconds, "preload_seconds": preload_seconds,
            "stand_in_strip": stand_in,
            "runtime": status.mode, "runtime_summary": status.summary,
            "torch_file": getattr(torch, "__file__", None), "torch_version": getattr(torch, "__version__", None),
            "action": generated.name if generated else None, "poses": poses,
            "numpy_version": sys.modules["numpy"].__version__,
            "site_packages": str(wheels_site_packages()), "blender": bpy.app.version_string}


def uninstall():
    start_session()  # the extension is enabled when it is removed
    repos = bpy.context.preferences.extensions.repos
    index = next(i for i, repo in enumerate(repos) if repo.module == "user_default")
    package_dir = Path(repos[index].directory) / PACKAGE_ID
    had_package, was_enabled = package_dir.is_dir(), addon_utils.check(MODULE)[1]
    bpy.ops.extensions.package_uninstall(repo_index=index, pkg_id=PACKAGE_ID)
    return {"had_package": had_package, "was_enabled": was_enabled, "package_left": package_dir.exists(), "installed": installed_names(),
            "found": dependencies()}


if __name__ == "__main__":
    phase, *args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    report = {"install": install, "generate": generate, "uninstall": uninstall,
              "generate-preloaded": lambda wav: generate(wav, preloaded="done"),
              "generate-preloading": lambda wav: generate(wav, preloaded="started")}[phase](*args)
    print("REPORT " + json.dumps(report), flush=True)
    # bpy 4.2's module build can crash in its own teardown once torch is loaded (seen here, after
    # the report); the phase is complete by then, so leave without the teardown
    os._exit(0)
