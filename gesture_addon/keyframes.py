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
INTERPOLATION_CONSTANT = 0
INTERPOLATION_LINEAR = 1
INTERPOLATION_BEZIER = 2
HANDLE_FREE = 0
HANDLE_ALIGNED = 3
EASING_AUTO = 0
# custom properties on the Actions this module makes: what they are a result of
TAG_STRIP = "gesture_strip"   # sound strip name (a take)
TAG_TAKE = "gesture_take"     # take label
TAG_ORDER = "gesture_order"   # take number (0 = the first take)
TAG_KEPT = "gesture_kept"     # 1: an earlier result kept by "Keep previous" (never replaced)
TAG_POSE = "gesture_pose"     # the "Gestures: pose" Action of a rig: 1 the rig's pose, 2 the takes' edges
TAG_FINGERPRINT = "gesture_fingerprint"   # the keys as written: a take whose keys differ was edited
TAG_FOLLOWED = "gesture_follow_keys"      # 1: the take follows the rig's own keyed poses
TAG_REGENERATED = "gesture_regenerated"   # ranges regenerated so far on the take
EDGE_POSES = ("TAKE", "RIG")
POSE_TRACK = "Gestures: pose"
BEFORE_PREFIX = "Before gestures: "   # Replace keeps the user's own Action on a muted track of this name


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
    edge_pose: str = "RIG"     # Layer, outside the strip, bones no animation of the user's drives hold:
                               # "TAKE" the take's first / last pose, "RIG" the pose the rig had


@dataclass
class Written:
    actions: list              # one Action per take, in take order
    active: object             # the Action that plays
    key_count: int = 0         # keys of the active take
    curve_count: int = 0       # F-curves of the active take
    seconds: float = 0.0       # length of the take
    kept_edited: tuple = ()    # names of earlier takes the user had edited, kept (muted) instead of replaced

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


def write_curves(curves, frames: np.ndarray, values: np.ndarray, slopes: np.ndarray | None = None,
                 written: dict | None = None) -> None:
    """write_curve on the k empty F-curves of one channel group: shared key `frames` (K,), `values`
    and `slopes` (K, k). The arrays of all k curves are made at once, one add() per curve.
    written: where Bezier keys' arrays go, as _key_arrays would read them back (fingerprint's
    `read`: the keys are not read again to stamp the take)."""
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
            continue
        # the keys are in order and the aligned handles are the curve's own: Blender's
        # recalculation (FCurve.update) would only re-align their float32 rounding, by 1e-5, and
        # took a fifth of the key writing. So the curve holds exactly these arrays.
        if written is not None:
            written[(curve.data_path, curve.array_index)] = {
                "co": co[index], "handle_left": handles[0, index], "handle_right": handles[1, index],
                "interpolation": interpolation, "handle_left_type": aligned, "handle_right_type": aligned,
                "easing": np.full(count, EASING_AUTO, dtype=np.int32)}


def _bone_path(bone, path):
    separator = "" if path.startswith("[") else "."  # custom properties: pose.bones["x"]["prop"]
    return f'pose.bones["{bpy.utils.escape_identifier(bone)}"]{separator}{path}'


def write_action(obj, name: str, frames: np.ndarray, channels: dict):
    """A new Action on `obj` holding `channels` ({bone: {data path: (N, k)}}) with a key on every
    frame of `frames`. Returns (action, slot or None); the action is not assigned."""
    action, slot, _keys, _curves = _write_take(obj, name, frames, channels, WriteOptions(keys="EVERY_FRAME"))
    return action, slot


def _write_take(obj, name, frames, channels, options, written=None):
    """write_action with the key options; also returns the key and F-curve counts. Nothing is
    left behind when it fails. written: as write_curves'."""
    action = bpy.data.actions.new(name)
    try:
        return (action, *_fill(obj, action, frames, channels, options, written))
    except BaseException:
        bpy.data.actions.remove(action)
        raise


def _fill(obj, action, frames, channels, options, written=None):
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
        write_curves(curves, key_frames, key_values, slopes, written)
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
        self.restores = []   # functions that put back what was changed in place

    def undo(self):
        anim = self.obj.animation_data
        for restore in reversed(self.restores):
            restore()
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


