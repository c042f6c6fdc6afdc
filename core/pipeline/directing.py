"""Directing a take, on any skeleton (bpy-free): energy over time, keyed poses the take passes
through, and a range sampled again and joined to the take around it.

The same functions serve the command line (its output skeleton) and the add-on's job (a rig's
bones, each in its own local rotation space), so a constraint holds for the bones it names
whatever the rig. Rotations are xyzw quaternions (T, J, 4) of each joint's local rotation.
docs/reports/DIRECTING.md says why each works as it does and what it costs.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import validation as check
from ..errors import ArgumentError
from ..motion import rotations as rot
from .rhythm import RhythmMap

KEY_REACH_S = 0.6        # a keyed pose reaches at least this far into the take on each side
MAX_KEY_REACH_S = 1.5    # and at most this far, however far the key lies from the take
# the pull toward a key moves a bone at most this share of its own 99th-percentile speed in the
# take (a far key reaches further), so that the approach is no faster than the take's gestures
KEY_SPEED_SHARE = 0.4
JOIN_MARGIN_S = 0.25     # a regenerated range joins the take this far outside it on each side
RANGE_CONTEXT_S = 0.25   # speech sampled on each side of the frames a regenerated range may change
# the offset from the new sample to the old take fades over half the join window, within these
# (one length for every joint: a chain of bones blends as one, leaning no way neither take leans)
MIN_JOIN_S = 0.3
MAX_JOIN_S = 1.5
# the old take's velocity and acceleration at a join fade over these: extrapolated over the whole
# join they would drift the pose away from both takes, faster they would add a jerk
JOIN_VELOCITY_S = 0.5
JOIN_ACCELERATION_S = 0.3
SMOOTHSTEP_SLOPE = 15.0 / 8.0   # the largest slope of the quintic smoothstep over a unit interval


# --- energy ---------------------------------------------------------------------------------

@dataclass
class Energy:
    """Gesture amplitude over time: `values` (check.ENERGY_RANGE, 1 = the take unchanged) at
    `times` in seconds, linear in between and held beyond the ends."""
    times: np.ndarray
    values: np.ndarray

    def __post_init__(self):
        self.times = np.atleast_1d(np.asarray(self.times, dtype=np.float64))
        self.values = np.atleast_1d(np.asarray(self.values, dtype=np.float64))
        if self.times.ndim != 1 or self.times.shape != self.values.shape or len(self.times) == 0:
            raise ArgumentError("an energy curve needs one value per time (two equal-length lists, at least one point)")
        if not (np.isfinite(self.times).all() and np.isfinite(self.values).all()):
            raise ArgumentError("the energy curve holds a value that is not a finite number")
        if np.any(np.diff(self.times) <= 0):
            raise ArgumentError("the energy curve's times must increase from one point to the next")
        low, high = check.ENERGY_RANGE
        if self.values.min() < low or self.values.max() > high:
            raise ArgumentError(f"energy must be between {low:g} and {high:g} (1 = unchanged), "
                                f"got {self.values.min():g} .. {self.values.max():g}")

    @classmethod
    def constant(cls, value) -> "Energy":
        return cls(np.zeros(1), np.array([check.number("energy", value)]))

    @classmethod
    def per_frame(cls, values, fps: float) -> "Energy":
        """One value per frame of a take at `fps` (frame k at k / fps seconds)."""
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        return cls(np.arange(len(values)) / float(fps), values)

    @classmethod
    def read_csv(cls, path) -> "Energy":
        """Rows `time in seconds, energy`; a header row, blank lines and '#' comments are skipped."""
        try:
            text = Path(path).read_text(encoding="utf-8-sig")
        except (OSError, UnicodeDecodeError) as error:
            raise ArgumentError(f"cannot read the energy curve {path}: {error}") from error
        rows, header = [], True
        for number, line in enumerate(text.splitlines(), start=1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            cells = [c.strip() for c in line.replace(";", ",").split(",")]
            try:
                rows.append((float(cells[0]), float(cells[1])))
            except (ValueError, IndexError):
                if not header:
                    raise ArgumentError(f"{path}: line {number} is not 'time, energy' ({line!r})") from None
            header = False   # only the first row may be a header
        if not rows:
            raise ArgumentError(f"{path}: no 'time, energy' rows")
        times, values = np.array(rows).T
        return cls(times, values)

    def at(self, times) -> np.ndarray:
        return np.interp(np.asarray(times, dtype=np.float64), self.times, self.values)

    def later(self, seconds: float) -> "Energy":
        """The curve of a clip starting `seconds` into this one."""
        return Energy(self.times - float(seconds), self.values)


def energy_curve(energy) -> Energy | None:
    """An Energy from what a caller gives: None, a number, or an Energy."""
    if energy is None or isinstance(energy, Energy):
        return energy
    return Energy.constant(energy)


def energy_gain(energy, frames: int, fps: float) -> np.ndarray | None:
    """(frames,) energy at each frame of a take at `fps`; None where it is 1 on every frame, so
    that the take is left as it is, bit for bit."""
    energy = energy_curve(energy)
    if energy is None:
        return None
    gain = energy.at(np.arange(int(frames)) / float(fps))
    return None if np.all(gain == 1.0) else gain


def with_energy(rhythm: RhythmMap | None, gain: np.ndarray | None) -> RhythmMap | None:
    """The speech rhythm's map with the energy on top: its gain times the energy (the gestures
    scaled around their slow component, core.pipeline.rhythm.apply_rhythm)."""
    if gain is None:
        return rhythm
    if rhythm is None:
        return RhythmMap(gain, None)
    scaled = rhythm.gain * (gain if np.ndim(rhythm.gain) == 1 else gain[:, None])
    return RhythmMap(scaled, rhythm.clock)


# --- shared curves --------------------------------------------------------------------------

def smoothstep(u):
    """The quintic 0 -> 1 on [0, 1] with zero first and second derivatives at both ends."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (u * (6.0 * u - 15.0) + 10.0)


