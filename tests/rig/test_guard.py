"""core.rig.guard: elbows eased within their flexion, arms kept out of the torso and head."""
import numpy as np
import pytest

from core.motion import rotations as rot
from core.motion.limits import TARGETS
from core.motion.measures import measure
from core.motion.motion import Motion
from core.motion.zeggs import zeggs_upper9_skeleton
from core.rig.guard import (ELBOW_KNEE, HEAD_RADIUS, TORSO_RADIUS, WRIST_KNEE, ease_elbows, ease_wrists, guarded,
                            keep_arms_clear, penetrations)

FPS = 20.0


def standing(rotations) -> Motion:
    frames = len(rotations)
    return Motion(zeggs_upper9_skeleton(), rotations, np.tile([0.0, 0.95, 0.0], (frames, 1)), FPS)


def slerp_path(a, b, frames):
    """Exp-maps (frames, 3) from a to b and back (a cosine ease), the shortest way."""
    qa, qb = rot.expmap_to_quat(np.asarray(a, float)), rot.expmap_to_quat(np.asarray(b, float))
    if qa @ qb < 0:
        qb = -qb
    u = 0.5 - 0.5 * np.cos(np.linspace(0, 2 * np.pi, frames))
    delta = rot.quat_to_expmap(rot.quat_mul(rot.quat_inv(qa), qb))
    return rot.quat_to_expmap(rot.quat_mul(np.broadcast_to(qa, (frames, 4)), rot.expmap_to_quat(u[:, None] * delta)))


def assert_eased(before, after, knee, limit):
    """Angles (T, 2) of a joint eased by a guard: below the limit, untouched below the knee,
    the first side still monotone, and smooth (its steps never exceed the raw ones: tanh has
    slope <= 1)."""
    assert after.max() < limit
    low = before < knee - 1e-6
    assert np.allclose(after[low], before[low], atol=1e-6)
    assert np.all(np.diff(after[:, 0]) >= -1e-9)
    assert np.abs(np.diff(after, axis=0)).max() <= np.abs(np.diff(before, axis=0)).max() + 1e-9


def test_elbows_are_eased_below_their_limit_and_untouched_below_the_knee():
    frames = 200
    rotations = np.zeros((frames, 9, 3))
    bend = np.radians(np.linspace(0.0, 178.0, frames))
    rotations[:, 4, 0] = bend            # right elbow folds about its hinge
    rotations[:, 7, 0] = bend[::-1]      # the left one unfolds
    rotations[:, 4, 1] = 0.4             # with a twist that must survive
    motion = standing(rotations)
    before, after = measure(motion).elbow_flexion, measure(ease_elbows(motion)).elbow_flexion
    assert before.max() > 170
    # still monotone: the left hand's bone is 1.6 degrees off its forearm's
    assert_eased(before, after, ELBOW_KNEE, TARGETS.elbow_flexion)
    # the twist about the forearm's own axis (swing-twist decomposition) is kept
    def twist(r):
        q = rot.expmap_to_quat(r)
        return 2 * np.arctan2(q[:, 1], q[:, 3])   # the forearm's axis is its local y
    assert np.allclose(twist(ease_elbows(motion).rotations[:, 4]), twist(rotations[:, 4]), atol=1e-9)


def test_wrists_are_eased_below_their_limit_and_untouched_below_the_knee():
    frames = 200
    rotations = np.zeros((frames, 9, 3))
    bend = np.radians(np.linspace(0.0, 170.0, frames))
    toward = np.array([np.cos(0.7), 0.0, np.sin(0.7)])      # a bend toward the palm and the thumb at once
    rotations[:, 5] = toward * bend[:, None]                 # the right hand bends off its forearm
    rotations[:, 8] = toward * bend[::-1, None]              # the left one straightens
    motion = standing(rotations)
    before, after = measure(motion).wrist_bend, measure(ease_wrists(motion)).wrist_bend
    assert before.max() > 160
    assert_eased(before, after, WRIST_KNEE, TARGETS.wrist_bend)
    # the hand's twist about its own long axis (its local y) survives
    twisted = rotations.copy()
    twisted[:, 5] = rot.quat_to_expmap(rot.quat_mul(rot.expmap_to_quat(rotations[:, 5]),
                                                    rot.expmap_to_quat(np.array([0.0, 0.5, 0.0]))))
    eased = rot.expmap_to_quat(ease_wrists(standing(twisted)).rotations[:, 5])
    plain = rot.expmap_to_quat(ease_wrists(motion).rotations[:, 5])
    assert np.allclose(rot.angle_between_quats(rot.quat_mul(rot.quat_inv(plain), eased),
                                               rot.expmap_to_quat(np.array([0.0, 0.5, 0.0]))), 0.0, atol=1e-9)