def _pose_action(obj, anim, driven, changes, edges=None, span=(0, 1), gestures_playing=False):
    """A new "Gestures: pose" Action for the `driven` channels that no animation of the user's
    drives. `edges` None: when the present pose Action lacks some of them, one key each of the
    value they show now (their rest value while a Replace result plays: that is no pose of the
    rig's). `edges` {channel: [(frame, value), ...]}: the take's first and last values at the
    strip's edges (`span`, scene frames), with the keys an earlier pose Action of edges holds
    outside it, eased from one strip's edge to the next. Returns (action, slot, old track, frames
    the strip covers) or None."""
    old = _pose_track(anim)
    old_action = old.strips[0].action if old is not None else None
    have = {(c.data_path, c.array_index): c for c in (compat.slot_fcurves(old_action) if old_action else [])}
    free = driven - _user_channels(anim)
    if edges is None:
        missing = sorted(free - set(have))
        if not missing:
            return None
        keys = {key: [(0.0, curve.evaluate(curve.keyframe_points[0].co[0]))] for key, curve in have.items()}
        for path, index in missing:
            keys[(path, index)] = [(0.0, _rest_value(path, index) if gestures_playing else _current(obj, path, index))]
        frames = (span[0], span[0] + 1)
    else:
        keys = {}
        edged = old_action is not None and old_action.get(TAG_POSE) == 2
        for key, curve in have.items():   # other strips' edges; the rig's pose where no take has edges
            if edged or key not in free:
                co = np.zeros(2 * len(curve.keyframe_points), dtype=np.float32)
                curve.keyframe_points.foreach_get("co", co)
                points = [tuple(p) for p in co.reshape(-1, 2).tolist() if not (edged and span[0] <= p[0] <= span[1])]
            else:
                points = []
            if points:
                keys[key] = points
        for key in free:
            keys[key] = sorted(keys.get(key, []) + list(edges[key]))
        if not keys:
            return None
        every = [f for points in keys.values() for f, _v in points]
        frames = (min(every), max(max(every), min(every) + 1))
    action = bpy.data.actions.new(f"{obj.name} pose before gestures")
    changes.actions.append(action)
    action[TAG_POSE] = 1 if edges is None else 2
    writer = compat.ChannelWriter(action, obj)
    for (path, index), points in sorted(keys.items()):
        bone = path.split('"')[1]
        at, values = np.array(points, dtype=np.float64).T
        # flat Bezier handles: the pose eases from one strip's edge to the next
        write_curve(writer.fcurve(path, index, bone), at, values, None if len(at) == 1 else np.zeros(len(at)))
    return action, writer.slot, old, frames


def _current(obj, path, index):
    prop = obj.path_resolve(path)
    return float(prop[index]) if hasattr(prop, "__len__") else float(prop)


_REST = {"rotation_quaternion": (1.0, 0.0, 0.0, 0.0), "rotation_axis_angle": (0.0, 0.0, 1.0, 0.0),
         "rotation_euler": (0.0, 0.0, 0.0), "location": (0.0, 0.0, 0.0), "scale": (1.0, 1.0, 1.0)}


def _rest_value(path, index):
    """A pose-bone channel's value at rest (custom properties: 0)."""
    for name, values in _REST.items():
        if path.endswith("." + name):
            return values[index]
    return 0.0


def _edge_keys(channels, frame_start, count):
    """{(data path, index): [(first frame, first value), (last frame, last value)]} of a take."""
    last = frame_start + count - 1
    edges = {}
    for bone, entry in channels.items():
        for path, values in entry.items():
            values = np.asarray(values, dtype=np.float64)
            for i in range(values.shape[1]):
                edges[(_bone_path(bone, path), i)] = [(float(frame_start), float(values[0, i])),
                                                      (float(last), float(values[-1, i]))]
    return edges


