"""gesture_addon.curves: key reduction within a rotation tolerance and gimbal-safe Euler channels (no bpy)."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import addon_module
from core.motion import rotations as rot

curves = addon_module("gesture_addon.curves")
rig_channels = addon_module("gesture_addon.rig_channels")


def _gesture_like(frames=240, seed=0):
    """Smooth rotations with a few quick beats, like a generated arm at 24 fps."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / 24.0
    rotvec = np.zeros((frames, 3))
    for _ in range(4):
        rotvec += rng.uniform(0.05, 0.3, 3) * np.sin(2 * np.pi * rng.uniform(0.2, 1.5, 3) * t[:, None]
                                                     + rng.uniform(0, 2 * np.pi, 3))
    return Rotation.from_rotvec(rotvec + [0.3, 0.2, 0.1])


def _channels(rotation, kind):
    if kind == "QUATERNION":
        return rig_channels.bone_channels(rotation.as_rotvec(), "QUATERNION")
    if kind == "AXIS_ANGLE":
        return rig_channels.bone_channels(rotation.as_rotvec(), "AXIS_ANGLE")
    return curves.gimbal_safe_euler(rotation.as_quat(), kind)


@pytest.mark.parametrize("kind", ["QUATERNION", "AXIS_ANGLE", "XYZ", "ZXY"])
@pytest.mark.parametrize("tolerance", [0.5, 0.1])
def test_reduced_keys_stay_within_tolerance_with_far_fewer_keys(kind, tolerance):
    rotation = _gesture_like()
    values = _channels(rotation, kind)
    keys = curves.reduce_keys(values, kind, tolerance)
    played = curves.evaluate_keys(keys, len(values))
    error = curves.curve_error(played, values, kind)
    assert error.max() <= tolerance
    assert error.max() > 0.3 * tolerance  # it uses the tolerance rather than keeping everything
    assert len(keys.indices) < (0.45 if tolerance >= 0.5 else 0.75) * len(values)
    assert keys.indices[0] == 0 and keys.indices[-1] == len(values) - 1
    assert np.array_equal(keys.values, values[keys.indices])  # keys sit on the motion itself


def test_tighter_tolerance_keeps_more_keys():
    values = _channels(_gesture_like(), "QUATERNION")
    counts = [len(curves.reduce_keys(values, "QUATERNION", tol).indices) for tol in (2.0, 0.5, 0.1, 0.02)]
    assert counts == sorted(counts) and counts[0] < counts[-1]


def test_groups_reduced_together_get_the_keys_of_one_call_each():
    """A take's bones are reduced in one batch (each its own tolerance, lengths may differ)."""
    groups = [_channels(_gesture_like(frames, seed), "QUATERNION") for frames, seed in ((240, 0), (600, 1), (90, 2))]
    tolerances = [0.5, 0.1, 1.0]
    together = curves.reduce_key_groups(groups, "QUATERNION", tolerances)
    for values, tolerance, keys in zip(groups, tolerances, together):
        alone = curves.reduce_keys(values, "QUATERNION", tolerance)
        assert np.array_equal(keys.indices, alone.indices) and np.array_equal(keys.slopes, alone.slopes)
        played = curves.evaluate_keys(keys, len(values))
        assert curves.curve_error(played, values, "QUATERNION").max() <= tolerance


