"""core.motion.limits and core.motion.measures: synthetic poses with known angles and distances,
and the measures on real ZEGGS capture."""
import numpy as np
import pytest

from core.motion.limits import JOINT_LIMITS, TARGETS, finger_limit
from core.motion.measures import (BodyMeasures, measure, point_segment_distance, segment_distance, swing_angles,
                                  violations)
from core.motion.motion import Motion
from core.motion.skeleton import Skeleton

FINGERS = ("Thumb", "Index", "Middle", "Ring", "Pinky")
# thumb side forward (+z), knuckles across the hand: the right hand hangs at -x with its palm
# toward the body (+x), the neutral standing pose
KNUCKLES = {"Thumb": (0.01, -0.03, 0.03), "Index": (0.0, -0.08, 0.02), "Middle": (0.0, -0.085, 0.0),
            "Ring": (0.0, -0.08, -0.015), "Pinky": (0.0, -0.075, -0.03)}


def _skeleton() -> Skeleton:
    """A standing body with ZEGGS names: spine up the y axis from hips at 1 m (chest axis on x = z =
    0), the middle of the head 0.4 m above the chest, arms hanging 0.2 m out, straight fingers."""
    names, parents, offsets = [], [], []

    def add(name, parent, offset):
        names.append(name)
        parents.append(-1 if parent is None else names.index(parent))
        offsets.append(offset)

    add("Hips", None, (0.0, 1.0, 0.0))
    add("Spine2", "Hips", (0.0, 0.3, 0.0))
    add("Spine3", "Spine2", (0.0, 0.1, 0.0))
    add("Neck", "Spine3", (0.0, 0.2, 0.0))
    add("Head", "Neck", (0.0, 0.1, 0.0))
    add("HeadEnd", "Head", (0.0, 0.2, 0.0))
    for side, sign in (("Right", -1.0), ("Left", 1.0)):
        add(f"{side}Arm", "Spine3", (0.2 * sign, 0.1, 0.0))
        add(f"{side}ForeArm", f"{side}Arm", (0.0, -0.3, 0.0))
        add(f"{side}Hand", f"{side}ForeArm", (0.0, -0.25, 0.0))
        for finger in FINGERS:
            x, y, z = KNUCKLES[finger]
            add(f"{side}Hand{finger}1", f"{side}Hand", (x * -sign, y, z))
            for k in (2, 3, 4):
                add(f"{side}Hand{finger}{k}", f"{side}Hand{finger}{k - 1}", (0.0, -0.03, 0.0))
    return Skeleton(names, parents, offsets)


SKELETON = _skeleton()


def _motion(poses: dict, frames: int = 3, fps: float = 20.0, root=None) -> Motion:
    """Every frame in the same pose: {joint: exp-map}, the rest at zero."""
    rotations = np.zeros((frames, SKELETON.num_joints, 3))
    for name, r in poses.items():
        rotations[:, SKELETON.index(name)] = r
    root = np.tile([0.0, 1.0, 0.0], (frames, 1)) if root is None else root
    return Motion(SKELETON, rotations, root, fps)


def _about(axis, degrees):
    return np.radians(degrees) * np.asarray(axis, dtype=float)


def test_the_rest_pose_is_neutral():
    m = measure(_motion({}))
    assert isinstance(m, BodyMeasures) and not m.estimated_head
    np.testing.assert_allclose(m.elbow_flexion, 0.0, atol=1e-6)
    np.testing.assert_allclose(m.finger_bend, 0.0, atol=1e-6)
    np.testing.assert_allclose(m.wrist_flexion, 0.0, atol=1e-6)
    np.testing.assert_allclose(m.shoulder_elevation, 0.0, atol=1e-6)
    for value in m.neck.values():
        np.testing.assert_allclose(value, 0.0, atol=1e-6)
    np.testing.assert_allclose(m.wrist_speed, 0.0, atol=1e-12)
    # hanging arms 0.2 m out from the vertical chest axis; the wrists 5 cm below its end at the hips
    np.testing.assert_allclose(m.wrist_chest, np.hypot(0.2, 0.05), atol=1e-9)
    np.testing.assert_allclose(m.forearm_chest, 0.2, atol=1e-9)
    assert not any(flags.any() for flags in violations(m).values())