def _play_again(track, anim, changes):
    """The muted track of the user's own Action (Replace's "Before gestures") unmuted and named
    as Layer names it, playing as an active Action did; undone with the rest on failure."""
    strip = track.strips[0]
    before = (track.name, track.mute, strip.blend_type, strip.extrapolation)

    def undo():
        track.name, track.mute, strip.blend_type, strip.extrapolation = before

    changes.restores.append(undo)
    track.mute = False
    track.name = strip.action.name
    strip.blend_type, strip.extrapolation = anim.action_blend_type, anim.action_extrapolation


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
        written = {}
        action, slot, keys, curve_count = _write_take(obj, f"{strip_name} {label}", frames, take.channels, options,
                                                      written)
        changes.actions.append(action)
        action[TAG_STRIP], action[TAG_TAKE], action[TAG_ORDER] = strip_name, label, number
        action[TAG_FINGERPRINT] = fingerprint(action, written)
        made.append((action, slot))
        stats = stats or (keys, curve_count)
    anim = obj.animation_data or obj.animation_data_create()
    previous = _Previous(anim, strip_name)
    if options.placement == "LAYER":
        driven = set().union(*(_driven(t.channels) for t in takes))
        edges = _edge_keys(takes[0].channels, frame_start, count) if options.edge_pose == "TAKE" else None
        old_pose = _layer(obj, anim, strip_name, made, previous, driven, (frame_start, count, fps), options, changes,
                          edges)
    else:
        old_pose = None
        _replace(obj, anim, strip_name, made, previous, changes)
    # committed from here on: the earlier result goes (or stays, muted and kept)
    previous.retire(anim, options.keep_previous, changes.slot)
    if old_pose is not None:
        old_pose_action = old_pose.strips[0].action
        anim.nla_tracks.remove(old_pose)
        _remove_unused([old_pose_action])
        pose = _pose_track(anim)
        if pose is not None:   # the old one's name is free now: no ".001"
            pose.strips[0].action.name = f"{obj.name} pose before gestures"
    for (action, _slot), label in zip(made, labels):
        action.name = f"{strip_name} {label}"  # the old result's names are free now
    keys, curve_count = stats
    return Written([a for a, _s in made], made[0][0], keys, curve_count, count / fps, tuple(previous.kept_edited))


class _Previous:
    """The strip's earlier result on `anim` (its tracks, or its active Action in Replace placement)."""

    def __init__(self, anim, strip_name):
        self.tracks = _take_tracks(anim, strip_name)
        self.active = anim.action if _is_take(anim.action, strip_name) else None
        self.actions = [a for t in self.tracks for a in _track_actions(t)] + ([self.active] if self.active else [])
        self.user_action = anim.action if anim.action is not None and not _is_ours(anim.action) else None
        # where Replace keeps the user's own Action (muted)
        self.before = next((t for t in anim.nla_tracks if t.name.startswith(BEFORE_PREFIX)
                            and any(not _is_ours(a) for a in _track_actions(t))), None)
        self.kept_edited = []

    def retire(self, anim, keep, slot):
        """Remove the earlier result, or keep it muted (keep_previous; a take the user edited is
        always kept). A kept take identical to one kept before replaces that one."""
        edited = [] if keep else [a for a in self.actions if is_edited(a)]
        kept = list(self.actions) if keep else edited
        kept_tracks = [t for t in self.tracks if any(a in kept for a in _track_actions(t))]
        for track in self.tracks:
            if track not in kept_tracks:
                anim.nla_tracks.remove(track)
        _remove_unused([a for a in self.actions if a not in kept])
        for action in kept:
            _drop_duplicates(anim, action)
        why = "kept" if keep else "edited"
        if self.active is not None and self.active in kept and anim.action is not self.active:
            _push(anim, self.active, f"{self.active.name} ({why})", slot, mute=True)
        for action in kept:
            action[TAG_KEPT] = 1
            action.name = f"{action.name} ({why})"
        self.kept_edited = [a.name for a in edited]
        for track in kept_tracks:
            track.name = f"{track.name} ({why})"
            for strip in track.strips:
                strip.mute = True


def _layer(obj, anim, strip_name, made, previous, driven, timing, options, changes, edges=None):
    """LAYER placement; returns the pose track that the new one replaces (or None)."""
    frame_start, count, fps = timing
    user_action = previous.user_action
    if user_action is not None:  # below the gestures, playing as it did when active
        track, strip = _push(anim, user_action, user_action.name, compat.active_slot(anim),
                             _own_range(user_action, frame_start, count))
        changes.tracks.append(track)
        strip.blend_type, strip.extrapolation = anim.action_blend_type, anim.action_extrapolation
    elif previous.active is not None and previous.before is not None:
        # a Replace result gives way to layers: the user's own Action, kept muted by Replace, plays again
        _play_again(previous.before, anim, changes)
    if user_action is not None or previous.active is not None:
        anim.action = None
    old_pose = None
    pose = _pose_action(obj, anim, driven, changes, edges, (frame_start, frame_start + count - 1),
                        gestures_playing=previous.active is not None)
    if pose is not None:
        action, slot, old_pose, span = pose
        track, strip = _push(anim, action, POSE_TRACK, slot, span, after=old_pose or _below_ours(anim))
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
            track, _strip = _push(anim, user_action, f"{BEFORE_PREFIX}{user_action.name}",
                                  compat.active_slot(anim), mute=True)
            changes.tracks.append(track)
    for action, slot in made[1:]:
        track, strip = _push(anim, action, _track_name(strip_name, action[TAG_TAKE]), slot, mute=True)
        strip.name = action[TAG_TAKE]
        changes.tracks.append(track)
    compat.assign_action(obj, made[0][0], made[0][1])


