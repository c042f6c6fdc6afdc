"""Armatures <-> core arrays: rest export (once), the saved bone mapping, Actions read back."""
import functools

import numpy as np

from . import compat
from .job import StyleSource
from .rig_channels import ArmatureRest, parents_first_order
from ..core.rig.bone_mapping import auto_map
from ..core.errors import GestureError

_DEFAULT_CHANNELS = {"rotation_quaternion": (1.0, 0.0, 0.0, 0.0), "rotation_axis_angle": (0.0, 0.0, 1.0, 0.0),
                     "rotation_euler": (0.0, 0.0, 0.0), "location": (0.0, 0.0, 0.0)}


def export_rest(obj) -> ArmatureRest:
    """Bone names (parents first), parent indices, matrix_local and the object's matrix_world."""
    if obj is None or obj.type != "ARMATURE":
        raise GestureError("no armature: select the rig to animate (or set the armature in the Gesture panel).")
    import bpy

    bpy.context.view_layer.update()  # matrix_world must reflect unevaluated edits (no data change)
    bones = list(obj.data.bones)
    if not bones:
        raise GestureError(f"armature {obj.name!r} has no bones.")
    index = {b.name: k for k, b in enumerate(bones)}
    parents = [index[b.parent.name] if b.parent else -1 for b in bones]
    order = parents_first_order(parents)
    new_index = {old: new for new, old in enumerate(order)}
    names = [bones[k].name for k in order]
    new_parents = [new_index[parents[k]] if parents[k] >= 0 else -1 for k in order]
    matrices = np.array([np.array(bones[k].matrix_local, dtype=np.float64) for k in order])
    return ArmatureRest(names, new_parents, matrices, np.array(obj.matrix_world, dtype=np.float64))


def rotation_modes(obj, names) -> list:
    return [obj.pose.bones[n].rotation_mode for n in names]


def detect_mapping(model_skeleton, obj) -> dict:
    """The automatic mapping from bone names and parents alone (cheap enough for a panel's draw)."""
    bones = list(obj.data.bones)
    if not bones:
        raise GestureError(f"armature {obj.name!r} has no bones.")
    index = {b.name: k for k, b in enumerate(bones)}
    parents = [index[b.parent.name] if b.parent else -1 for b in bones]
    return dict(_auto_map(tuple(model_skeleton.names), tuple(int(p) for p in model_skeleton.parents),
                          tuple(index), tuple(parents)))


@functools.lru_cache(maxsize=16)
def _auto_map(model_names, model_parents, bone_names, bone_parents) -> dict:
    """auto_map once per skeleton pair: Generate asks again for the same rig every time."""
    return auto_map(model_names, model_parents, bone_names, bone_parents)


def stored_mapping(obj) -> dict:
    """{model joint: bone} saved on the armature object (empty bone = not driven)."""
    settings = getattr(obj, "gesture_rig", None)
    if settings is None:
        return {}
    return {item.joint: item.bone for item in settings.mapping if item.bone}


def store_mapping(obj, model_names, mapping: dict) -> None:
    settings = obj.gesture_rig
    settings.mapping.clear()
    for joint in model_names:
        item = settings.mapping.add()
        item.joint = joint
        item.bone = mapping.get(joint, "")


def mapping_for(obj, model_skeleton) -> dict:
    """The saved mapping if there is one, else the automatic one (not saved: no side effects)."""
    mapping = stored_mapping(obj)
    if not mapping:
        mapping = detect_mapping(model_skeleton, obj)
    bones = obj.data.bones
    return {j: b for j, b in mapping.items() if b in bones}


def _bone_of(data_path):
    if not data_path.startswith('pose.bones["'):
        return None, None
    end = data_path.find('"]', 12)
    if end < 0:
        return None, None
    return data_path[12:end], data_path[end + 3:]


def find_action_rig(action, fallback=None):
    """The armature an Action animates: its user, else the armature whose bones it names most."""
    import bpy

    for obj in bpy.data.objects:
        if obj.type == "ARMATURE" and obj.animation_data and obj.animation_data.action == action:
            return obj
    curves = compat.action_fcurves(action)
    bones = {_bone_of(c.data_path)[0] for c in curves} - {None}
    best, score = fallback, 0
    for obj in bpy.data.objects:
        if obj.type != "ARMATURE":
            continue
        hits = sum(1 for b in bones if b in obj.data.bones)
        if hits > score:
            best, score = obj, hits
    return best if (score > 0 or best is fallback) else None