def step_speed(quaternions) -> np.ndarray:
    """(T - 1, J) angle in radians between consecutive frames of (T, J, 4) rotations."""
    q = rot.quat_normalize(quaternions)
    dots = np.abs(np.sum(q[1:] * q[:-1], axis=-1))
    return 2.0 * np.arccos(np.clip(dots, -1.0, 1.0))


def _typical_speed(quaternions) -> np.ndarray:
    """(J,) each joint's 99th-percentile step in radians per frame (a floor for still joints)."""
    if len(quaternions) < 2:
        return np.full(quaternions.shape[1], 1e-3)
    return np.maximum(np.percentile(step_speed(quaternions), 99, axis=0), 1e-3)


def _reach(size, speed, fps, shortest_s, longest_s) -> float:
    """Frames over which an offset of `size` radians fades so that it adds at most
    KEY_SPEED_SHARE x `speed` (radians per frame), within [shortest_s, longest_s] seconds."""
    wanted = SMOOTHSTEP_SLOPE * float(size) / (KEY_SPEED_SHARE * float(speed))
    return float(np.clip(wanted, shortest_s * fps, max(longest_s, shortest_s) * fps))


# --- keyed poses ----------------------------------------------------------------------------

def follow_keys(quaternions, keys: dict, fps: float, anchors=()) -> np.ndarray:
    """The take passing through keyed poses: `quaternions` (T, J, 4) local rotations, `keys`
    {joint: {frame: (4,) xyzw}}. At each key the rotation from the take to the keyed pose (an
    exp-map) becomes an offset that fades in before the key and out after it over its reach
    (KEY_REACH_S .. MAX_KEY_REACH_S, longer for a key far from the take), on a quintic that is
    smooth to the second derivative; between keys closer than their reaches the offsets are
    interpolated, so that every key is hit exactly and none holds. The take's own motion goes
    on under the offset: it moves through the key. `anchors`: frames where the take must stay
    as it is (a regenerated range's ends). Frames the offsets do not reach are returned as given,
    bit for bit."""
    q = np.array(quaternions, dtype=np.float64, copy=True)
    frames = q.shape[0]
    if frames == 0 or not keys:
        return q
    speed = _typical_speed(q)
    anchors = sorted({int(a) for a in anchors if 0 <= int(a) < frames})
    for joint, poses in keys.items():
        joint = int(joint)
        own = sorted((int(f), np.asarray(v, dtype=np.float64)) for f, v in poses.items() if 0 <= int(f) < frames)
        own = [(f, v) for f, v in own if f not in anchors]
        if not own:
            continue
        take = rot.quat_normalize(q[:, joint])
        targets = rot.quat_normalize(np.stack([v for _f, v in own]))
        at = np.array([f for f, _v in own])
        # each the shortest rotation to its key (at most half a turn: no spin on the way)
        deltas = rot.quat_to_expmap(rot.quat_mul(targets, rot.quat_inv(take[at])))
        points = [(f, d, _reach(np.linalg.norm(d), speed[joint], fps, KEY_REACH_S, MAX_KEY_REACH_S))
                  for f, d in zip(at, deltas)]
        points += [(a, np.zeros(3), 0.0) for a in anchors]
        offset, reached = _offsets(frames, sorted(points, key=lambda p: p[0]))
        if not reached.any():
            continue
        moved = rot.quat_mul(rot.expmap_to_quat(offset[reached]), take[reached])
        # the hemisphere of the take's own quaternions: channels stay continuous
        moved *= np.where(np.sum(moved * q[reached, joint], axis=-1, keepdims=True) < 0, -1.0, 1.0)
        q[reached, joint] = moved
    return q


