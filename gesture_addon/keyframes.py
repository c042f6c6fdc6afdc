"""Writing generated takes into an armature's animation, without losing the user's own.

The API (everything else here is internal):

    write_result(obj, strip_name, frame_start, fps, takes, labels, options=WriteOptions()) -> Written
        Writes one Generate's takes for one sound strip. Replaces that strip's previous result on
        `obj` (its Actions are removed once nothing else uses them) unless options.keep_previous.
        All or nothing: on any error the object's animation is restored as it was.
    result_takes(obj, strip_name) -> [Take]       the strip's current takes, in take order
    activate_take(obj, strip_name, label) -> None  play that take, mute the others
    playing_take(obj) -> Action or None            the take that plays on top (the latest result)

`takes` are objects with `.channels` = {bone: {data path: (frame_count, k) values}} (what
`job.run_job` returns); `labels` name the takes ("seed 3"). Options (WriteOptions):

- placement 'LAYER' (default): every take is an NLA strip on its own track
  "Gestures: <strip> (<label>)" above the user's animation, blend type Replace, blending in and
  out over `blend_in` / `blend_out` seconds at the strip's edges, extrapolation Nothing; the
  active take plays, the others are muted strips. The user's active Action (if any) is moved,
  unchanged, onto an NLA track of its own just below (Blender plays the active Action above every
  track, so left in place it would override the gestures), playing exactly as before over the
  scene range and the strip. Channels the gestures drive that no animation of the user's drives
  get a one-key "Gestures: pose" track holding the pose they had, so outside the strips the rig
  shows its own pose (the NLA otherwise resets such channels to their defaults).
- placement 'REPLACE': the active take becomes the active Action; the user's previous Action is
  kept (fake user) on a muted track "Before gestures: <name>"; other takes on muted tracks.
- keys 'REDUCED' (default): Bezier keys within `tolerance_deg` degrees of actual rotation (see
  gesture_addon.curves); 'EVERY_FRAME': a linear key on every frame. Euler channels are gimbal-safe
  (gesture_addon.curves.gimbal_safe_euler) in both modes.
"""
import functools
from dataclasses import dataclass

import bpy

import numpy as np

from . import compat
from . import curves as cv

PLACEMENTS = ("LAYER", "REPLACE")
KEY_MODES = ("REDUCED", "EVERY_FRAME")
# enum values of Keyframe.interpolation / handle_*_type as foreach_set takes them
INTERPOLATION_LINEAR = 1
INTERPOLATION_BEZIER = 2
HANDLE_ALIGNED = 3
# custom properties on the Actions this module makes: what they are a result of
TAG_STRIP = "gesture_strip"   # sound strip name (a take)
TAG_TAKE = "gesture_take"     # take label
TAG_ORDER = "gesture_order"   # take number (0 = the first take)
TAG_KEPT = "gesture_kept"     # 1: an earlier result kept by "Keep previous" (never replaced)
TAG_POSE = "gesture_pose"     # 1: the "Gestures: pose" Action of a rig
POSE_TRACK = "Gestures: pose"


@dataclass
class WriteOptions:
    placement: str = "LAYER"
    keys: str = "REDUCED"
    tolerance_deg: float = 0.5
    blend_in: float = 0.5      # seconds
    blend_out: float = 0.5     # seconds
    keep_previous: bool = False
    chain_bones: tuple = ()    # bones keyed within gesture_addon.curves.CHAIN_TOLERANCE_DEG (hips, planted thighs, shins)
    finger_bones: tuple = ()   # bones keyed within gesture_addon.curves.FINGER_TOLERANCE_SCALE x tolerance_deg


@dataclass
class Written:
    actions: list              # one Action per take, in take order
    active: object             # the Action that plays
    key_count: int = 0         # keys of the active take
    curve_count: int = 0       # F-curves of the active take
    seconds: float = 0.0       # length of the take

    @property
    def keys_per_second(self) -> float:
        """Keys per second per F-curve of the active take."""
        return self.key_count / max(self.curve_count, 1) / max(self.seconds, 1e-9)


@dataclass
class Take:
    label: str
    action: object
    active: bool


# --- keys ---------------------------------------------------------------------------------------