# --- edits, kept takes and the rig's own keys -----------------------------------------------------

_KEY_ARRAYS = (("co", 2, np.float32), ("handle_left", 2, np.float32), ("handle_right", 2, np.float32),
               ("interpolation", 1, np.int32), ("handle_left_type", 1, np.int32),
               ("handle_right_type", 1, np.int32), ("easing", 1, np.int32))


def _key_arrays(curve) -> dict:
    count = len(curve.keyframe_points)
    arrays = {}
    for name, width, dtype in _KEY_ARRAYS:
        values = np.zeros(count * width, dtype=dtype)
        curve.keyframe_points.foreach_get(name, values)
        arrays[name] = values.reshape(count, width) if width > 1 else values
    return arrays


def _set_key_arrays(curve, arrays) -> dict:
    """The curve's keys replaced by `arrays` (as _key_arrays gives them), handles as given.
    Returns them as _key_arrays would read them back."""
    points = curve.keyframe_points
    points.clear()
    points.add(len(arrays["co"]))
    held = {name: np.ascontiguousarray(arrays[name], dtype=dtype).reshape((-1, width) if width > 1 else -1)
            for name, width, dtype in _KEY_ARRAYS}
    for name, _width, _dtype in _KEY_ARRAYS:   # co last: handles and types of the new keys first
        if name != "co":
            points.foreach_set(name, held[name].ravel())
    points.foreach_set("co", held["co"].ravel())
    return held


def fingerprint(action, read=None) -> str:
    """A digest of every key of `action` (frames, values, handles, interpolation). `read`: the
    curves' _key_arrays by (data path, index), taken from there where they are and added."""
    import hashlib

    read = {} if read is None else read
    digest = hashlib.blake2b(digest_size=16)
    for curve in sorted(compat.action_fcurves(action), key=lambda c: (c.data_path, c.array_index)):
        digest.update(f"{curve.data_path}[{curve.array_index}]".encode())
        key = (curve.data_path, curve.array_index)
        if key not in read:
            read[key] = _key_arrays(curve)
        for name, values in read[key].items():
            digest.update(name.encode())
            digest.update(np.ascontiguousarray(values).tobytes())
    return digest.hexdigest()


def is_edited(action, read=None) -> bool:
    """Whether the user changed the keys of a take since it was written (read: as fingerprint's)."""
    stored = action.get(TAG_FINGERPRINT) if action is not None else None
    return stored is not None and stored != fingerprint(action, read)


def _drop_duplicates(anim, action) -> None:
    """Earlier kept takes of the same strip, label and keys as `action` (a batch run again on its
    own output): their tracks and Actions go, so that keeping `action` piles nothing up."""
    stamp = action.get(TAG_FINGERPRINT)
    if stamp is None or is_edited(action):
        return
    twins = [a for a in bpy.data.actions if a is not action and a.get(TAG_KEPT) and a.get(TAG_FINGERPRINT) == stamp
             and a.get(TAG_STRIP) == action.get(TAG_STRIP) and a.get(TAG_TAKE) == action.get(TAG_TAKE)
             and not is_edited(a)]
    for track in list(anim.nla_tracks):
        if any(a in twins for a in _track_actions(track)):
            anim.nla_tracks.remove(track)
    _remove_unused(twins)


def own_action(obj):
    """The rig's own Action: the active one when it is no result, else the lowest NLA strip's that
    is none (Layer moves it onto a track below the gestures, Replace onto "Before gestures")."""
    anim = obj.animation_data
    if anim is None:
        return None
    if anim.action is not None and not _is_ours(anim.action):
        return anim.action
    for track in anim.nla_tracks:
        for strip in track.strips:
            if strip.action is not None and not _is_ours(strip.action):
                return strip.action
    return None


# --- a regenerated range ------------------------------------------------------------------------