def _offsets(frames, points):
    """(frames, 3) offsets through `points` [(frame, offset, reach in frames)] and the mask of
    the frames they reach."""
    offset = np.zeros((frames, 3))
    reached = np.zeros(frames, dtype=bool)
    t = np.arange(frames, dtype=np.float64)

    def fade(centre, value, reach, direction):
        """value at `centre`, fading to 0 over `reach` frames toward `direction` (+1 / -1)."""
        if reach <= 0 or not np.any(value):
            return
        lo, hi = (centre, centre + reach) if direction > 0 else (centre - reach, centre)
        span = (t > lo - 1e-9) & (t < hi + 1e-9) & (t != centre)
        weight = 1.0 - smoothstep(np.abs(t[span] - centre) / reach)
        offset[span] += weight[:, None] * value
        reached[span] = True

    first, last = points[0], points[-1]
    fade(first[0], first[1], first[2], -1)
    fade(last[0], last[1], last[2], +1)
    for (f0, d0, r0), (f1, d1, r1) in zip(points[:-1], points[1:]):
        if f1 - f0 <= r0 + r1:   # close keys: one curve from the first offset to the next
            span = (t > f0) & (t < f1)
            weight = smoothstep((t[span] - f0) / (f1 - f0))
            offset[span] += (1.0 - weight)[:, None] * d0 + weight[:, None] * d1
            reached[span] |= bool(np.any(d0) or np.any(d1))
        else:
            fade(f0, d0, r0, +1)
            fade(f1, d1, r1, -1)
    for f, d, _r in points:
        offset[f] = d
        reached[f] |= bool(np.any(d))
    return offset, reached


def motion_keys(motion, poses: dict) -> dict:
    """{joint index: {frame: xyzw}} from {frame: {joint name: xyzw}} on `motion`'s skeleton
    (the command line's poses file), with a clear error for a name or frame it lacks."""
    names = motion.skeleton.names
    keys = {}
    for frame, pose in poses.items():
        frame = int(frame)
        if not 0 <= frame < motion.num_frames:
            raise ArgumentError(f"keyed pose at frame {frame}: the take has frames 0 to {motion.num_frames - 1}")
        for name, quaternion in pose.items():
            if name not in names:
                raise ArgumentError(f"keyed pose at frame {frame}: no joint {name!r} in the output skeleton "
                                    f"(its joints: {', '.join(names[:12])}{', ...' if len(names) > 12 else ''})")
            keys.setdefault(names.index(name), {})[frame] = quaternion
    return keys


def follow_motion_keys(motion, keys: dict, anchors=()):
    """follow_keys on a core Motion's local rotations (exp-maps): a new Motion."""
    if not keys:
        return motion
    q = follow_keys(rot.expmap_to_quat(motion.rotations), keys, motion.fps, anchors)
    out = _copy_motion(motion)
    changed = sorted(int(j) for j in keys)
    out.rotations[:, changed] = rot.quat_to_expmap_continuous(q[:, changed], axis=0)
    return out