def _curve_kind(obj, bone, path):
    if path == "rotation_quaternion":
        return "QUATERNION"
    if path == "rotation_axis_angle":
        return "AXIS_ANGLE"
    if path == "rotation_euler":
        return obj.pose.bones[bone].rotation_mode
    return "LOCATION" if path == "location" else "SCALAR"


def write_curve(curve, frames: np.ndarray, values: np.ndarray, slopes: np.ndarray | None = None) -> None:
    """Keys (frames, values) on an empty F-curve, `frames` increasing: linear, or Bezier with
    aligned handles of `slopes` (value per frame) at 1/3 of each neighbouring interval (gesture_addon.curves'
    model)."""
    write_curves([curve], frames, np.asarray(values)[:, None], None if slopes is None else np.asarray(slopes)[:, None])


def write_curves(curves, frames: np.ndarray, values: np.ndarray, slopes: np.ndarray | None = None) -> None:
    """write_curve on the k empty F-curves of one channel group: shared key `frames` (K,), `values`
    and `slopes` (K, k). The arrays of all k curves are made at once, one add() per curve."""
    count = len(frames)
    frames = np.asarray(frames, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64).T        # (k, K)
    co = np.empty((len(curves), count, 2), dtype=np.float32)
    co[:, :, 0], co[:, :, 1] = frames, values
    interpolation = np.full(count, INTERPOLATION_LINEAR if slopes is None else INTERPOLATION_BEZIER, dtype=np.int32)
    if slopes is not None:
        gaps = np.diff(frames) / 3.0 if count > 1 else np.full(1, 1 / 3)
        left = np.concatenate([gaps[:1], gaps])[:count]
        right = np.concatenate([gaps, gaps[-1:]])[-count:]
        slopes = np.asarray(slopes, dtype=np.float64).T
        handles = np.empty((2, len(curves), count, 2), dtype=np.float32)
        handles[0, :, :, 0], handles[0, :, :, 1] = frames - left, values - slopes * left
        handles[1, :, :, 0], handles[1, :, :, 1] = frames + right, values + slopes * right
        aligned = np.full(count, HANDLE_ALIGNED, dtype=np.int32)
    wanted = "LINEAR" if slopes is None else "BEZIER"
    for index, curve in enumerate(curves):
        points = curve.keyframe_points
        points.add(count)
        if count and points[0].interpolation != wanted:   # add() makes Bezier keys on 4.2 and 5.0
            points.foreach_set("interpolation", interpolation)
        if slopes is not None:
            for side in ("handle_left_type", "handle_right_type"):
                points.foreach_set(side, aligned)
            points.foreach_set("handle_left", handles[0, index].ravel())
            points.foreach_set("handle_right", handles[1, index].ravel())
        points.foreach_set("co", co[index].ravel())
        if slopes is None:
            curve.update()   # Blender's own handles for the linear keys (for later editing)
        # else the keys are in order and the aligned handles are the curve's own: Blender's
        # recalculation (FCurve.update) would only re-align their float32 rounding, by 1e-5, and
        # took a fifth of the key writing


def _bone_path(bone, path):
    separator = "" if path.startswith("[") else "."  # custom properties: pose.bones["x"]["prop"]
    return f'pose.bones["{bpy.utils.escape_identifier(bone)}"]{separator}{path}'


def write_action(obj, name: str, frames: np.ndarray, channels: dict):
    """A new Action on `obj` holding `channels` ({bone: {data path: (N, k)}}) with a key on every
    frame of `frames`. Returns (action, slot or None); the action is not assigned."""
    action, slot, _keys, _curves = _write_take(obj, name, frames, channels, WriteOptions(keys="EVERY_FRAME"))
    return action, slot


def _write_take(obj, name, frames, channels, options):
    """write_action with the key options; also returns the key and F-curve counts. Nothing is
    left behind when it fails."""
    action = bpy.data.actions.new(name)
    try:
        return (action, *_fill(obj, action, frames, channels, options))
    except BaseException:
        bpy.data.actions.remove(action)
        raise