def join_windows(obj, action, frame_start, frame_count, start, end, margin, search) -> dict:
    """{bone: {path: (first, stop)}}: the take frames each channel group of `action` may change to
    regenerate take frames [start, end): from its last key within `search` frames before the range
    (preferring one at least `margin` before it) to its first key within `search` after it, so that
    every key outside stays as it is and the curve outside plays bit for bit; without such a key,
    `margin` frames beyond the range (the curve is split there, exactly up to float rounding)."""
    groups = {}
    for curve in compat.action_fcurves(action, obj):
        bone = curve.data_path.split('"')[1] if curve.data_path.startswith('pose.bones["') else None
        path = curve.data_path.rsplit(".", 1)[-1] if bone is not None else None
        if path in ("rotation_quaternion", "rotation_euler", "rotation_axis_angle", "location"):
            groups.setdefault(bone, {}).setdefault(path, []).append(curve)
    left, right = start - 1, end      # the last frame before the range, the first after it
    windows = {}
    for bone, entry in groups.items():
        for path, curves in entry.items():
            key_frames = [_key_frames(c) for c in curves]
            keyed = _join_key(key_frames, frame_start + start - search, frame_start + start - margin, last=True)
            keyed = keyed if keyed is not None else _join_key(key_frames, frame_start + start - margin, frame_start + start,
                                                             last=True)
            first = keyed - frame_start if keyed is not None else start - margin
            keyed = _join_key(key_frames, frame_start + end - 1 + margin, frame_start + end - 1 + search, last=False)
            keyed = keyed if keyed is not None else _join_key(key_frames, frame_start + end - 1,
                                                             frame_start + end - 1 + margin, last=False)
            last = keyed - frame_start if keyed is not None else end - 1 + margin
            windows.setdefault(bone, {})[path] = (max(0, min(first, left + 1)), min(frame_count, max(last, right - 1) + 1))
    return windows


def replace_range(obj, action, frame_start, windows, channels, options=None, read=None) -> int:
    """The keys of take `action` inside each channel group's window ({bone: {path: (first,
    stop)}}: frames of the take from `frame_start`, join_windows) replaced by keys fitted to
    `channels` ({bone: {path: (frames, k)}}, every frame of the take); every key outside is kept
    as it is, so the take plays there as before (a window edge without a key splits the curve
    there). `read`: the curves' _key_arrays by (data path, index) read before, taken from there
    and updated where keys are written. Returns the number of keys written."""
    options = options or WriteOptions()
    read = {} if read is None else read
    curves = {(c.data_path, c.array_index): c for c in compat.action_fcurves(action, obj)}
    groups = []   # (curves, kind, new values on frames a..b, a, b, tolerance) of every group to replace
    for bone, entry in channels.items():
        for path, values in entry.items():
            window = windows.get(bone, {}).get(path)
            kind = _curve_kind(obj, bone, path)
            if window is None or (kind not in cv.ROTATION_KINDS and kind != "LOCATION"):
                continue
            group = [curves.get((_bone_path(bone, path), i)) for i in range(np.shape(values)[1])]
            if any(c is None or len(c.keyframe_points) == 0 for c in group):
                continue   # a channel the take does not key: left alone
            a, b = frame_start + window[0], frame_start + window[1] - 1
            if b - a < 2:
                continue
            tolerance = options.tolerance_deg
            if bone in options.chain_bones:
                tolerance = min(tolerance, cv.CHAIN_TOLERANCE_DEG)
            elif bone in options.finger_bones:
                tolerance *= cv.FINGER_TOLERANCE_SCALE
            groups.append((group, kind, np.asarray(values, dtype=np.float64)[a - frame_start:b - frame_start + 1],
                           a, b, cv.default_tolerance(kind, tolerance)))
    arrays = [[read.get((c.data_path, c.array_index)) or _key_arrays(c) for c in group[0]] for group in groups]
    played = iter(_played([c for group in groups for c in group[0]], [k for keyed in arrays for k in keyed],
                          [np.arange(g[3], g[4] + 1) for g in groups for _c in g[0]]))
    moved = []
    for (group, kind, values, a, b, tolerance), keyed in zip(groups, arrays):
        old = np.stack([next(played) for _c in group], axis=1)
        new = _aligned(values, old, 0, kind)
        new[0], new[-1] = old[0], old[-1]
        if cv.curve_error(new, old, kind).max() > 0.5 * tolerance:   # else a bone held still: its keys stay
            moved.append((group, kind, new, a, b, tolerance, keyed))
    inner = {}   # group number -> (the kept frames' indices inside the window, their slopes or None)
    for kind in {m[1] for m in moved}:
        numbers = [n for n, m in enumerate(moved) if m[1] == kind]
        if options.keys == "EVERY_FRAME":
            inner.update({n: (np.arange(1, len(moved[n][2]) - 1), None) for n in numbers})
            continue
        references = [cv.channel_rotations(moved[n][2], kind) if kind in cv.ROTATION_KINDS else None for n in numbers]
        for width in {moved[n][2].shape[1] for n in numbers}:   # one reduction per kind and width
            same = [(n, r) for n, r in zip(numbers, references) if moved[n][2].shape[1] == width]
            reduced = cv.reduce_key_groups([moved[n][2] for n, _r in same], kind, [moved[n][5] for n, _r in same],
                                           [r for _n, r in same])
            for (n, _r), keys in zip(same, reduced):
                interior = (keys.indices > 0) & (keys.indices < len(moved[n][2]) - 1)
                inner[n] = (keys.indices[interior], keys.slopes[interior])
    written = 0
    for n, (group, _kind, new, a, b, _tolerance, keyed) in enumerate(moved):
        kept, slopes = inner[n]
        frames = np.arange(a, b + 1)
        for index, (curve, keys) in enumerate(zip(group, keyed)):   # split: no-ops where the group has keys there
            read[(curve.data_path, curve.array_index)] = _set_key_arrays(
                curve, _joined_keys(_split(_split(keys, a), b), a, b, frames[kept], new[kept, index],
                                    None if slopes is None else slopes[:, index]))
        written += len(kept) * len(group)
    return written


