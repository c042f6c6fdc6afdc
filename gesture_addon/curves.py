"""Animation curves for keyframe writers (bpy-free, numpy only: this runs in Blender's own
Python, which has no scipy; the rotation maths is the numpy part of core.motion.rotations): Euler
channels that stay continuous and gimbal-safe, and key reduction within a tolerance measured on
the actual rotation.

Channel conventions are Blender's pose-bone channels, as `rig_channels.bone_channels` makes them:
'QUATERNION' (T, 4) w, x, y, z; 'AXIS_ANGLE' (T, 4) angle, x, y, z; Euler modes 'XYZ' ... (T, 3)
x, y, z angles in radians where mode 'XYZ' is R = Rz Ry Rx (scipy's extrinsic 'xyz'); 'LOCATION'
(T, k) lengths; 'SCALAR' (T, k) anything else (custom properties). Rotations are (T, 4) unit
quaternions x, y, z, w (the core's order).

Reduced curves are cubic Bezier segments whose handles sit at 1/3 and 2/3 of each interval: then
the curve's frame is linear in the Bezier parameter and Blender's Bezier interpolation between two
kept keys is exactly the cubic Hermite spline `hermite` evaluates here, so the error checked
while reducing is the error Blender plays back.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.motion import rotations as rot
from ..core.motion.rotations import EULER_MODES

ROTATION_KINDS = ("QUATERNION", "AXIS_ANGLE") + EULER_MODES
# Rotation error (degrees) an Euler triple may carry to stay near the previous frame's triple where
# the exact triple would jump (close to gimbal lock, where two of the three axes nearly coincide).
EULER_SLACK_DEG = 0.25
# An exact Euler step above this (degrees, largest channel) and this many times the rotation's own
# change is smoothed over the frames around it (away from gimbal lock the ratio stays below ~2).
_EULER_STEP_DEG = 2.0
_EULER_STEP_RATIO = 3.0
_EULER_WINDOW = 8
# Rotation tolerance (degrees) for bones whose errors add up along a chain to a point that must
# stay put (the hips and legs of planted feet): the ankle moves by up to the sum of each bone's
# error times its distance to the ankle, 0.1 degree on hips, thigh and shin of a 0.9 m leg <= 4 mm.
CHAIN_TOLERANCE_DEG = 0.1
# Fingers are keyed within this many times the general rotation tolerance: their bones are short,
# so the same angle moves a fingertip far less than the wrist (docs/reports/BENCHMARK_BODY.md).
FINGER_TOLERANCE_SCALE = 6.0
# Tolerance for curves that are not rotations: lengths (armature units) and plain values.
LOCATION_TOLERANCE = 1e-3
SCALAR_TOLERANCE = 1e-6
# Key reduction judges a segment of more than twice this many frames on about this many of them
# first (reduce_key_groups): fewer samples, a little more keys, less time.
_SAMPLES = 8


def channel_rotations(values, kind: str) -> np.ndarray:
    """(T, 3|4) channel values -> (T, 4) unit quaternions, as Blender turns them into a bone matrix
    (quaternions and axes are normalised)."""
    v = np.asarray(values, dtype=np.float64)
    if kind == "QUATERNION":
        q = v[:, [1, 2, 3, 0]]
        norm = np.linalg.norm(q, axis=1, keepdims=True)
        return np.where(norm > 1e-12, q / np.maximum(norm, 1e-12), [0.0, 0.0, 0.0, 1.0])
    if kind == "AXIS_ANGLE":
        norm = np.linalg.norm(v[:, 1:4], axis=1, keepdims=True)
        axis = np.where(norm > 1e-12, v[:, 1:4] / np.maximum(norm, 1e-12), 0.0)
        half = 0.5 * v[:, :1]
        return np.concatenate([axis * np.sin(half), np.cos(half)], axis=1)
    if kind in EULER_MODES:
        return rot.euler_mode_to_quat(v, kind)
    raise ValueError(f"{kind!r} is not a rotation kind ({', '.join(ROTATION_KINDS)})")


def _errors(angles: np.ndarray, target: np.ndarray, mode: str) -> np.ndarray:
    """(n, 3) rotation vectors (world frame) from the rotation of `angles` to `target`."""
    return rot.quat_to_expmap_numpy(rot.quat_mul(target, rot.quat_inv(channel_rotations(angles, mode))))


def _project(angles: np.ndarray, target: np.ndarray, mode: str, slack: float) -> np.ndarray:
    """Move each triple the least (damped Gauss-Newton, stopped at the slack) until its rotation is
    within `slack` radians of `target`: near gimbal lock the damping leaves the nearly undetermined
    combination of the two coupled angles where it was."""
    angles = angles.copy()
    step = 1e-6
    for _ in range(50):
        residual = _errors(angles, target, mode)
        active = np.linalg.norm(residual, axis=1) > slack
        if not active.any():
            break
        a, r = angles[active], residual[active]
        base = rot.quat_inv(channel_rotations(a, mode))
        jacobian = np.empty((len(a), 3, 3))
        for i in range(3):
            moved = a.copy()
            moved[:, i] += step
            jacobian[:, :, i] = rot.quat_to_expmap_numpy(rot.quat_mul(channel_rotations(moved, mode), base)) / step
        normal = np.einsum("nji,njk->nik", jacobian, jacobian) + 1e-3 * np.eye(3)
        angles[active] = a + np.linalg.solve(normal, np.einsum("nji,nj->ni", jacobian, r)[..., None])[..., 0]
    return angles


def _smooth_window(values: np.ndarray, target: np.ndarray, mode: str, slack: float) -> np.ndarray:
    """Smooth a run of triples (ends fixed) while each stays within `slack` of its rotation:
    alternate averaging with the neighbours and projecting back (`_project`)."""
    values = values.copy()
    for _ in range(150):
        smoothed = values.copy()
        smoothed[1:-1] = _project(0.5 * (values[:-2] + values[2:]), target[1:-1], mode, slack)
        done = np.abs(smoothed - values).max() < 1e-6
        values = smoothed
        if done:
            break
    return values


def gimbal_safe_euler(rotation: np.ndarray, mode: str, slack_deg: float = EULER_SLACK_DEG) -> np.ndarray:
    """Rotations (T, 4) quaternions -> (T, 3) Euler channels (x, y, z) in Blender mode `mode`, continuous in time:
    each frame takes the Euler solution closest to the previous frame's (the two triples of a
    rotation and their 2 pi shifts). Where that still steps more than a couple of degrees (close to
    gimbal lock a small rotation moves two angles a lot) the frames around the step are smoothed
    within `slack_deg` degrees of their rotation: a path that passes the lock closer than the
    slack then goes through it without the angles swinging round."""
    if mode not in EULER_MODES:
        raise ValueError(f"{mode!r} is not an Euler mode ({', '.join(EULER_MODES)})")
    count = len(rotation)
    if count == 0:
        return np.empty((0, 3))
    rotation = np.asarray(rotation, dtype=np.float64)
    if count > 1 and (rotation == rotation[0]).all():   # held still (a bone keyed at rest): one triple
        return np.repeat(rot.quat_to_euler_mode_continuous(rotation[:1], mode), count, axis=0)
    out = rot.quat_to_euler_mode_continuous(rotation, mode)
    slack = np.radians(slack_deg)
    if slack <= 0 or count < 3:
        return out
    step = np.abs(np.diff(out, axis=0)).max(axis=1)
    change = rot.angle_between_unit_quats(rotation[1:], rotation[:-1])
    steps = (step > np.radians(_EULER_STEP_DEG)) & (step > _EULER_STEP_RATIO * change)
    for first, last in _windows(np.flatnonzero(steps), count, _EULER_WINDOW):
        out[first:last + 1] = _smooth_window(out[first:last + 1], rotation[first:last + 1], mode, slack)
    return out


def _windows(step_frames, count, margin):
    """Frame ranges [first, last] around each step (step k is between frames k and k+1), merged."""
    ranges = []
    for k in step_frames:
        first, last = max(0, int(k) - margin), min(count - 1, int(k) + 1 + margin)
        if ranges and first <= ranges[-1][1]:
            ranges[-1][1] = last
        else:
            ranges.append([first, last])
    return ranges


def largest_jump_deg(values, kind: str, rotation_change_below_deg: float = 5.0) -> float:
    """Largest change (degrees) of any Euler channel between consecutive frames where the actual
    rotation changes less than `rotation_change_below_deg` (0 when there is no such frame pair)."""
    values = np.asarray(values, dtype=np.float64)
    if len(values) < 2:
        return 0.0
    rotation = channel_rotations(values, kind)
    change = np.degrees(rot.angle_between_unit_quats(rotation[1:], rotation[:-1]))
    jumps = np.degrees(np.abs(np.diff(values, axis=0)).max(axis=1))
    calm = change < rotation_change_below_deg
    return float(jumps[calm].max()) if calm.any() else 0.0


# --- key reduction -----------------------------------------------------------------------------

@dataclass
class ReducedKeys:
    """Kept keys of one channel group (all components share the key frames).
    indices: (K,) frames kept (0-based, into the dense values); values: (K, k); slopes: (K, k)
    value per frame at each key (the Bezier handles' direction)."""
    indices: np.ndarray
    values: np.ndarray
    slopes: np.ndarray


def hermite(v0, v1, m0, m1, s):
    """Cubic Hermite between values v0 and v1 ((k,) or (n, k)) with end tangents m0, m1 (per unit
    s), at s (n,)."""
    h00, h10, h01, h11 = _hermite_basis(np.asarray(s, dtype=np.float64)[:, None])
    return h00 * v0 + h10 * m0 + h01 * v1 + h11 * m1


def _hermite_basis(s):
    """The cubic Hermite basis functions at s: the weights of v0, m0, v1 and m1."""
    s2, s3 = s * s, s * s * s
    return 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2


def curve_error(approx, exact, kind: str, exact_rotation: np.ndarray | None = None) -> np.ndarray:
    """Per-frame error of `approx` against `exact` (both (n, k) channel values): degrees of the
    rotation between them for rotation kinds, else the largest absolute difference."""
    if kind in ROTATION_KINDS:
        reference = exact_rotation if exact_rotation is not None else channel_rotations(exact, kind)
        return np.degrees(rot.angle_between_unit_quats(channel_rotations(approx, kind), reference))
    if kind == "LOCATION":
        return np.linalg.norm(np.asarray(approx) - np.asarray(exact), axis=1)
    return np.abs(np.asarray(approx) - np.asarray(exact)).max(axis=1)


def default_tolerance(kind: str, rotation_tolerance_deg: float) -> float:
    if kind in ROTATION_KINDS:
        return float(rotation_tolerance_deg)
    return LOCATION_TOLERANCE if kind == "LOCATION" else SCALAR_TOLERANCE


def evaluate_keys(keys: ReducedKeys, count: int) -> np.ndarray:
    """The Bezier curves of `keys` evaluated at every frame 0 .. count-1 (what Blender plays)."""
    out = np.empty((count, keys.values.shape[1]))
    idx = keys.indices
    out[idx] = keys.values
    for a in range(len(idx) - 1):
        i0, i1 = int(idx[a]), int(idx[a + 1])
        if i1 - i0 < 2:
            continue
        span = i1 - i0
        s = (np.arange(i0 + 1, i1) - i0) / span
        out[i0 + 1:i1] = hermite(keys.values[a], keys.values[a + 1], keys.slopes[a] * span,
                                 keys.slopes[a + 1] * span, s)
    return out


def _misfits(approx, exact, kind: str, reference) -> np.ndarray:
    """Per-frame misfit of `approx` (k, n) channel rows, ordered as curve_error is: for rotation
    kinds minus the squared cosine of half the rotation angle to `reference` (4, n) rows of unit
    quaternions (w x y z for 'QUATERNION' as its channels are, else x y z w), without an arccos
    or a square root per frame; else curve_error against `exact` (k, n)."""
    if kind not in ROTATION_KINDS:
        return curve_error(approx.T, exact.T, kind)
    q = approx if kind == "QUATERNION" else rot.euler_mode_components(approx, kind) if kind in EULER_MODES \
        else channel_rotations(approx.T, kind).T
    dot = q[0] * reference[0] + q[1] * reference[1] + q[2] * reference[2] + q[3] * reference[3]
    if kind != "QUATERNION":   # unit quaternions
        return -(dot * dot)
    return -(dot * dot) / np.maximum(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3], 1e-24)