def _fill(obj, action, frames, channels, options):
    writer = compat.ChannelWriter(action, obj)
    entries = []   # (bone, path, kind, values, reference, tolerance), in bone order
    for bone in sorted(channels, key=lambda b: obj.data.bones.find(b)):
        tolerance_deg = options.tolerance_deg
        if bone in options.chain_bones:
            tolerance_deg = min(tolerance_deg, cv.CHAIN_TOLERANCE_DEG)
        elif bone in options.finger_bones:
            tolerance_deg = tolerance_deg * cv.FINGER_TOLERANCE_SCALE
        for path, values in channels[bone].items():
            values = np.asarray(values, dtype=np.float64)
            kind = _curve_kind(obj, bone, path)
            reference = None
            if kind in cv.EULER_MODES:
                if len(values) > 1 and (values == values[0]).all():   # a bone keyed at rest: one triple
                    reference, triple = _still_euler(tuple(values[0]), kind)
                    reference, values = (np.repeat(a, len(values), axis=0) for a in (reference, triple))
                else:
                    reference = cv.channel_rotations(values, kind)
                    values = cv.gimbal_safe_euler(reference, kind, slack_deg=_euler_slack(options.keys, tolerance_deg))
            entries.append((bone, path, kind, values, reference, cv.default_tolerance(kind, tolerance_deg)))
    keys = curve_count = 0
    for (bone, path, _kind, values, _reference, _tolerance), reduced in zip(entries, _reduce(entries, options)):
        if reduced is None:
            key_frames, key_values, slopes = frames, values, None
        else:
            key_frames, key_values, slopes = frames[reduced.indices], reduced.values, reduced.slopes
        curves = [writer.fcurve(_bone_path(bone, path), index, bone) for index in range(values.shape[1])]
        write_curves(curves, key_frames, key_values, slopes)
        keys += len(key_frames) * len(curves)
        curve_count += len(curves)
    return writer.slot, keys, curve_count


@functools.lru_cache(maxsize=64)
def _still_euler(values: tuple, kind: str):
    """(1, 4) rotation and (1, 3) gimbal-safe Euler triple of one held Euler triple (the same for
    every bone keyed at rest, and for each of them in every take)."""
    reference = cv.channel_rotations(np.array([values]), kind)
    triple = cv.gimbal_safe_euler(reference, kind)
    for a in (reference, triple):
        a.flags.writeable = False
    return reference, triple


def _reduce(entries, options):
    """The reduced keys of each entry (None for every entry with keys on every frame): the
    channels of one kind and width are reduced together (gesture_addon.curves.reduce_key_groups)."""
    reduced = [None] * len(entries)
    if options.keys == "EVERY_FRAME":
        return reduced
    batches = {}
    for number, (_bone, _path, kind, values, _reference, _tolerance) in enumerate(entries):
        batches.setdefault((kind, values.shape[1]), []).append(number)
    for (kind, _width), numbers in batches.items():
        groups = cv.reduce_key_groups([entries[n][3] for n in numbers], kind, [entries[n][5] for n in numbers],
                                      [entries[n][4] for n in numbers])
        for number, keys in zip(numbers, groups):
            reduced[number] = keys
    return reduced


def _euler_slack(keys, tolerance_deg):
    if keys == "EVERY_FRAME":
        return cv.EULER_SLACK_DEG
    return min(cv.EULER_SLACK_DEG, 0.5 * tolerance_deg)


# --- what is a result ---------------------------------------------------------------------------

def _is_take(action, strip_name=None) -> bool:
    return (action is not None and TAG_STRIP in action.keys() and not action.get(TAG_KEPT)
            and (strip_name is None or action[TAG_STRIP] == strip_name))


def _is_ours(action) -> bool:
    return action is not None and (TAG_STRIP in action.keys() or TAG_POSE in action.keys())


def _track_actions(track):
    return [s.action for s in track.strips if s.action is not None]


def _take_tracks(anim, strip_name):
    return [t for t in anim.nla_tracks if any(_is_take(a, strip_name) for a in _track_actions(t))]


def _pose_track(anim):
    return next((t for t in anim.nla_tracks if any(TAG_POSE in a.keys() for a in _track_actions(t))), None)