def _key_frames(curve) -> np.ndarray:
    """The frames of a curve's keys."""
    co = np.zeros(2 * len(curve.keyframe_points), dtype=np.float32)
    curve.keyframe_points.foreach_get("co", co)
    return co[0::2]


def _join_key(frames_of_curves, low, high, last):
    """A whole frame in [low, high] where every curve of the group has a key (the last or first
    such), or None."""
    common = None
    for x in frames_of_curves:
        whole = np.round(x)
        frames = set(x[(np.abs(x - whole) < 1e-4) & (low <= whole) & (whole <= high)].tolist())
        common = frames if common is None else common & frames
    if not common:
        return None
    return int(round(max(common) if last else min(common)))


def _cubic(p0, p1, p2, p3, u):
    """The cubic Bezier of control values p0..p3 at u (arrays alike)."""
    v = 1.0 - u
    return v * v * v * p0 + 3 * v * v * u * p1 + 3 * v * u * u * p2 + u * u * u * p3


def _bezier_parameter(p0, p1, p2, p3, x):
    """u in [0, 1] where Bezier segments (their control points' x, arrays alike) reach x: Newton's
    steps inside a shrinking bracket (x(u) increases over each segment), bisection where a step
    would leave it."""
    p0, p1, p2, p3, x = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (p0, p1, p2, p3, x)))
    low, high = np.zeros(x.shape), np.ones(x.shape)
    u = np.clip((x - p0) / np.maximum(p3 - p0, 1e-300), 0.0, 1.0)
    for _ in range(16):
        error = _cubic(p0, p1, p2, p3, u) - x
        if not error.size or np.abs(error).max() < 1e-9:   # frames: well below float32 keys' rounding
            break
        v = 1.0 - u
        slope = 3 * (v * v * (p1 - p0) + 2 * v * u * (p2 - p1) + u * u * (p3 - p2))
        low, high = np.where(error < 0, u, low), np.where(error > 0, u, high)
        step = u - error / np.where(slope > 1e-12, slope, 1.0)
        u = np.where((slope > 1e-12) & (step > low) & (step < high), step, 0.5 * (low + high))
    return u