def _copy_motion(motion):
    from dataclasses import replace
    return replace(motion, rotations=motion.rotations.copy(), root_positions=motion.root_positions.copy())


def read_poses(path) -> dict:
    """A poses file (JSON): {"poses": {frame: {joint: [x, y, z, w]}}} (or the mapping itself),
    frames counted from 0 at the output's frame rate, local rotations of the output skeleton as
    quaternions xyzw (or {"expmap": [x, y, z]}, axis times angle in radians)."""
    import json

    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise ArgumentError(f"cannot read the poses file {path}: {error}") from error
    poses = data.get("poses", data) if isinstance(data, dict) else None
    if not isinstance(poses, dict) or not poses:
        raise ArgumentError(f"{path}: expected {{\"poses\": {{frame: {{joint: [x, y, z, w]}}}}}}")
    out = {}
    for frame, pose in poses.items():
        try:
            number = int(frame)
        except ValueError:
            raise ArgumentError(f"{path}: {frame!r} is not a frame number") from None
        if not isinstance(pose, dict):
            raise ArgumentError(f"{path}: the pose at frame {frame} must map joint names to rotations")
        for joint, value in pose.items():
            out.setdefault(number, {})[joint] = _rotation(value, f"{path}: frame {frame}, joint {joint!r}")
    return out


def _rotation(value, where) -> np.ndarray:
    if isinstance(value, dict) and "expmap" in value:
        r = np.asarray(value["expmap"], dtype=np.float64)
        if r.shape != (3,) or not np.isfinite(r).all():
            raise ArgumentError(f"{where}: an exp-map is three finite numbers")
        return rot.expmap_to_quat(r)
    q = np.asarray(value, dtype=np.float64) if isinstance(value, (list, tuple)) else np.zeros(0)
    if q.shape != (4,) or not np.isfinite(q).all() or np.linalg.norm(q) < 1e-6:
        raise ArgumentError(f"{where}: a rotation is a quaternion [x, y, z, w] or {{\"expmap\": [x, y, z]}}")
    return q / np.linalg.norm(q)


# --- regenerate a range ---------------------------------------------------------------------

def join_window(frames: int, start: int, end: int, fps: float) -> tuple:
    """(first, stop): the frames a regenerated [start, end) may change, JOIN_MARGIN_S beyond it
    on each side within the take."""
    start, end = int(start), int(end)
    if not 0 <= start < end <= frames:
        raise ArgumentError(f"the range to regenerate, frames {start} to {end - 1}, must lie inside the take "
                            f"(frames 0 to {frames - 1}) and hold at least one frame")
    margin = int(round(JOIN_MARGIN_S * fps))
    return max(0, start - margin), min(frames, end + margin)


def sampled_window(frames: int, first: int, stop: int, fps: float) -> tuple:
    """(first, stop): the frames to sample again for a range that may change take frames
    [first, stop): those and RANGE_CONTEXT_S of speech on each side, within the take."""
    context = int(round(RANGE_CONTEXT_S * fps))
    return max(0, int(first) - context), min(int(frames), int(stop) + context)


def join_rotations(old, new, start: int, end: int, fps: float, window=None) -> np.ndarray:
    """(T, J, 4): the old take outside the join window of [start, end) (join_window, or the
    frames `window` (first, stop) that hold the range, e.g. from old keys to old keys), the new
    sample inside it, carried on an offset that starts as the rotation from the new sample to the
    old take at each end of the window, with its velocity and acceleration, and fades into the
    window on quintics (the value over half the window, MIN_JOIN_S .. MAX_JOIN_S). Continuous in
    value and velocity at both ends; frames outside the window are the old ones, bit for bit."""
    old = np.asarray(old, dtype=np.float64)
    new = rot.quat_normalize(np.asarray(new, dtype=np.float64))
    first, stop = _window(len(old), start, end, fps, window)
    out = old.copy()
    window = slice(first, stop)
    # the differences one frame beyond the window too: central derivatives at its ends
    wide = slice(max(first - 1, 0), min(stop + 1, len(old)))
    diff = rot.quat_mul(rot.quat_normalize(old[wide]), rot.quat_inv(new[wide]))
    offset = _join_offset(_end_logs(diff, first > 0, stop < len(old)), stop - first, fps)
    # continuous in sign, and on the old take's hemisphere at the window's first frame
    joined = rot.quat_continuity(rot.quat_mul(rot.expmap_to_quat(offset), new[window]), axis=0)
    joined *= np.where(np.sum(joined[:1] * old[first:first + 1], axis=-1, keepdims=True) < 0, -1.0, 1.0)
    out[window] = joined
    return out