def result_takes(obj, strip_name) -> list:
    """The takes of `strip_name`'s current result on `obj`, in take order."""
    anim = obj.animation_data
    if anim is None:
        return []
    takes = []
    if _is_take(anim.action, strip_name):
        takes.append(Take(anim.action[TAG_TAKE], anim.action, True))
    for track in _take_tracks(anim, strip_name):
        for strip in track.strips:
            if _is_take(strip.action, strip_name):
                active = not (strip.mute or track.mute) and not _is_take(anim.action, strip_name)
                takes.append(Take(strip.action[TAG_TAKE], strip.action, active))
    return sorted(takes, key=lambda t: t.action.get(TAG_ORDER, 0))


def playing_take(obj):
    """The take Action that plays on top: the active Action when it is a take, else the take on
    the highest unmuted NLA strip (results are written on top, so: the latest one)."""
    anim = obj.animation_data
    if anim is None:
        return None
    if _is_take(anim.action):
        return anim.action
    for track in reversed(list(anim.nla_tracks)):
        for strip in track.strips:
            if not (track.mute or strip.mute) and _is_take(strip.action):
                return strip.action
    return None


def activate_take(obj, strip_name, label) -> None:
    """Play take `label` of `strip_name`'s result, mute the others (in either placement)."""
    anim = obj.animation_data
    takes = result_takes(obj, strip_name)
    chosen = next((t for t in takes if t.label == label), None)
    if chosen is None:
        raise KeyError(f"no take {label!r} of {strip_name!r} on {obj.name!r}")
    if _is_take(anim.action, strip_name):  # REPLACE placement: swap the active Action
        current = anim.action
        if current is chosen.action:
            return
        track = next(t for t in _take_tracks(anim, strip_name)
                     if chosen.action in _track_actions(t))
        slot = compat.strip_slot(track.strips[0])
        anim.nla_tracks.remove(track)
        _push(anim, current, _track_name(strip_name, current[TAG_TAKE]), compat.active_slot(anim), mute=True)
        compat.assign_action(obj, chosen.action, slot)
        return
    for track in _take_tracks(anim, strip_name):
        for strip in track.strips:
            if _is_take(strip.action, strip_name):
                strip.mute = strip.action is not chosen.action


# --- NLA placement --------------------------------------------------------------------------------

def _track_name(strip_name, label):
    return f"Gestures: {strip_name} ({label})"


def _push(anim, action, name, slot, frame_range=None, mute=False, after=None):
    """A new NLA track (above `after`, else on top) with one strip playing `action` with the
    action's frames on the same scene frames over `frame_range` (default: the action's)."""
    track = anim.nla_tracks.new(prev=after) if after is not None else anim.nla_tracks.new()
    track.name = name
    start, end = frame_range or tuple(action.frame_range)
    strip = track.strips.new(action.name, int(np.floor(start)), action)
    compat.set_strip_slot(strip, slot)
    strip.use_sync_length = False
    # one action frame per scene frame over [start, end]: widen the action range first, then move
    strip.scale, strip.repeat = 1.0, 1.0
    strip.action_frame_end = max(end, start + 1e-3)
    strip.action_frame_start = start
    strip.frame_start_ui = start
    track.mute = mute
    return track, strip


def _own_range(action, frame_start, frame_count):
    """Scene frames the user's Action must keep playing as an active Action did: its keys, the
    scene range and the gestures (outside, Hold gives its first / last value, as constant F-curve
    extrapolation does)."""
    scene = bpy.context.scene
    start, end = action.frame_range
    return (min(start, scene.frame_start, frame_start), max(end, scene.frame_end, frame_start + frame_count - 1))


def _user_channels(anim) -> set:
    """(data path, index) the user's own unmuted animation drives (our tracks excluded)."""
    channels = set()
    for track in anim.nla_tracks:
        if track.mute:
            continue
        for strip in track.strips:
            if strip.mute or strip.action is None or _is_ours(strip.action):
                continue
            channels |= {(c.data_path, c.array_index) for c in compat.slot_fcurves(strip.action, compat.strip_slot(strip))}
    return channels


