"""Global joint positions from core.motion.bvh + core.motion.skeleton.fk against Blender's bundled BVH importer.

Blender converts BVH's y-up to its z-up (default axis_forward='-Z', axis_up='Y': (x, y, z) ->
(x, -z, y)) and scales by `global_scale`; we import with our own metres-per-unit scale so both
sides are in metres, then compare bone heads (= joint positions) frame by frame.
"""
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
if str(REPO / "tests") not in sys.path:
    sys.path.insert(0, str(REPO / "tests"))
from conftest import shared_path  # noqa: E402

from core.motion.bvh import read_bvh_with_info  # noqa: E402
from core.motion.skeleton import fk  # noqa: E402

FILES = [
    ("zeggs", "067_Speech_2_x_1_0.bvh"),                  # 75 joints, ZYX, cm, root OFFSET not added
    ("bandai", "dataset-1_walk_normal_001.bvh"),          # 6 channels on every joint, ZXY
    ("retarget", "Xia", "normal.bvh"),                    # 120 fps, odd units (normalised scale)
    ("retarget", "Joe", "Salsa-Dancing-6.bvh"),           # Mixamo, XYZ, namespaced names
]
FRAMES = [0, 1, 17, 40]


def blender_positions(path, scale, frames):
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(path), global_scale=scale, use_fps_scale=False,
                            update_scene_fps=False, update_scene_duration=True, frame_start=1)
    armature = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
    scene = bpy.context.scene
    result = {}
    for frame in frames:
        scene.frame_set(1 + frame)
        world = armature.matrix_world
        result[frame] = {bone.name: np.array(world @ bone.head) for bone in armature.pose.bones}
    return result


@pytest.mark.parametrize("parts", FILES, ids=lambda p: p[-1])
def test_fk_matches_blender_importer(parts):
    path = shared_path(*parts)
    motion, info = read_bvh_with_info(path)
    ours, _ = fk(motion)
    theirs = blender_positions(path, info.scale, FRAMES)
    worst = 0.0
    compared = 0
    for frame in FRAMES:
        for j, name in enumerate(motion.skeleton.names):
            blender_name = name[:63]  # Blender's name length limit
            if blender_name not in theirs[frame]:
                continue
            x, y, z = ours[frame, j]
            expected = np.array([x, -z, y])  # y-up, +z forward -> Blender z-up
            worst = max(worst, float(np.linalg.norm(theirs[frame][blender_name] - expected)))
            compared += 1
    assert compared >= len(FRAMES) * (motion.skeleton.num_joints - 2)
    print(f"{path.name}: {compared} joint positions, max distance {worst:.2e} m")
    assert worst < 1e-4, f"{path.name}: max joint distance {worst:.2e} m"