@pytest.mark.parametrize("angle", [30.0, 90.0, 150.0])
def test_elbow_flexion_is_the_angle_the_forearm_turns(angle):
    m = measure(_motion({"RightForeArm": _about([0, 0, 1], angle)}))
    np.testing.assert_allclose(m.elbow_flexion[:, 0], angle, atol=1e-6)
    np.testing.assert_allclose(m.elbow_flexion[:, 1], 0.0, atol=1e-6)
    assert violations(m)["elbow"].all() == (angle > TARGETS.elbow_flexion)


def test_finger_flexion_is_toward_the_palm_and_spread_toward_the_thumb():
    # right hand: the palm faces +x, so turning about +z bends the finger into the palm
    m = measure(_motion({"RightHandIndex1": _about([0, 0, 1], 60.0), "RightHandIndex2": _about([0, 0, 1], 100.0),
                         "RightHandRing1": _about([1, 0, 0], 15.0),
                         "LeftHandMiddle1": _about([0, 0, -1], 70.0)}))
    index, middle, ring = FINGERS.index("Index"), FINGERS.index("Middle"), FINGERS.index("Ring")
    np.testing.assert_allclose(m.finger_flexion[:, 0, index, 0], 60.0, atol=1e-6)
    np.testing.assert_allclose(m.finger_bend[:, 0, index, 1], 100.0, atol=1e-6)
    np.testing.assert_allclose(m.finger_flexion[:, 0, index, 1], 100.0, atol=1e-6)
    np.testing.assert_allclose(m.finger_spread[:, 0, index, :], 0.0, atol=1e-6)
    # turning about +x swings the ring finger toward -z, away from the thumb
    np.testing.assert_allclose(m.finger_spread[:, 0, ring, 0], -15.0, atol=1e-6)
    np.testing.assert_allclose(m.finger_bend[:, 0, ring, 0], 15.0, atol=1e-6)
    # the left hand is the mirror image: its palm faces -x
    np.testing.assert_allclose(m.finger_flexion[:, 1, middle, 0], 70.0, atol=1e-6)
    assert np.isnan(m.finger_flexion[:, :, 0]).all() and np.isfinite(m.finger_bend[:, :, 0]).all()
    assert not violations(m)["fingers"].any()
    bent = measure(_motion({"RightHandPinky2": _about([0, 0, 1], 120.0)}))
    assert violations(bent)["fingers"].all()


def test_a_finger_bent_backwards_has_negative_flexion():
    m = measure(_motion({"RightHandMiddle1": _about([0, 0, 1], -40.0)}))
    middle = FINGERS.index("Middle")
    np.testing.assert_allclose(m.finger_flexion[:, 0, middle, 0], -40.0, atol=1e-6)
    np.testing.assert_allclose(m.finger_bend[:, 0, middle, 0], 40.0, atol=1e-6)


def test_wrist_flexion_and_deviation():
    m = measure(_motion({"RightHand": _about([0, 0, 1], 50.0), "LeftHand": _about([1, 0, 0], -20.0)}))
    np.testing.assert_allclose(m.wrist_flexion[:, 0], 50.0, atol=1e-6)
    np.testing.assert_allclose(m.wrist_deviation[:, 0], 0.0, atol=1e-6)
    # turning the left hand about -x swings it toward +z, its thumb side
    np.testing.assert_allclose(m.wrist_deviation[:, 1], 20.0, atol=1e-6)
    np.testing.assert_allclose(m.wrist_flexion[:, 1], 0.0, atol=1e-6)


