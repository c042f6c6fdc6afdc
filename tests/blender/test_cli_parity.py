"""The add-on and the command line give the same motion: on a rig of the core's own skeleton (the
CLI's BVH imported with Blender's importer), the add-on's take k of seed S equals the CLI's
`--seed S+k-1` output, read through the evaluated pose, for both generators: head, neck and arms
within 2 degrees and fingers within 4 (the key reduction's tolerance), and the take is labelled
"seed S+k-1". Compared where the take plays at full influence: in its blend margins it eases from
and to the rig's own pose by design."""
import importlib
import subprocess
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import addon_helpers as h  # noqa: E402

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
SPEECH = REPO / "assets" / "speech_sample.wav"
SEED, TAKES, FPS = 5, 2, 30
LIMITS_DEG = {"head and neck": 2.0, "arms": 2.0, "fingers": 4.0}


def _group(name):
    if name.startswith("Neck") or name == "Head":
        return "head and neck"
    if name.endswith(("Shoulder", "Arm", "ForeArm", "Hand")):
        return "arms"
    if "Hand" in name and name[-1] in "123":
        return "fingers"
    return None


def _local_rotations(rig, names, frames):
    """(frames, bones, 3, 3) rotations of each bone relative to its parent, evaluated."""
    scene, out = bpy.context.scene, []
    for frame in frames:
        scene.frame_set(frame)
        bones = [rig.pose.bones[n] for n in names]
        out.append([np.array(b.parent.matrix.inverted() @ b.matrix)[:3, :3] for b in bones])
    return np.array(out)


def _angles(a, b):
    trace = np.einsum("...ji,...ji->...", a, b)
    return np.degrees(np.arccos(np.clip((trace - 1) / 2, -1, 1)))


def _cli(tmp_path, generator, seed):
    out = tmp_path / f"{generator}_seed{seed}.bvh"
    subprocess.run([sys.executable, "-m", "core", "generate", "--audio", str(SPEECH), "--out", str(out),
                    "--generator", generator, "--seed", str(seed), "--fps", str(FPS), "--quiet"],
                   check=True, cwd=REPO, capture_output=True)
    return out


def _import(path):
    return h.import_bvh(path, global_scale=0.01, frame_start=1, update_scene_fps=False,
                        update_scene_duration=False, use_fps_scale=False)


@pytest.mark.parametrize("generator", ["diffusion", "flow"])
def test_addon_take_k_is_the_cli_seed_s_plus_k_minus_1(addon, scene, tmp_path, generator):
    h.needs_audaspace()
    keyframes = importlib.import_module(f"{addon.__name__}.gesture_addon.keyframes")
    cli = {seed: _cli(tmp_path, generator, seed) for seed in range(SEED, SEED + TAKES)}
    scene.render.fps = FPS
    rig = _import(cli[SEED])
    rig.animation_data_clear()
    strip = h.add_sound_strip(scene, SPEECH)
    scene.frame_end = strip.frame_final_end
    assert bpy.ops.anim.gesture_generate(armature=rig.name, generator=generator.upper(), seed=SEED,
                                         takes=TAKES) == {"FINISHED"}
    labels = [t.label for t in keyframes.result_takes(rig, strip.name)]
    assert labels == [f"seed {s}" for s in range(SEED, SEED + TAKES)]

    names = [b.name for b in rig.pose.bones if b.parent is not None and _group(b.name)]
    margin = int(np.ceil(FPS * 0.5)) + 2   # the blend margins (keyframes.blend_frames) and a little more
    frames = range(strip.frame_final_start + margin, strip.frame_final_end - margin)
    for seed in range(SEED, SEED + TAKES):
        keyframes.activate_take(rig, strip.name, f"seed {seed}")
        scene.frame_set(1)
        ours = _local_rotations(rig, names, frames)
        reference = _import(cli[seed])
        theirs = _local_rotations(reference, names, frames)
        bpy.data.objects.remove(reference)
        error = _angles(ours, theirs).max(axis=0)
        for group, limit in LIMITS_DEG.items():
            worst = max((e, n) for e, n in zip(error, names) if _group(n) == group)
            assert worst[0] <= limit, f"seed {seed}: {group} off by {worst[0]:.1f} degrees at {worst[1]}"
        bpy.context.view_layer.objects.active = rig