def _misfit_limit(kind: str, tolerance: float) -> float:
    """The misfit (`_misfits`) of an error of `tolerance` (curve_error's units)."""
    return -np.cos(0.5 * np.radians(tolerance)) ** 2 if kind in ROTATION_KINDS else tolerance


def reduce_keys(values, kind: str, tolerance: float, reference: np.ndarray | None = None) -> ReducedKeys:
    """Few keys (Ramer-Douglas-Peucker style: split each segment at its worst frame; a long one
    first at the worst of about _SAMPLES evenly spaced frames) such that
    the Bezier curves through them stay within `tolerance` of `values` (T, k) at every frame:
    degrees of actual rotation for rotation kinds (the components of one rotation share their
    keys), armature units for 'LOCATION', absolute value otherwise. `reference` (rotation kinds):
    the rotations ((T, 4) quaternions) the error is measured against when `values` only
    approximate them (gimbal-safe Euler angles). Handle slopes are the dense curve's own
    derivative at each kept frame."""
    return reduce_key_groups([values], kind, [tolerance], [reference])[0]


def _gradient_rows(rows, offsets) -> np.ndarray:
    """np.gradient along each group's frames of `rows` (k, frames of all groups; group g spans
    offsets[g] .. offsets[g + 1] - 1), in one pass: central differences inside, one-sided at
    each group's ends, zero for a group of one frame."""
    out = np.empty_like(rows)
    out[:, 1:-1] = (rows[:, 2:] - rows[:, :-2]) / 2.0
    first, last = offsets[:-1], offsets[1:] - 1
    single = first == last
    first, last = first[~single], last[~single]
    out[:, first] = rows[:, first + 1] - rows[:, first]
    out[:, last] = rows[:, last] - rows[:, last - 1]
    out[:, offsets[:-1][single]] = 0.0
    return out