def join_values(old, new, start: int, end: int, fps: float, window=None) -> np.ndarray:
    """join_rotations for values that add (positions, scalars): (T, ...) arrays."""
    old = np.asarray(old, dtype=np.float64)
    new = np.asarray(new, dtype=np.float64)
    first, stop = _window(len(old), start, end, fps, window)
    out = old.copy()
    shape = old.shape[1:]
    wide = slice(max(first - 1, 0), min(stop + 1, len(old)))
    diff = (old[wide] - new[wide]).reshape(wide.stop - wide.start, -1, 1)
    ends = (diff[:3] if first > 0 else None, diff[::-1][:3] if stop < len(old) else None)
    offset = _join_offset(ends, stop - first, fps)
    out[first:stop] = new[first:stop] + offset.reshape(stop - first, *shape)
    return out


def _window(frames, start, end, fps, window):
    first, stop = join_window(frames, start, end, fps)
    if window is not None:
        first, stop = (int(w) for w in window)
        if not 0 <= first <= int(start) < int(end) <= stop <= frames:
            raise ArgumentError(f"the join window {first}-{stop} must hold the range {start}-{end} inside the take")
    return first, stop


def _end_logs(diff, left: bool, right: bool):
    """The rotations old x new^-1 at each end of the window that has a take beyond it, as
    exp-maps of the frame beyond, the end frame and the next one inside (left: in time order,
    right: backwards), the end frame's the shortest (at most half a turn: the fade never spins)."""
    def logs(q):
        q = q * np.where(q[1:2, ..., 3:] < 0, -1.0, 1.0)              # the end frame: w >= 0
        q = q * np.where(np.sum(q * q[1:2], axis=-1, keepdims=True) < 0, -1.0, 1.0)
        return rot.quat_to_expmap_continuous(q, axis=0)
    return (logs(diff[:3]) if left and len(diff) >= 3 else None,
            logs(diff[::-1][:3]) if right and len(diff) >= 3 else None)


def _join_offset(ends, count, fps) -> np.ndarray:
    """(count, J, k) offsets over the window: from each end with a take beyond it (`ends`, each the
    differences old - new at the frame beyond, the end frame and the next one inside, or None)
    quintic Hermites run from the difference's value, slope and curvature there (central
    differences) to zero inside, each over its own length, so the joined take continues the old
    one to second order."""
    left, right = ends
    shape = next(e for e in ends if e is not None).shape[1:] if any(e is not None for e in ends) else None
    if shape is None or count < 2:
        return np.zeros((count,) + (shape or (1, 1)))
    offset = np.zeros((count,) + shape)
    length = float(np.clip(0.5 * (count - 1), MIN_JOIN_S * fps, MAX_JOIN_S * fps))
    length = max(min(length, count - 1), 1.0)
    t = np.arange(count, dtype=np.float64)
    for side, d in ((0, left), (1, right)):
        if d is None:
            continue
        value, slope, curve = d[1], (d[2] - d[0]) / 2, d[2] - 2 * d[1] + d[0]
        moving, turning = (max(min(s * fps, count - 1), 1.0) for s in (JOIN_VELOCITY_S, JOIN_ACCELERATION_S))
        h = (_hermite_to_zero(t / length, value, 0.0, 0.0)
             + _hermite_to_zero(t / moving, 0.0, slope * moving, 0.0)
             + _hermite_to_zero(t / turning, 0.0, 0.0, curve * turning ** 2))
        offset += h if side == 0 else h[::-1]
    return offset