class _Changes:
    """What writing has done so far, to undo it exactly on failure."""

    def __init__(self, obj):
        self.obj = obj
        self.had_anim = obj.animation_data is not None
        anim = obj.animation_data
        self.action = anim.action if anim else None
        self.slot = compat.active_slot(anim)
        self.fake_user = self.action.use_fake_user if self.action else None
        self.actions = []
        self.tracks = []

    def undo(self):
        anim = self.obj.animation_data
        if anim is not None:
            for track in self.tracks:
                if track in list(anim.nla_tracks):
                    anim.nla_tracks.remove(track)
            if self.action is not None:
                compat.assign_action(self.obj, self.action, self.slot)
            else:
                anim.action = None
        if self.action is not None:
            self.action.use_fake_user = self.fake_user
        for action in self.actions:
            if action.name in bpy.data.actions:
                bpy.data.actions.remove(action)
        if not self.had_anim and self.obj.animation_data is not None:
            self.obj.animation_data_clear()


def _driven(channels):
    return {(_bone_path(bone, path), i) for bone, entry in channels.items()
            for path, values in entry.items() for i in range(np.shape(values)[1])}


def _pose_action(obj, anim, driven, changes):
    """A new "Gestures: pose" Action when `driven` holds channels that neither the user's
    animation nor the present pose Action drives: one key each, of the value they show now."""
    old = _pose_track(anim)
    old_action = old.strips[0].action if old is not None else None
    have = {(c.data_path, c.array_index): c for c in (compat.slot_fcurves(old_action) if old_action else [])}
    missing = sorted(driven - _user_channels(anim) - set(have))
    if not missing:
        return None
    action = bpy.data.actions.new(f"{obj.name} pose before gestures")
    changes.actions.append(action)
    action[TAG_POSE] = 1
    writer = compat.ChannelWriter(action, obj)
    values = {key: curve.evaluate(curve.keyframe_points[0].co[0]) for key, curve in have.items()}
    for path, index in missing:
        prop = obj.path_resolve(path)
        values[(path, index)] = float(prop[index]) if hasattr(prop, "__len__") else float(prop)
    for (path, index), value in sorted(values.items()):
        bone = path.split('"')[1]
        write_curve(writer.fcurve(path, index, bone), np.zeros(1), np.array([value]))
    return action, writer.slot, old


def _below_ours(anim):
    """The track just below the lowest of ours (None: put on top, where ours would be anyway)."""
    tracks = list(anim.nla_tracks)
    lowest = next((k for k, t in enumerate(tracks) if any(_is_ours(a) for a in _track_actions(t))), None)
    return tracks[lowest - 1] if lowest else None


def blend_frames(options, fps, length):
    """(blend in, blend out) of a take's strip in frames, fitted into `length` frames."""
    blend_in, blend_out = max(options.blend_in, 0.0) * fps, max(options.blend_out, 0.0) * fps
    if blend_in + blend_out > length > 0:  # both fit inside the strip
        scale = length / (blend_in + blend_out)
        blend_in, blend_out = blend_in * scale, blend_out * scale
    return blend_in, blend_out


def _remove_unused(actions):
    for action in actions:
        if action.name in bpy.data.actions and action.users == 0:
            bpy.data.actions.remove(action)


def write_result(obj, strip_name: str, frame_start: int, fps: float, takes, labels,
                 options: WriteOptions | None = None) -> Written:
    options = options or WriteOptions()
    if options.placement not in PLACEMENTS or options.keys not in KEY_MODES:
        raise ValueError(f"placement {options.placement!r} / keys {options.keys!r} unknown")
    changes = _Changes(obj)
    try:
        written = _write(obj, strip_name, frame_start, fps, takes, labels, options, changes)
    except BaseException:
        changes.undo()
        raise
    return written


def _write(obj, strip_name, frame_start, fps, takes, labels, options, changes):
    count = len(next(iter(next(iter(takes[0].channels.values())).values())))
    frames = frame_start + np.arange(count, dtype=np.float64)
    made, stats = [], None
    for number, (take, label) in enumerate(zip(takes, labels)):
        action, slot, keys, curve_count = _write_take(obj, f"{strip_name} {label}", frames, take.channels, options)
        changes.actions.append(action)
        action[TAG_STRIP], action[TAG_TAKE], action[TAG_ORDER] = strip_name, label, number
        made.append((action, slot))
        stats = stats or (keys, curve_count)
    anim = obj.animation_data or obj.animation_data_create()
    previous = _Previous(anim, strip_name)
    if options.placement == "LAYER":
        driven = set().union(*(_driven(t.channels) for t in takes))
        old_pose = _layer(obj, anim, strip_name, made, previous, driven, (frame_start, count, fps), options, changes)
    else:
        old_pose = None
        _replace(obj, anim, strip_name, made, previous, changes)
    # committed from here on: the earlier result goes (or stays, muted and kept)
    previous.retire(anim, options.keep_previous, changes.slot)
    if old_pose is not None:
        old_pose_action = old_pose.strips[0].action
        anim.nla_tracks.remove(old_pose)
        _remove_unused([old_pose_action])
    for (action, _slot), label in zip(made, labels):
        action.name = f"{strip_name} {label}"  # the old result's names are free now
    keys, curve_count = stats
    return Written([a for a, _s in made], made[0][0], keys, curve_count, count / fps)