def read_action(action, rig_obj, fps: float) -> StyleSource:
    """Evaluate an Action's pose-bone channels on `rig_obj` at `fps` (scene frames rescaled) into
    plain arrays (compute turns them into a Motion on the rig's armature_skeleton)."""
    rest = export_rest(rig_obj)
    curves = compat.action_fcurves(action, rig_obj)
    if not curves:
        raise GestureError(f"Action {action.name!r} has no animation curves; choose an animated Action "
                           "as the style reference.")
    start, end = action.frame_range
    import bpy

    scene_rate = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    count = max(2, int(np.floor((end - start) / scene_rate * fps)) + 1)
    frames = start + np.arange(count) * (scene_rate / fps)
    table = {}
    for curve in curves:
        bone, path = _bone_of(curve.data_path)
        if bone is not None:
            table[(bone, path, curve.array_index)] = curve
    modes = []
    rotations = {}
    locations = {}
    for k, name in enumerate(rest.names):
        mode = rig_obj.pose.bones[name].rotation_mode
        modes.append(mode)
        path = "rotation_quaternion" if mode == "QUATERNION" else (
            "rotation_axis_angle" if mode == "AXIS_ANGLE" else "rotation_euler")
        defaults = _DEFAULT_CHANNELS[path]
        values = np.tile(np.array(defaults, dtype=np.float64), (count, 1))
        hit = False
        for i in range(len(defaults)):
            curve = table.get((name, path, i))
            if curve is not None:
                values[:, i] = [curve.evaluate(float(f)) for f in frames]
                hit = True
        if hit:
            rotations[k] = values
        loc_curves = [table.get((name, "location", i)) for i in range(3)]
        if any(c is not None for c in loc_curves):
            loc = np.zeros((count, 3))
            for i, curve in enumerate(loc_curves):
                if curve is not None:
                    loc[:, i] = [curve.evaluate(float(f)) for f in frames]
            locations[k] = loc
    if not rotations:
        raise GestureError(f"Action {action.name!r} does not animate the bones of {rig_obj.name!r}; choose "
                           "an Action made for an armature in this file.")
    return StyleSource(rest, modes, rotations, locations, float(fps))


def _rotation_path(mode):
    return {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}.get(mode, "rotation_euler")


def keyed_frames(obj, action, bones, frame_start: int, frame_count: int) -> dict:
    """{bone: (rotation curves, [frames])}: the frames within frame_start .. + frame_count - 1 where
    `action` (the rig's own) keys a rotation channel of one of `bones` (a key off a whole frame
    counts at the nearest one)."""
    if action is None:
        return {}
    table = {}
    for curve in compat.action_fcurves(action, obj):
        bone, path = _bone_of(curve.data_path)
        if bone in bones:
            table[(bone, path, curve.array_index)] = curve
    found = {}
    for bone in bones:
        path = _rotation_path(obj.pose.bones[bone].rotation_mode)
        curves = [table.get((bone, path, i)) for i in range(len(_DEFAULT_CHANNELS[path]))]
        frames = sorted({int(round(k.co[0])) for c in curves if c is not None for k in c.keyframe_points
                         if frame_start <= round(k.co[0]) < frame_start + frame_count})
        if frames:
            found[bone] = (curves, frames)
    return found


def baked(frames, frame_count: int) -> bool:
    """Keys on most of the strip's frames are a performance (a mocap or baked clip), not poses to
    pass through: following them would only copy them."""
    return len(frames) > frame_count / 2


def keyed_poses(obj, action, bones, frame_start: int, frame_count: int) -> dict:
    """The keyed poses of `action` on `bones` within the frames (keyed_frames), baked bones left
    out: {bone: {frame - frame_start: channel values in the bone's rotation mode}}, each the
    bone's whole rotation there."""
    poses = {}
    for bone, (curves, frames) in keyed_frames(obj, action, bones, frame_start, frame_count).items():
        if baked(frames, frame_count):
            continue
        defaults = _DEFAULT_CHANNELS[_rotation_path(obj.pose.bones[bone].rotation_mode)]
        poses[bone] = {f - frame_start: [c.evaluate(float(f)) if c is not None else d
                                         for c, d in zip(curves, defaults)] for f in frames}
    return poses