def _reduce_one_segment_at_a_time(values, kind, tolerance):
    """The reduction reduce_keys describes, written plainly: a segment recursively split at its
    worst frame (a long one first judged at every stride-th frame), errors by curve_error."""
    slopes = np.gradient(values, axis=0)
    keep = {0, len(values) - 1}

    def split(a, b, checked=False):
        span = b - a
        if span < 2:
            return
        stride = 1 if checked else max(span // curves._SAMPLES, 1)
        frames = a + stride * np.arange(1, (span - 1) // stride + 1)
        approx = curves.hermite(values[a], values[b], slopes[a] * span, slopes[b] * span, (frames - a) / span)
        error = curves.curve_error(approx, values[frames], kind)
        worst = frames[int(np.argmax(error))]
        if error.max() > tolerance:
            keep.add(worst)
            split(a, worst)
            split(worst, b)
        elif stride > 1:
            split(a, b, checked=True)

    split(0, len(values) - 1)
    return np.array(sorted(keep))


@pytest.mark.parametrize("kind", ["QUATERNION", "YXZ", "AXIS_ANGLE", "LOCATION"])
def test_vectorised_reduction_keeps_the_keys_of_a_plain_recursive_one(kind):
    """reduce_key_groups works on every open segment of every group at once, channel rows apart,
    and skips groups that do not move: on a small take it keeps exactly the keys of the plain
    recursion."""
    groups, tolerances = [], []
    for seed, frames in ((0, 300), (1, 170), (2, 45)):
        rotation = _gesture_like(frames, seed)
        groups.append(rotation.as_rotvec() * 0.1 if kind == "LOCATION" else _channels(rotation, kind))
        tolerances.append(curves.LOCATION_TOLERANCE if kind == "LOCATION" else 0.3 + 0.2 * seed)
    groups.append(np.repeat(groups[0][:1], 80, axis=0))   # a bone held still
    tolerances.append(tolerances[0])
    for values, tolerance, keys in zip(groups, tolerances, curves.reduce_key_groups(groups, kind, tolerances)):
        assert np.array_equal(keys.indices, _reduce_one_segment_at_a_time(values, kind, tolerance))
    assert list(keys.indices) == [0, 79]


def test_reference_rotation_bounds_the_error_of_approximate_values():
    rotation = _gesture_like()
    truth = rotation.as_quat()
    values = curves.gimbal_safe_euler(truth, "XYZ") + np.radians(0.2)  # 0.2 deg off on each angle
    plain = curves.reduce_keys(values, "XYZ", 0.5)
    against_truth = curves.reduce_keys(values, "XYZ", 0.5, reference=truth)
    assert len(against_truth.indices) > len(plain.indices)
    played = curves.evaluate_keys(against_truth, len(values))
    assert curves.curve_error(played, None, "XYZ", exact_rotation=truth).max() <= 0.5


def test_hermite_is_the_bezier_blender_plays():
    """Handles at 1/3 of the interval with slope m: the Bezier control points give the Hermite curve."""
    v0, v1, m0, m1, span = np.array([0.2]), np.array([1.0]), np.array([0.3]), np.array([-0.1]), 6.0
    s = np.linspace(0, 1, 7)
    p0, p1, p2, p3 = v0, v0 + m0 * span / 3, v1 - m1 * span / 3, v1
    bezier = ((1 - s) ** 3)[:, None] * p0 + (3 * (1 - s) ** 2 * s)[:, None] * p1 \
        + (3 * (1 - s) * s ** 2)[:, None] * p2 + (s ** 3)[:, None] * p3
    assert np.allclose(curves.hermite(v0, v1, m0 * span, m1 * span, s), bezier)


def test_location_and_scalar_curves_use_their_own_units():
    t = np.arange(100)
    location = np.stack([0.01 * np.sin(t / 10), np.zeros(100), 0.002 * t], 1)
    keys = curves.reduce_keys(location, "LOCATION", curves.LOCATION_TOLERANCE)
    assert curves.curve_error(curves.evaluate_keys(keys, 100), location, "LOCATION").max() <= curves.LOCATION_TOLERANCE
    constant = curves.reduce_keys(np.ones((100, 1)), "SCALAR", curves.SCALAR_TOLERANCE)
    assert list(constant.indices) == [0, 99]


def test_euler_solution_closest_to_the_previous_frame():
    """A rotation turning past 180 degrees and an elbow bending past the 90 degree middle angle:
    the angles continue instead of wrapping or flipping to the other triple."""
    turn = Rotation.from_euler("xyz", np.stack([np.linspace(0, 4 * np.pi, 200), np.full(200, 0.3),
                                                np.full(200, 0.2)], 1))
    values = curves.gimbal_safe_euler(turn.as_quat(), "XYZ")
    assert np.abs(np.diff(values, axis=0)).max() < np.radians(5)
    assert values[-1, 0] == pytest.approx(4 * np.pi, abs=1e-6)
    bend = Rotation.from_euler("zxy", np.stack([np.full(100, 0.2), np.linspace(0.5, 2.5, 100),
                                                np.full(100, -0.1)], 1))
    values = curves.gimbal_safe_euler(bend.as_quat(), "ZXY")
    assert np.abs(np.diff(values, axis=0)).max() < np.radians(3)
    error = np.degrees(rot.angle_between_unit_quats(curves.channel_rotations(values, "ZXY"), bend.as_quat()))
    assert error.max() <= curves.EULER_SLACK_DEG


def _past_the_lock(frames=48, closest_deg=0.1):
    """ZXY (R = Ry Rx Rz) rotation passing `closest_deg` from gimbal lock (x = 90) while turning about
    world z, the direction the lock leaves undetermined."""
    t = np.linspace(-1.0, 1.0, frames)
    angles = np.zeros((frames, 3))
    angles[:, 1] = np.radians(90.0 - closest_deg - 20.0 * t ** 2)
    offset = Rotation.from_rotvec(np.radians(8.0) * t[:, None] * [0.0, 0.0, 1.0])
    return (offset * Rotation.from_euler("zxy", angles)).as_quat()


def test_no_jump_near_gimbal_lock_within_the_slack():
    rotation = _past_the_lock()
    exact = curves.gimbal_safe_euler(rotation, "ZXY", slack_deg=0.0)  # the closest exact triple only
    assert curves.largest_jump_deg(exact, "ZXY") > 30.0
    safe = curves.gimbal_safe_euler(rotation, "ZXY")
    assert curves.largest_jump_deg(safe, "ZXY") <= 10.0
    error = np.degrees(rot.angle_between_unit_quats(curves.channel_rotations(safe, "ZXY"), rotation))
    assert error.max() <= curves.EULER_SLACK_DEG + 1e-6


def test_largest_jump_ignores_frames_where_the_rotation_really_moves():
    values = np.zeros((3, 3))
    values[2, 0] = np.radians(30)  # a real 30 degree step
    assert curves.largest_jump_deg(values, "XYZ") == 0.0
    assert curves.largest_jump_deg(values, "XYZ", rotation_change_below_deg=45.0) == pytest.approx(30.0)


def test_bad_kinds_are_rejected():
    with pytest.raises(ValueError, match="rotation kind"):
        curves.channel_rotations(np.zeros((2, 3)), "LOCATION")
    with pytest.raises(ValueError, match="Euler mode"):
        curves.gimbal_safe_euler(Rotation.identity(3).as_quat(), "QUATERNION")