def reduce_key_groups(groups, kind: str, tolerances, references=None) -> list[ReducedKeys]:
    """reduce_keys of several channel groups of one kind and width at once (each with its own
    tolerance and reference), the same keys as one call each: the groups' segments are split in
    the same vectorised passes (a take's many bones would otherwise each pay for a dozen passes)."""
    groups = [np.asarray(v, dtype=np.float64) for v in groups]
    references = list(references) if references is not None else [None] * len(groups)
    lengths = np.array([len(v) for v in groups])
    if len(groups) == 0 or lengths.min() == 0:
        raise ValueError("no values to key")
    # component-major rows (k, frames of all groups): the per-frame work below runs on contiguous
    # rows (with a channel axis of length 3 or 4 last, numpy's loops cost several times as much);
    # made group by group, so that no frame-major copy of them all exists alongside
    value_rows = np.concatenate([v.T for v in groups], axis=1)
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    slope_rows = _gradient_rows(value_rows, offsets)
    rotation_rows = None
    if kind in ROTATION_KINDS:
        # quaternion channels are w, x, y, z: their references are compared in that order
        order = [3, 0, 1, 2] if kind == "QUATERNION" else [0, 1, 2, 3]
        rotation_rows = np.concatenate([(r if r is not None else channel_rotations(v, kind))[:, order].T
                                        for v, r in zip(groups, references)], axis=1)
    limit = np.repeat([_misfit_limit(kind, t) for t in tolerances], lengths)
    keep = np.zeros(value_rows.shape[1], dtype=bool)
    starts, ends = offsets[:-1], offsets[1:] - 1
    keep[starts] = keep[ends] = True
    # a group that does not move at all (a bone keyed at rest) keeps its end keys and nothing
    # more: the curve between them is its value to the last bit or two, far inside any tolerance
    moving = np.array([not (v == v[0]).all() for v in groups])
    starts, ends = starts[moving], ends[moving]
    # long segments are first judged on every stride-th frame only (about _SAMPLES of them: early
    # passes then cost little; a long segment nearly always fails there); one that passes on its
    # samples is checked at every frame before it is kept
    checked = np.zeros(len(starts), dtype=bool)
    while True:  # every open segment at once: a few passes of vectorised work
        open_ = ends - starts >= 2
        starts, ends, checked = starts[open_], ends[open_], checked[open_]
        if len(starts) == 0:
            break
        spans = ends - starts
        strides = np.where(checked, 1, np.maximum(spans // _SAMPLES, 1))
        counts = (spans - 1) // strides
        first = np.cumsum(counts) - counts   # each segment's first frame among the evaluated ones
        a, span = np.repeat(starts, counts), np.repeat(spans, counts)
        frames = a + np.repeat(strides, counts) * (np.arange(len(a)) - np.repeat(first, counts) + 1)
        h00, h10, h01, h11 = _hermite_basis((frames - a) / span)
        approx = np.empty((len(value_rows), len(frames)))
        for c, (v, m) in enumerate(zip(value_rows, slope_rows)):   # hermite, one channel at a time
            approx[c] = (h00 * np.repeat(v[starts], counts) + h10 * np.repeat(m[starts] * spans, counts)
                         + h01 * np.repeat(v[ends], counts) + h11 * np.repeat(m[ends] * spans, counts))
        error = _misfits(approx, np.take(value_rows, frames, axis=1) if rotation_rows is None else None, kind,
                         np.take(rotation_rows, frames, axis=1) if rotation_rows is not None else None)
        # each segment's worst frame (the first of equal ones): its largest error, found again
        largest = np.repeat(np.maximum.reduceat(error, first), counts)
        worst = np.minimum.reduceat(np.where(error == largest, np.arange(len(error)), len(error)), first)
        split = error[worst] > limit[frames[worst]]
        unchecked = ~split & (strides > 1)
        middles = frames[worst[split]]
        keep[middles] = True
        starts = np.concatenate([starts[split], middles, starts[unchecked]])
        ends = np.concatenate([middles, ends[split], ends[unchecked]])
        checked = np.concatenate([np.zeros(2 * len(middles), dtype=bool), np.ones(unchecked.sum(), dtype=bool)])
    reduced = []
    for start, end in zip(offsets[:-1], offsets[1:]):
        indices = np.flatnonzero(keep[start:end])
        reduced.append(ReducedKeys(indices, value_rows[:, start + indices].T.copy(), slope_rows[:, start + indices].T.copy()))
    return reduced