def test_neck_and_shoulder_angles():
    m = measure(_motion({"Head": _about([1, 0, 0], 30.0)}))
    np.testing.assert_allclose(m.neck["flexion"], 30.0, atol=1e-6)
    np.testing.assert_allclose(m.neck["rotation"], 0.0, atol=1e-6)
    m = measure(_motion({"Neck": _about([0, 1, 0], 40.0)}))
    np.testing.assert_allclose(m.neck["rotation"], 40.0, atol=1e-6)
    np.testing.assert_allclose(m.neck["flexion"], 0.0, atol=1e-6)
    m = measure(_motion({"Head": _about([0, 0, -1], 20.0)}))   # the head's top toward +x, the left
    np.testing.assert_allclose(m.neck["lateral"], 20.0, atol=1e-6)
    # the right arm raised forward, the left arm out to the side
    m = measure(_motion({"RightArm": _about([1, 0, 0], -90.0), "LeftArm": _about([0, 0, 1], 90.0)}))
    np.testing.assert_allclose(m.shoulder_elevation, 90.0, atol=1e-6)
    np.testing.assert_allclose(m.shoulder_flexion[:, 0], 90.0, atol=1e-6)
    np.testing.assert_allclose(m.shoulder_abduction[:, 1], 90.0, atol=1e-6)


def test_wrist_speed_in_metres_per_second():
    frames = 5
    root = np.zeros((frames, 3))
    root[:, 1] = 1.0
    root[:, 0] = 0.05 * np.arange(frames)     # 5 cm a frame at 20 fps
    m = measure(_motion({}, frames=frames, root=root))
    np.testing.assert_allclose(m.wrist_speed, 1.0, atol=1e-9)
    fast = measure(_motion({}, frames=frames, root=root * [4.0, 1.0, 1.0]))
    assert violations(fast)["wrist speed"].all()


def test_distances_to_the_head_and_the_chest():
    # the right arm straight up: the wrist 0.55 m above the shoulder (1.5 m), 0.2 m out; the middle
    # of the head at 1.8 m on the axis
    m = measure(_motion({"RightArm": _about([0, 0, 1], 180.0)}))
    np.testing.assert_allclose(m.wrist_head[:, 0], np.hypot(0.2, 2.05 - 1.8), atol=1e-9)
    # its forearm starts 0.2 m above the axis' top end, the neck at 1.6 m
    np.testing.assert_allclose(m.forearm_chest[:, 0], np.hypot(0.2, 0.2), atol=1e-9)
    # the forearm across the body: elbow bent 90 degrees toward +x
    m = measure(_motion({"RightForeArm": _about([0, 0, 1], 90.0)}))
    np.testing.assert_allclose(m.wrist_chest[:, 0], 0.05, atol=1e-9)   # 0.2 out, 0.25 across
    np.testing.assert_allclose(m.forearm_chest[:, 0], 0.0, atol=1e-9)  # it passes through the axis
    assert violations(m)["arm in chest"].all()


def test_a_skeleton_without_head_or_fingers_is_measured_with_an_estimated_head():
    from core.motion.zeggs import zeggs_upper9_skeleton

    skeleton = zeggs_upper9_skeleton()
    motion = Motion(skeleton, np.zeros((4, 9, 3)), np.tile([0.0, 0.88, 0.0], (4, 1)), 20.0)
    m = measure(motion)
    assert m.estimated_head and m.finger_bend is None and m.fingertip_head is None and not m.neck
    assert not violations(m)["fingers"].any()
    assert np.isfinite(m.wrist_head).all() and np.isfinite(m.arm_chest()).all()