def _hermite_to_zero(u, value, slope, curve):
    """The quintic on [0, 1] from (value, slope, curvature) at 0 to (0, 0, 0) at 1 (in units of
    the interval), 0 beyond; u (N,), the rest arrays alike (J, k) or numbers -> (N, J, k)."""
    u = np.clip(u, 0.0, 1.0).reshape((-1,) + (1,) * max(np.ndim(v) for v in (value, slope, curve)))
    h0 = 1 - 10 * u ** 3 + 15 * u ** 4 - 6 * u ** 5
    h1 = u - 6 * u ** 3 + 8 * u ** 4 - 3 * u ** 5
    h2 = 0.5 * u ** 2 - 1.5 * u ** 3 + 1.5 * u ** 4 - 0.5 * u ** 5
    return h0 * value + h1 * slope + h2 * curve


def join_motion(old, new, start: int, end: int, anchors_keys: dict | None = None, offset: int = 0):
    """A regenerated range on core Motions of one skeleton and rate: rotations joined as
    join_rotations, root positions (and per-frame translations) as join_values; then the keyed
    poses `anchors_keys` ({joint: {frame: xyzw}}) inside the window are followed again, the
    window's ends held. `new` may be the sample of old frames offset .. offset + its length only
    (sampled_window). Frames outside the window are the old take's, bit for bit."""
    if old.skeleton.names != new.skeleton.names:
        raise ArgumentError("the previous take and the new one are on different skeletons "
                            f"({len(old.skeleton.names)} and {len(new.skeleton.names)} joints): generate the "
                            "previous take with the same options (--upper-body or not)")
    fps = old.fps
    if offset or new.num_frames != old.num_frames:   # a sample of the window: the old take around it
        if offset < 0 or offset + new.num_frames > old.num_frames:
            raise ArgumentError(f"the new sample of {new.num_frames} frames from frame {offset} does not lie inside "
                                f"the previous take (frames 0 to {old.num_frames - 1})")
        part, new = new, _copy_motion(old)
        frames = slice(offset, offset + part.num_frames)
        new.rotations[frames], new.root_positions[frames] = part.rotations, part.root_positions
        if old.translations is not None and part.translations is not None:
            new.translations = old.translations.copy()
            new.translations[frames] = part.translations
    first, stop = join_window(old.num_frames, start, end, fps)
    q = join_rotations(rot.expmap_to_quat(old.rotations), rot.expmap_to_quat(new.rotations), start, end, fps)
    if anchors_keys:
        inside = {j: {f: v for f, v in k.items() if first < int(f) < stop - 1} for j, k in anchors_keys.items()}
        q = follow_keys(q, {j: k for j, k in inside.items() if k}, fps, anchors=(first, stop - 1))
    out = _copy_motion(old)
    window = slice(first, stop)
    # the window's exp-maps continue the old take's at its first frame
    rotations = rot.quat_to_expmap_continuous(rot.quat_continuity(q[max(first - 1, 0):stop]), axis=0)
    rotations = rotations[1:] if first > 0 else rotations
    if first > 0:   # the same turn of the exp-map as the frame before the window
        rotations = _nearest_turn(rotations, old.rotations[first - 1])
    out.rotations[window] = rotations
    out.root_positions = join_values(old.root_positions, new.root_positions, start, end, fps)
    if old.translations is not None and new.translations is not None:
        out.translations = join_values(old.translations, new.translations, start, end, fps)
    return out


def _nearest_turn(rotations, previous):
    """Exp-maps (N, J, 3) with each joint's first frame as close as an equivalent exp-map gets to
    `previous` (J, 3): whole turns along its axis added or removed, then continued."""
    first = rotations[0]
    angle = np.linalg.norm(first, axis=-1, keepdims=True)
    axis = np.where(angle > 1e-9, first / np.maximum(angle, 1e-12), 0.0)
    turn = 2 * np.pi * np.round((np.sum(previous * axis, axis=-1, keepdims=True) - angle) / (2 * np.pi))
    shifted = rotations + (turn * axis)[None]
    return rot.expmap_continuity(shifted, axis=0)
