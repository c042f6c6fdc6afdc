"""core/rig/legs.py: planted feet by analytic two-bone IK."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.rig import legs as lg
from core.motion import rotations as rot
from core.motion.motion import Motion
from core.motion.skeleton import Skeleton, fk

# a y-up skeleton facing +z with slightly bent rest knees (left leg) and a straight right leg
NAMES = ["Hips", "Spine", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
         "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase"]
PARENTS = [-1, 0, 0, 2, 3, 4, 0, 6, 7, 8]
OFFSETS = [[0, 0.95, 0], [0, 0.2, 0], [0.1, -0.05, 0], [0, -0.42, 0.02], [0, -0.42, -0.02], [0, -0.06, 0.12],
           [-0.1, -0.05, 0], [0, -0.42, 0], [0, -0.42, 0], [0, -0.06, 0.12]]


def _skeleton():
    return Skeleton(NAMES, PARENTS, OFFSETS)


def _swaying(frames=120, amplitude=15.0, bob=0.02, seed=0):
    """Hips turning (pitch, yaw, roll up to `amplitude` degrees) and bobbing; legs at rest."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / 20.0
    angles = amplitude * np.sin(2 * np.pi * rng.uniform(0.2, 0.6, 3) * t[:, None] + rng.uniform(0, 6, 3))
    rotations = np.zeros((frames, len(NAMES), 3))
    rotations[:, 0] = Rotation.from_euler("XYZ", angles, degrees=True).as_rotvec()
    root = np.stack([0.03 * np.sin(t), 0.95 + bob * np.sin(3 * t), 0.02 * np.cos(t)], axis=1)
    return Motion(_skeleton(), rotations, root, 20.0)


def test_finds_both_legs_by_name():
    legs = lg.find_legs(_skeleton())
    assert [(leg.side, NAMES[leg.thigh], NAMES[leg.shin], NAMES[leg.foot]) for leg in legs] == [
        ("L", "LeftUpLeg", "LeftLeg", "LeftFoot"), ("R", "RightUpLeg", "RightLeg", "RightFoot")]


def test_ankles_stay_planted_while_hips_turn():
    motion = _swaying()
    legs = lg.find_legs(motion.skeleton)
    before, _ = fk(motion)
    out = lg.plant_feet(motion, legs, hips=0)
    after, g_after = fk(out)
    _, g_before = fk(motion)
    rest, _ = motion.skeleton.rest_globals()
    for leg in legs:
        # without the IK the ankles swing with the hips
        assert np.linalg.norm(before[:, leg.foot] - before[0, leg.foot], axis=-1).max() > 0.1
        ankle = after[:, leg.foot]
        assert np.linalg.norm(ankle - ankle[0], axis=-1).max() < 0.01
        assert abs(ankle[0, 1] - rest[0, leg.foot, 1]) < 0.01          # on the rest floor height
        assert np.ptp(ankle[:, 1]) < 0.01
        # bone lengths are the skeleton's (rotations only) and the feet stay flat (rest orientation)
        assert np.max(rot.angle_between_quats(g_after[:, leg.foot], np.array([0, 0, 0, 1.0]))) < 1e-6
    # the hips keep the model's rotation
    assert np.max(rot.angle_between_quats(g_after[:, 0], g_before[:, 0])) < 1e-9


def test_knees_bend_forward():
    motion = _swaying(amplitude=5.0, bob=0.0)
    motion.root_positions[:, 1] -= 0.08   # crouch a little: the knees must bend
    out = lg.plant_feet(motion, lg.find_legs(motion.skeleton), hips=0)
    positions, _ = fk(out)
    for thigh, shin, foot in ((2, 3, 4), (6, 7, 8)):
        hip, knee, ankle = positions[:, thigh], positions[:, shin], positions[:, foot]
        axis = (ankle - hip) / np.linalg.norm(ankle - hip, axis=-1, keepdims=True)
        offset = (knee - hip) - np.sum((knee - hip) * axis, axis=-1, keepdims=True) * axis
        _, g = fk(out)
        forward = rot.quat_apply(g[:, 0], [0.0, 0.0, 1.0])    # the hips' facing
        assert (np.sum(offset * forward, axis=-1) > 0.02).all()


def test_hips_are_lowered_only_where_a_leg_cannot_reach():
    motion = _swaying(amplitude=0.0, bob=0.0)
    motion.root_positions[60:, 1] += 0.05   # the hips rise 5 cm above the standing height
    out = lg.plant_feet(motion, lg.find_legs(motion.skeleton), hips=0)
    positions, _ = fk(out)
    # standing (straight rest leg, hips drifting 3 cm): lowered by millimetres only
    assert np.abs(out.root_positions[:60] - motion.root_positions[:60]).max() < 0.01
    assert (out.root_positions[60:, 1] < motion.root_positions[60:, 1] - 0.04).all()
    for foot in (4, 8):
        assert np.linalg.norm(positions[:, foot] - positions[0, foot], axis=-1).max() < 0.01


