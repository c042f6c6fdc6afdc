"""Writing generated takes as Actions in bulk: keyframe_points.add + foreach_set, one F-curve group
per bone. Applying is all-or-nothing: on any error everything made so far is removed again."""
import bpy
import numpy as np

from . import compat

INTERPOLATION_LINEAR = 1  # enum index of 'LINEAR' in Keyframe.interpolation (CONSTANT, LINEAR, BEZIER)


def write_curve(curve, frames: np.ndarray, values: np.ndarray) -> None:
    count = len(frames)
    points = curve.keyframe_points
    points.add(count)
    co = np.empty(2 * count, dtype=np.float32)
    co[0::2] = frames
    co[1::2] = values
    points.foreach_set("co", co)
    points.foreach_set("interpolation", np.full(count, INTERPOLATION_LINEAR, dtype=np.int32))
    curve.update()


def write_action(obj, name: str, frames: np.ndarray, channels: dict):
    """A new Action on `obj` holding `channels` ({bone: {data path: (N, k)}}) keyed on `frames`.
    Returns (action, slot or None). The action is not assigned."""
    action = bpy.data.actions.new(name)
    writer = compat.ChannelWriter(action, obj)
    for bone in sorted(channels, key=lambda b: obj.data.bones.find(b)):
        for path, values in channels[bone].items():
            values = np.asarray(values, dtype=np.float64)
            separator = "" if path.startswith("[") else "."  # custom properties: pose.bones["x"]["prop"]
            data_path = f'pose.bones["{bpy.utils.escape_identifier(bone)}"]{separator}{path}'
            for index in range(values.shape[1]):
                curve = writer.fcurve(data_path, index, bone)
                write_curve(curve, frames, values[:, index])
    return action, writer.slot


class Snapshot:
    """What applying may change on the object, to restore it exactly on failure."""

    def __init__(self, obj):
        self.obj = obj
        anim = obj.animation_data
        self.had_anim = anim is not None
        self.action = anim.action if anim else None
        self.slot = getattr(anim, "action_slot", None) if anim else None
        self.tracks = {t.name for t in anim.nla_tracks} if anim else set()
        self.fake_user = self.action.use_fake_user if self.action else None
        self.modes = {b.name: b.rotation_mode for b in obj.pose.bones}
        self.actions = set(bpy.data.actions)

    def restore(self):
        obj = self.obj
        anim = obj.animation_data
        if anim is not None:
            for track in list(anim.nla_tracks):
                if track.name not in self.tracks:
                    anim.nla_tracks.remove(track)
            anim.action = self.action
            if self.slot is not None and hasattr(anim, "action_slot"):
                anim.action_slot = self.slot
        if self.action is not None:
            self.action.use_fake_user = self.fake_user
        for action in list(bpy.data.actions):
            if action not in self.actions:
                bpy.data.actions.remove(action)
        if not self.had_anim and obj.animation_data is not None:
            obj.animation_data_clear()


def apply_takes(obj, strip_name: str, frame_start: int, frame_count: int, takes) -> list:
    """Write every take; take 1 becomes the active Action, later takes go to muted NLA tracks, the
    previous Action is kept (fake user) on a muted NLA track. Returns the new Actions."""
    snapshot = Snapshot(obj)
    frames = frame_start + np.arange(frame_count, dtype=np.float64)
    made = []
    try:
        previous = snapshot.action
        for number, take in enumerate(takes):
            action, slot = write_action(obj, f"{strip_name} take {number + 1}", frames, take.channels)
            made.append((action, slot))
        anim = obj.animation_data or obj.animation_data_create()
        if previous is not None:
            previous.use_fake_user = True
            compat.nla_push(obj, previous, f"Before gestures: {previous.name}", previous.frame_range[0],
                            slot=snapshot.slot, mute=True)
        for action, slot in made[1:]:
            compat.nla_push(obj, action, action.name, frame_start, slot=slot, mute=True)
        compat.assign_action(obj, made[0][0], made[0][1])
        assert anim.action == made[0][0]
    except BaseException:
        snapshot.restore()
        raise
    return [a for a, _s in made]