class _Previous:
    """The strip's earlier result on `anim` (its tracks, or its active Action in Replace placement)."""

    def __init__(self, anim, strip_name):
        self.tracks = _take_tracks(anim, strip_name)
        self.active = anim.action if _is_take(anim.action, strip_name) else None
        self.actions = [a for t in self.tracks for a in _track_actions(t)] + ([self.active] if self.active else [])
        self.user_action = anim.action if anim.action is not None and not _is_ours(anim.action) else None

    def retire(self, anim, keep, slot):
        if not keep:
            for track in self.tracks:
                anim.nla_tracks.remove(track)
            _remove_unused(self.actions)
            return
        if self.active is not None and anim.action is not self.active:
            _push(anim, self.active, f"{self.active.name} (kept)", slot, mute=True)
        for action in self.actions:
            action[TAG_KEPT] = 1
            action.name = f"{action.name} (kept)"
        for track in self.tracks:
            track.name = f"{track.name} (kept)"
            for strip in track.strips:
                strip.mute = True


def _layer(obj, anim, strip_name, made, previous, driven, timing, options, changes):
    """LAYER placement; returns the pose track that the new one replaces (or None)."""
    frame_start, count, fps = timing
    user_action = previous.user_action
    if user_action is not None:  # below the gestures, playing as it did when active
        track, strip = _push(anim, user_action, user_action.name, compat.active_slot(anim),
                             _own_range(user_action, frame_start, count))
        changes.tracks.append(track)
        strip.blend_type, strip.extrapolation = anim.action_blend_type, anim.action_extrapolation
    if user_action is not None or previous.active is not None:
        anim.action = None
    old_pose = None
    pose = _pose_action(obj, anim, driven, changes)
    if pose is not None:
        action, slot, old_pose = pose
        track, strip = _push(anim, action, POSE_TRACK, slot, (frame_start, frame_start + 1),
                             after=old_pose or _below_ours(anim))
        strip.extrapolation = "HOLD"
        changes.tracks.append(track)
    blend_in, blend_out = blend_frames(options, fps, count - 1)
    for number, (action, slot) in enumerate(made):
        track, strip = _push(anim, action, _track_name(strip_name, action[TAG_TAKE]), slot)
        changes.tracks.append(track)
        strip.name = action[TAG_TAKE]
        strip.extrapolation, strip.blend_type = "NOTHING", "REPLACE"
        strip.use_auto_blend = False
        strip.blend_in, strip.blend_out = blend_in, blend_out
        strip.mute = number > 0
    return old_pose


def _replace(obj, anim, strip_name, made, previous, changes):
    """REPLACE placement: the first take becomes the active Action."""
    if _is_ours(anim.action) and previous.active is None:  # another strip's result: kept, muted
        track, _strip = _push(anim, anim.action, anim.action.name, compat.active_slot(anim), mute=True)
        changes.tracks.append(track)
    user_action = previous.user_action
    if user_action is not None:
        user_action.use_fake_user = True
        if not any(user_action in _track_actions(t) for t in anim.nla_tracks):
            track, _strip = _push(anim, user_action, f"Before gestures: {user_action.name}",
                                  compat.active_slot(anim), mute=True)
            changes.tracks.append(track)
    for action, slot in made[1:]:
        track, strip = _push(anim, action, _track_name(strip_name, action[TAG_TAKE]), slot, mute=True)
        strip.name = action[TAG_TAKE]
        changes.tracks.append(track)
    compat.assign_action(obj, made[0][0], made[0][1])