def test_segment_distances():
    a, b = np.array([0.0, -1.0, 0.0]), np.array([0.0, 1.0, 0.0])
    assert point_segment_distance(np.array([1.0, 0.5, 0.0]), a, b) == pytest.approx(1.0)
    assert point_segment_distance(np.array([0.0, 3.0, 0.0]), a, b) == pytest.approx(2.0)
    # crossing at right angles 0.3 apart, parallel, past the ends, degenerate
    assert segment_distance(np.array([-1.0, 0.0, 0.3]), np.array([1.0, 0.0, 0.3]), a, b) == pytest.approx(0.3)
    assert segment_distance(np.array([0.5, -2.0, 0.0]), np.array([0.5, 2.0, 0.0]), a, b) == pytest.approx(0.5)
    assert segment_distance(np.array([0.0, 2.0, 0.0]), np.array([0.0, 3.0, 0.0]), a, b) == pytest.approx(1.0)
    assert segment_distance(np.array([0.4, 0.0, 0.0]), np.array([0.4, 0.0, 0.0]), a, b) == pytest.approx(0.4)
    assert segment_distance(a, b, np.array([0.4, 0.2, 0.0]), np.array([0.4, 0.2, 0.0])) == pytest.approx(0.4)
    rng = np.random.default_rng(0)
    p1, q1, p2, q2 = (rng.normal(size=(200, 3)) for _ in range(4))
    t = np.linspace(0.0, 1.0, 401)
    for second_end in (q2, p2):   # against a segment, and against a point
        brute = np.min([point_segment_distance(p1 + s * (q1 - p1), p2, second_end) for s in t], axis=0)
        exact = segment_distance(p1, q1, p2, second_end)
        assert (exact <= brute + 1e-12).all() and np.allclose(exact, brute, atol=2e-3)


def test_swing_angles_split_a_direction():
    rest, side, palm = np.eye(3)[1], np.eye(3)[2], np.eye(3)[0]
    direction = np.array([np.sin(np.radians(40.0)), np.cos(np.radians(40.0)), 0.0])
    flexion, spread, bend = swing_angles(direction, rest, side, palm)
    assert (flexion, spread, bend) == pytest.approx((40.0, 0.0, 40.0))


def test_the_limits_are_data_with_sources():
    assert JOINT_LIMITS["elbow"]["flexion"].positive == 150.0 and "AAOS" in JOINT_LIMITS["elbow"]["flexion"].source
    assert finger_limit("Index", 2) is JOINT_LIMITS["finger PIP"] and finger_limit("Thumb", 1) is JOINT_LIMITS["thumb CMC"]
    for moves in JOINT_LIMITS.values():
        for r in moves.values():
            assert r.positive >= 0 and r.negative >= 0 and r.source
    assert JOINT_LIMITS["wrist"]["flexion/extension"].contains(75.0)
    assert not JOINT_LIMITS["wrist"]["flexion/extension"].contains(-75.0)


def test_real_capture_stays_inside_the_arm_targets():
    """Real ZEGGS capture: elbows peak at 118-143 degrees, the Neutral takes' wrists at 1.8-2.5
    m/s, forearms never closer than 17 cm to the chest's axis."""
    from conftest import shared_path

    from core.motion.zeggs import load_upper9, read_zeggs_bvh

    for path in sorted(shared_path("zeggs_upper9").glob("*.npy")):
        m = measure(load_upper9(path).resample(20.0))
        assert 110.0 < m.elbow_flexion.max() < TARGETS.elbow_flexion, path.name
        assert 1.5 < m.wrist_speed.max() < 2.6, path.name
        assert m.arm_chest().min() > 0.17, path.name
    whole = measure(read_zeggs_bvh(shared_path("zeggs", "067_Speech_2_x_1_0.bvh")).resample(20.0))
    assert 130.0 < whole.elbow_flexion.max() < TARGETS.elbow_flexion
    assert whole.arm_chest().min() > 0.17 and whole.hand_head().min() > TARGETS.head_clearance
    # the relaxed hand curls toward the palm; the capture's fingers reach a fist now and then
    assert np.nanmedian(whole.finger_flexion[:, :, 1:, 0]) > 5.0
    assert 100.0 < np.nanmax(whole.finger_bend) < 135.0