def _played(curves, arrays, frames) -> list:
    """What each curve plays on its frames (curves, their keys as _key_arrays reads them, and an
    array of frames inside its keys' span for each): the keys' own segments, all curves at once in
    numpy where Blender's evaluation is theirs alone (constant, linear and Bezier keys, no
    modifiers), else curve.evaluate frame by frame."""
    out = [None] * len(curves)
    own = [n for n, (curve, keyed) in enumerate(zip(curves, arrays))
           if not len(curve.modifiers) and len(keyed["co"]) > 1]
    if own:
        # every curve's keys end to end, each curve shifted past the one before: one searchsorted
        # finds each frame's segment k -> k + 1 in its own curve
        co = np.concatenate([arrays[n]["co"] for n in own]).astype(np.float64)
        right = np.concatenate([arrays[n]["handle_right"] for n in own]).astype(np.float64)
        left = np.concatenate([arrays[n]["handle_left"] for n in own]).astype(np.float64)
        interpolation = np.concatenate([arrays[n]["interpolation"] for n in own])
        counts = np.array([len(arrays[n]["co"]) for n in own])
        at = [np.asarray(frames[n], dtype=np.float64) for n in own]
        sizes = np.array([len(x) for x in at])
        at = np.concatenate(at)
        first = np.repeat(np.cumsum(counts) - counts, sizes)          # each frame's curve's first key
        last = first + np.repeat(counts, sizes) - 1
        shift = np.ptp(np.concatenate([co[:, 0], at])) + 10.0
        curve_of_key, curve_of_frame = np.repeat(np.arange(len(own)), counts), np.repeat(np.arange(len(own)), sizes)
        k = np.searchsorted(co[:, 0] + shift * curve_of_key, at + shift * curve_of_frame, side="right") - 1
        k = np.clip(k, first, last - 1)
        # a curve whose frames leave its keys' span, or that has other interpolations, is Blender's
        outside = (at < co[first, 0]) | (at > co[last, 0])
        allowed = np.isin(interpolation, (INTERPOLATION_CONSTANT, INTERPOLATION_LINEAR, INTERPOLATION_BEZIER))
        allowed[np.cumsum(counts) - 1] = True   # a curve's last key starts no segment
        bad = np.zeros(len(own), dtype=bool)
        np.logical_or.at(bad, curve_of_frame, outside)
        np.logical_or.at(bad, curve_of_key, ~allowed)
        good = ~bad[curve_of_frame]
        k, at = k[good], at[good]
        values = _segments_played(co[k], right[k], left[k + 1], co[k + 1], interpolation[k], at)
        kept = [n for m, n in enumerate(own) if not bad[m]]
        for n, part in zip(kept, np.split(values, np.cumsum(sizes[~bad])[:-1])):
            out[n] = part
    for n, (curve, at) in enumerate(zip(curves, frames)):
        if out[n] is None:
            out[n] = np.array([curve.evaluate(float(f)) for f in np.asarray(at, dtype=np.float64)])
    return out


def _segments_played(p0, p1, p2, p3, kinds, at):
    """The values at frames `at` of segments from key p0 to key p3 (x, y), with p0's right and p3's
    left handle p1, p2 and p0's interpolation `kinds`: Blender's evaluation of each segment."""
    length = p3[:, 0] - p0[:, 0]

    def shortened(key, handle):   # as Blender plays a handle reaching past the segment's other key
        reach = np.abs(key[:, 0] - handle[:, 0])
        return key - np.where(reach > length, length / np.maximum(reach, 1e-300), 1.0)[:, None] * (key - handle)

    p1, p2 = shortened(p0, p1), shortened(p3, p2)
    u = _bezier_parameter(p0[:, 0], p1[:, 0], p2[:, 0], p3[:, 0], at)
    bezier = _cubic(p0[:, 1], p1[:, 1], p2[:, 1], p3[:, 1], u)
    linear = p0[:, 1] + (p3[:, 1] - p0[:, 1]) * (at - p0[:, 0]) / np.maximum(length, 1e-300)
    values = np.where(kinds == INTERPOLATION_BEZIER, bezier, np.where(kinds == INTERPOLATION_LINEAR, linear, p0[:, 1]))
    return np.where(np.abs(at - p3[:, 0]) < 1e-9, p3[:, 1], np.where(np.abs(at - p0[:, 0]) < 1e-9, p0[:, 1], values))


def _split(keyed, frame):
    """The keys with one more at `frame` on the curve they make (a Bezier segment split exactly
    by de Casteljau; linear and constant segments at their value there). No-op where a key is."""
    co = keyed["co"].astype(np.float64)
    if np.any(np.abs(co[:, 0] - frame) < 1e-4) or frame <= co[0, 0] or frame >= co[-1, 0]:
        return keyed
    k = int(np.searchsorted(co[:, 0], frame)) - 1   # the segment k -> k + 1 holds the frame
    out = {name: np.insert(values, k + 1, values[k], axis=0) for name, values in keyed.items()}
    p0, p3 = co[k], co[k + 1]
    interpolation = int(keyed["interpolation"][k])
    if interpolation == INTERPOLATION_BEZIER:
        p1, p2 = keyed["handle_right"][k].astype(np.float64), keyed["handle_left"][k + 1].astype(np.float64)
        u = float(_bezier_parameter(p0[0], p1[0], p2[0], p3[0], np.float64(frame)))
        p01, p12, p23 = p0 + u * (p1 - p0), p1 + u * (p2 - p1), p2 + u * (p3 - p2)
        p012, p123 = p01 + u * (p12 - p01), p12 + u * (p23 - p12)
        point = p012 + u * (p123 - p012)
        point[0] = frame
        out["handle_right"][k] = p01
        out["co"][k + 1], out["handle_left"][k + 1], out["handle_right"][k + 1] = point, p012, p123
        out["handle_left"][k + 2] = p23
        out["handle_left_type"][k + 1] = out["handle_right_type"][k + 1] = HANDLE_ALIGNED
        out["handle_right_type"][k] = out["handle_left_type"][k + 2] = HANDLE_FREE
        if out["handle_left_type"][k] != HANDLE_FREE:
            out["handle_left_type"][k] = HANDLE_FREE
        if out["handle_right_type"][k + 2] != HANDLE_FREE:
            out["handle_right_type"][k + 2] = HANDLE_FREE
    else:
        value = p0[1] if interpolation == INTERPOLATION_CONSTANT else p0[1] + (p3[1] - p0[1]) * (frame - p0[0]) / (p3[0] - p0[0])
        out["co"][k + 1] = (frame, value)
        out["handle_left"][k + 1] = out["handle_right"][k + 1] = (frame, value)
    return out