def test_hips_below_the_root_are_lowered_through_their_offset():
    """The carrying joint may be a child (a rig's hips bone under the armature root)."""
    names = ["Root"] + NAMES
    parents = [-1] + [p + 1 for p in PARENTS]
    parents[1] = 0
    offsets = [[0, 0, 0]] + OFFSETS
    skeleton = Skeleton(names, parents, offsets)
    base = _swaying()
    rotations = np.concatenate([np.zeros((base.num_frames, 1, 3)), base.rotations], axis=1)
    rotations[:, 0, 1] = 0.4       # the root is turned about the vertical
    motion = Motion(skeleton, rotations, np.zeros((base.num_frames, 3)), 20.0)
    motion.translations = np.repeat(skeleton.offsets[None], base.num_frames, axis=0)
    motion.translations[:, 1, 1] += 0.06
    legs = lg.find_legs(skeleton)
    out = lg.plant_feet(motion, legs, hips=1)
    positions, _ = fk(out)
    for leg in legs:
        assert np.linalg.norm(positions[:, leg.foot] - positions[0, leg.foot], axis=-1).max() < 0.01


@pytest.mark.parametrize("names", [
    ["pelvis", "spine_01", "thigh_l", "calf_l", "foot_l", "ball_l", "thigh_r", "calf_r", "foot_r", "ball_r"],
    ["spine", "spine.001", "thigh.L", "shin.L", "foot.L", "toe.L", "thigh.R", "shin.R", "foot.R", "toe.R"],
    ["Hips", "Spine", "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L", "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R"],
])
def test_leg_names_of_other_conventions(names):
    legs = lg.find_legs(Skeleton(names, PARENTS, OFFSETS))
    assert [(names[leg.thigh], names[leg.foot]) for leg in legs] == [(names[2], names[4]), (names[6], names[8])]


def test_feet_follow_travelling_hips_slowly():
    motion = _swaying(frames=200, amplitude=5.0)
    motion.root_positions[:, 0] += np.linspace(0.0, 0.6, 200)   # the hips travel 60 cm
    legs = lg.find_legs(motion.skeleton)
    out = lg.plant_feet(motion, legs, hips=0, follow_seconds=2.0)
    positions, _ = fk(out)
    for leg in legs:
        ankle = positions[:, leg.foot]
        assert np.ptp(ankle[:, 1]) < 0.01                                  # on the floor
        assert np.ptp(ankle[:, 0]) > 0.4                                   # came along
        step = np.linalg.norm(np.diff(ankle, axis=0), axis=-1)
        assert step.max() < 0.01                                           # slides, never jumps


def test_settled_hips_hold_rest_where_the_strip_blends_then_ease_in():
    motion = _swaying()
    out = lg.settle_hips(motion, 0, 12.0, 6.0)
    rest = motion.skeleton.offsets[0]
    assert np.abs(out.rotations[:13, 0]).max() == 0 and np.abs(out.rotations[-7:, 0]).max() == 0
    assert np.allclose(out.root_positions[:13], rest) and np.allclose(out.root_positions[-7:], rest)
    middle = slice(24, -12)   # past the ease: the motion as it was
    assert np.allclose(out.rotations[middle], motion.rotations[middle])
    assert np.allclose(out.root_positions[middle], motion.root_positions[middle])
    steps = np.abs(np.diff(out.rotations[:, 0], axis=0)).max()
    assert steps < 2 * np.abs(np.diff(motion.rotations[:, 0], axis=0)).max() + 0.05   # no jump
    assert np.array_equal(out.rotations[:, 1:], motion.rotations[:, 1:])


def test_held_pelvis_stays_in_place_when_the_hips_control_turns_about_the_waist():
    # a control above the pelvis (like a generated Rigify rig's torso) carries the pelvis and legs
    names = ["Root", "Torso", "Pelvis"] + NAMES[2:]
    parents = [-1, 0, 1] + [p + 1 if p > 0 else 2 for p in PARENTS[2:]]
    offsets = [[0, 0, 0], [0, 1.05, 0], [0, -0.1, 0]] + OFFSETS[2:]
    skeleton = Skeleton(names, parents, offsets)
    frames = 40
    rotations = np.zeros((frames, len(names), 3))
    rotations[:, 1, 0] = np.radians(25) * np.sin(np.linspace(0, 3, frames))
    motion = Motion(skeleton, rotations, np.zeros((frames, 3)), 20.0)
    legs = lg.find_legs(skeleton)
    assert lg.pelvis(skeleton, legs) == 2
    before, _ = fk(motion)
    after, _ = fk(lg.hold_pelvis(motion, legs, hips=1))
    horizontal = [0, 2]
    assert np.abs(before[:, 2, horizontal] - before[0, 2, horizontal]).max() > 0.03
    assert np.abs(after[:, 2, horizontal] - after[0, 2, horizontal]).max() < 1e-9
    assert np.allclose(after[:, 2, 1], before[:, 2, 1])   # height untouched