def test_an_elbow_folding_through_itself_is_eased_without_a_flip():
    """Folded past 180 degrees (the forearm through the upper arm) while its direction drifts, the
    eased elbow stays on the side it folded toward and turns no faster than the raw one."""
    from core.pipeline.shaping import wrist_speed

    frames = 120
    t = np.linspace(0.0, 1.0, frames)
    bend = np.radians(100.0 + 88.0 * np.sin(np.pi * t))          # 100 -> 188 -> 100 degrees
    drift = 0.3 * t                                              # the fold's direction turns slowly
    rotations = np.zeros((frames, 9, 3))
    rotations[:, 3] = [-1.2, 0.0, 0.0]
    rotations[:, 4] = np.stack([np.cos(drift), np.zeros(frames), np.sin(drift)], axis=-1) * bend[:, None]
    motion = standing(rotations)
    eased = ease_elbows(motion)
    assert measure(eased).elbow_flexion.max() < TARGETS.elbow_flexion
    assert wrist_speed(eased).max() <= 1.2 * wrist_speed(motion).max()


CLEAR = [-1.546, 0.969, -2.286]        # the right upper arm out in front, forearm 13 cm from the chest's axis
THROUGH = [-2.824, -1.020, 2.003]      # ... turned so that the forearm passes through the chest


def test_an_arm_through_the_chest_is_turned_out_smoothly():
    frames = 200
    rotations = np.zeros((frames, 9, 3))
    rotations[:, 3] = CLEAR                           # held, then a sweep through the chest and back
    rotations[50:150, 3] = slerp_path(CLEAR, THROUGH, 100)
    rotations[:, 4] = [1.4, 0.0, 0.0]
    motion = standing(rotations)
    before = measure(motion)
    assert before.forearm_chest[:, 0].min() < 0.02
    cleared = keep_arms_clear(motion)
    after = measure(cleared)
    assert np.minimum(after.forearm_chest, after.wrist_chest).min() >= TARGETS.chest_clearance
    assert penetrations(cleared, "Right")[0].max() < 0.005
    # no pop: the wrist is no faster than the raw sweep allows, and it accelerates smoothly
    assert after.wrist_speed.max() < max(1.5 * before.wrist_speed.max(), 1.0)
    wrist = lambda m: np.asarray([measure(m).wrist_speed[:, 0]])  # noqa: E731
    assert np.abs(np.diff(wrist(cleared))).max() < 0.5
    # the left arm and the frames far from the contact are untouched
    assert np.array_equal(cleared.rotations[:, 6:], motion.rotations[:, 6:])
    assert np.array_equal(cleared.rotations[:20], motion.rotations[:20])
    assert np.array_equal(cleared.rotations[-20:], motion.rotations[-20:])


def test_a_hand_into_the_face_is_turned_out():
    frames = 100
    rotations = np.zeros((frames, 9, 3))
    # the right arm raised in front, its elbow folded so that the hand sweeps into the face
    raised = [-2.2, 0.0, 0.0]
    rotations[:, 3] = slerp_path([-1.2, 0.0, -0.3], raised, frames)
    rotations[:, 4] = [2.2, 0.0, 0.0]
    motion = standing(rotations)
    depth_before = penetrations(motion, "Right")[0]
    if depth_before.max() < 0.02:
        pytest.skip("the constructed pose does not reach the head on this skeleton")
    cleared = keep_arms_clear(motion)
    after = measure(cleared)
    assert after.wrist_head.min() >= TARGETS.head_clearance
    assert penetrations(cleared, "Right")[0].max() < 0.005


def test_guarded_leaves_real_capture_unchanged(shared_data):
    from core.motion.zeggs import load_upper9

    for path in sorted((shared_data / "zeggs_upper9").glob("*.npy"))[:2]:
        motion = load_upper9(path).resample(FPS)
        assert np.abs(guarded(motion).rotations - motion.rotations).max() < 1e-9


def test_radii_leave_room_beyond_the_targets():
    assert TORSO_RADIUS > TARGETS.chest_clearance and HEAD_RADIUS > TARGETS.head_clearance


def test_the_whole_body_keeps_its_fingertips_out_of_its_own_head():
    """On the whole body the guard measures the head's own joints and every fingertip, which the
    body model moves and adds after the 9 joints were guarded."""
    from core.pipeline.generate import body_model

    frames = 100
    rotations = np.zeros((frames, 9, 3))
    rotations[:, 3] = slerp_path([-1.2, 0.0, -0.3], [-2.2, 0.0, 0.0], frames)   # the hand sweeps past the face
    rotations[:, 4] = [2.1, 0.0, 0.0]
    rotations[:, 5] = [1.0, 0.0, -0.6]                                         # its fingers turned toward it
    body = body_model().whole_body(standing(rotations), None, seed=0)
    before = measure(body)
    assert before.fingertip_head.min() < TARGETS.head_clearance < before.wrist_head.min()
    cleared = keep_arms_clear(body)
    after = measure(cleared)
    assert after.hand_head().min() >= TARGETS.head_clearance
    assert after.arm_chest().min() >= TARGETS.chest_clearance
    # only the right shoulder turns, and the frames far from the face (the sweep's middle) keep their bits
    changed = np.abs(cleared.rotations - body.rotations).max(axis=-1) > 0
    assert set(np.nonzero(changed.any(axis=0))[0]) == {body.skeleton.names.index("RightArm")}
    assert before.hand_head()[40:60].min() > 0.2 and not changed[40:60].any()