def _joined_keys(keyed, a, b, frames, values, slopes):
    """The old keys up to frame `a` and from frame `b`, the new ones between: key a's right
    handle and key b's left keep their direction, at a third of the new neighbouring interval."""
    x = keyed["co"][:, 0]
    before = np.flatnonzero(x <= a + 1e-4)
    after = np.flatnonzero(x >= b - 1e-4)
    count = len(frames)
    new = {"co": np.stack([frames, values], axis=1) if count else np.zeros((0, 2)),
           "interpolation": np.full(count, INTERPOLATION_LINEAR if slopes is None else INTERPOLATION_BEZIER),
           "handle_left_type": np.full(count, HANDLE_ALIGNED), "handle_right_type": np.full(count, HANDLE_ALIGNED),
           "easing": np.zeros(count, dtype=np.int32)}
    at = np.concatenate([[a], frames, [b]]).astype(np.float64)
    gaps = np.diff(at) / 3.0
    slope = np.zeros(count) if slopes is None else slopes
    new["handle_left"] = np.stack([frames - gaps[:-1], values - slope * gaps[:-1]], axis=1) if count else np.zeros((0, 2))
    new["handle_right"] = np.stack([frames + gaps[1:], values + slope * gaps[1:]], axis=1) if count else np.zeros((0, 2))
    out = {name: np.concatenate([keyed[name][before], new[name].astype(keyed[name].dtype), keyed[name][after]])
           for name in keyed}
    ka, kb = len(before) - 1, len(before) + count
    for k, side, gap in ((ka, "handle_right", gaps[0]), (kb, "handle_left", gaps[-1])):
        co = out["co"][k].astype(np.float64)
        handle = out[side][k].astype(np.float64) - co
        if abs(handle[0]) > 1e-9:
            out[side][k] = co + handle * (gap / abs(handle[0]))
        else:
            out[side][k] = co + np.array([gap if side == "handle_right" else -gap, 0.0])
        out[f"{side}_type"][k] = HANDLE_FREE if out[f"{side}_type"][k] == HANDLE_FREE else HANDLE_ALIGNED
        other = "handle_left_type" if side == "handle_right" else "handle_right_type"
        if out[other][k] not in (HANDLE_FREE, HANDLE_ALIGNED):   # automatic handles would move again
            out[other][k] = HANDLE_ALIGNED
    out["interpolation"][ka] = INTERPOLATION_LINEAR if slopes is None else INTERPOLATION_BEZIER
    return out


def _aligned(values, old, at, kind):
    """New channel values written as the old curve writes the same rotation at index `at` (the
    window's edge): quaternions on the old one's hemisphere, Euler angles in its family and turn."""
    values = np.array(values, dtype=np.float64, copy=True)
    if kind == "QUATERNION" and np.dot(values[at], old[at]) < 0:
        values = -values
    elif kind in cv.EULER_MODES:
        values = cv.gimbal_safe_euler(cv.channel_rotations(values, kind), kind)
        order = kind.lower()
        flipped = values.copy()
        for position, axis in enumerate(order):
            c = "xyz".index(axis)
            flipped[:, c] = values[:, c] + np.pi if position != 1 else np.pi - values[:, c]
        best = None
        for candidate in (values, flipped):
            shifted = candidate + 2 * np.pi * np.round((old[at] - candidate[at]) / (2 * np.pi))
            distance = np.abs(shifted[at] - old[at]).sum()
            if best is None or distance < best[0]:
                best = (distance, shifted)
        values = best[1]
    return values
