"""Rotations, skeleton FK, subset, mirroring and resampling (no shared data needed)."""
import subprocess
import sys

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from conftest import REPO
from core.motion import rotations as rot
from core.motion.motion import Motion
from core.motion.skeleton import Skeleton, fk, fk_torch, mirror_name


def axis_matrix(axis, degrees):
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    return {"X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


@pytest.mark.parametrize("order", rot.EULER_ORDERS)
def test_euler_is_the_bvh_channel_product_and_round_trips(order):
    rng = np.random.default_rng(0)
    angles = rng.uniform(-170, 170, size=(50, 3))
    angles[:, 1] = rng.uniform(-80, 80, size=50)  # away from gimbal lock so triples are unique
    for row in angles[:5]:
        expected = axis_matrix(order[0], row[0]) @ axis_matrix(order[1], row[1]) @ axis_matrix(order[2], row[2])
        np.testing.assert_allclose(rot.euler_to_matrix(row, order), expected, atol=1e-12)
    q = rot.euler_to_quat(angles, order)
    np.testing.assert_allclose(rot.quat_to_euler(q, order), angles, atol=1e-9)
    assert (rot.angle_between_quats(rot.matrix_to_quat(rot.quat_to_matrix(q)), q) < 1e-7).all()


def test_batched_shapes_and_expmap_near_zero_and_pi():
    rng = np.random.default_rng(1)
    r = rng.normal(size=(4, 5, 3))
    assert rot.expmap_to_quat(r).shape == (4, 5, 4)
    assert rot.expmap_to_matrix(r).shape == (4, 5, 3, 3)
    tiny = np.array([[1e-12, -2e-12, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(rot.quat_to_expmap(rot.expmap_to_quat(tiny)), tiny, atol=1e-15)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    near_pi = axis * (np.pi - 1e-9)
    back = rot.expmap_to_matrix(rot.quat_to_expmap(rot.expmap_to_quat(near_pi)))
    np.testing.assert_allclose(back, rot.expmap_to_matrix(near_pi), atol=1e-8)
    np.testing.assert_allclose(rot.quat_log_unsigned(rot.expmap_to_quat(tiny)), tiny, atol=1e-15)


def test_quaternion_continuity_and_expmap_without_2pi_jumps():
    angles = np.linspace(0, 3 * np.pi, 200)  # past pi: the shortest exp-map would jump
    r = np.stack([np.zeros_like(angles), np.zeros_like(angles), angles], axis=1)
    q = rot.expmap_to_quat(r)
    flipped = q * np.where(np.arange(200) % 3 == 0, -1.0, 1.0)[:, None]
    cont = rot.quat_continuity(flipped)
    assert (np.sum(cont[1:] * cont[:-1], axis=1) > 0).all()
    shortest = rot.quat_to_expmap(q)
    assert np.abs(np.diff(shortest, axis=0)).max() > 1.0  # the problem being solved exists
    smooth = rot.expmap_continuity(shortest)
    assert np.abs(np.diff(smooth, axis=0)).max() < 0.1
    np.testing.assert_allclose(rot.expmap_to_matrix(smooth), rot.expmap_to_matrix(r), atol=1e-9)


def test_torch_versions_match_numpy_and_have_finite_gradients_at_zero():
    rng = np.random.default_rng(2)
    r = rng.normal(size=(20, 3))
    r[0] = 0.0
    tr = torch.tensor(r, requires_grad=True)
    q_torch = rot.expmap_to_quat_torch(tr)
    np.testing.assert_allclose(q_torch.detach().numpy(), rot.expmap_to_quat(r), atol=1e-10)
    np.testing.assert_allclose(rot.expmap_to_matrix_torch(tr).detach().numpy(), rot.expmap_to_matrix(r), atol=1e-10)
    q = rot.expmap_to_quat(r)
    back = rot.quat_to_expmap_torch(torch.tensor(q)).numpy()
    np.testing.assert_allclose(rot.expmap_to_matrix(back), rot.expmap_to_matrix(r), atol=1e-9)
    q_torch.sum().backward()
    assert torch.isfinite(tr.grad).all()


def small_skeleton():
    names = ["Hips", "Spine", "LeftArm", "LeftHand", "RightArm", "RightHand"]
    parents = [-1, 0, 1, 2, 1, 4]
    offsets = [[0, 1, 0], [0, 0.3, 0.02], [0.2, 0.1, 0], [0.3, 0, 0.01], [-0.21, 0.1, 0], [-0.28, 0, 0]]
    rest = rot.expmap_to_quat([[0, 0, 0], [0.1, 0, 0], [0, 0, 0.4], [0, 0, 0], [0, 0, -0.4], [0, 0.1, 0]])
    return Skeleton(names, parents, offsets, rest)


def random_motion(skeleton, frames=30, seed=3):
    rng = np.random.default_rng(seed)
    rotations = np.cumsum(rng.normal(scale=0.05, size=(frames, skeleton.num_joints, 3)), axis=0)
    root = np.cumsum(rng.normal(scale=0.01, size=(frames, 3)), axis=0) + [0, 1, 0]
    return Motion(skeleton, rotations, root, 30.0)


def test_fk_matches_explicit_matrix_chain_and_torch():
    skeleton = small_skeleton()
    motion = random_motion(skeleton)
    positions, globals_ = fk(motion)
    t = 7
    matrices = {}
    for j in range(skeleton.num_joints):
        local = rot.quat_to_matrix(skeleton.rest_rotations[j]) @ rot.expmap_to_matrix(motion.rotations[t, j])
        p = skeleton.parents[j]
        matrices[j] = local if p < 0 else matrices[p] @ local
        if p >= 0:
            expected = positions[t, p] + matrices[p] @ skeleton.offsets[j]
            np.testing.assert_allclose(positions[t, j], expected, atol=1e-12)
        np.testing.assert_allclose(rot.quat_to_matrix(globals_[t, j]), matrices[j], atol=1e-12)
    torch_positions = fk_torch(skeleton, torch.tensor(motion.rotations), torch.tensor(motion.root_positions))
    np.testing.assert_allclose(torch_positions.numpy(), positions, atol=1e-10)


def test_mirror_names():
    assert mirror_name("LeftForeArm") == "RightForeArm"
    assert mirror_name("mixamorig7:RightHand") == "mixamorig7:LeftHand"
    assert mirror_name("UpperArm_L") == "UpperArm_R"
    assert mirror_name("LHipJoint") == "RHipJoint"
    assert mirror_name("Spine2") == "Spine2"
    assert mirror_name("Hips") == "Hips"


def test_mirror_reflects_positions_and_twice_is_identity():
    skeleton = small_skeleton()
    motion = random_motion(skeleton)
    mirrored = motion.mirrored()
    partner = skeleton.mirror_indices()
    assert list(partner) == [0, 1, 4, 5, 2, 3]
    positions = fk(motion)[0]
    expected = positions[:, partner] * np.array([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(fk(mirrored)[0], expected, atol=1e-12)
    twice = mirrored.mirrored()
    np.testing.assert_allclose(rot.expmap_to_matrix(twice.rotations), rot.expmap_to_matrix(motion.rotations),
                               atol=1e-12)
    np.testing.assert_allclose(twice.skeleton.offsets, skeleton.offsets, atol=1e-15)
    np.testing.assert_allclose(fk(twice)[0], positions, atol=1e-12)


def test_subset_keeps_global_positions_and_rotations():
    skeleton = small_skeleton()
    motion = random_motion(skeleton)
    names = ["Hips", "LeftHand", "RightHand"]
    sub = motion.subset(names)
    positions, globals_ = fk(motion)
    sub_positions, sub_globals = fk(sub)
    index = [skeleton.index(n) for n in names]
    np.testing.assert_allclose(sub_positions, positions[:, index], atol=1e-12)
    assert (rot.angle_between_quats(sub_globals, globals_[:, index]) < 1e-9).all()
    rest = skeleton.subset(names)
    rest_positions = rest.rest_globals()[0][0]
    np.testing.assert_allclose(rest_positions, skeleton.rest_globals()[0][0][index], atol=1e-12)


def test_resample_exact_frames_and_a_smooth_curve_between():
    skeleton = small_skeleton()
    motion = random_motion(skeleton, frames=61)
    motion.fps = 60.0
    down = motion.resample(20.0)
    assert down.num_frames == round(61 * 20 / 60)
    np.testing.assert_allclose(rot.expmap_to_matrix(down.rotations), rot.expmap_to_matrix(motion.rotations[:60:3]),
                               atol=1e-9)
    np.testing.assert_allclose(down.root_positions, motion.root_positions[:60:3], atol=1e-12)
    motion.fps = 30.0
    mid = motion.resample(20.0)   # frame 1 at source time 1.5: Catmull-Rom's midpoint of frames 0-3
    r = motion.rotations
    np.testing.assert_allclose(mid.rotations[1], (9 * (r[1] + r[2]) - r[0] - r[3]) / 16, atol=1e-12)
    assert np.allclose(motion.resample(20.0, 100).rotations[-30:], r[-1])   # past the end: the last pose


def test_resampling_keeps_the_velocity_continuous():
    """20 -> 30 fps, as Generate does: a smooth swing stays smooth (slerp's straight pieces put a
    kink at every input frame, and wrists' jerk grew by half)."""
    skeleton = small_skeleton()
    t = np.arange(60) / 20.0
    rotations = np.zeros((60, skeleton.num_joints, 3))
    rotations[:, 1, 2] = 0.5 * np.sin(2 * np.pi * 1.3 * t)
    swing = Motion(skeleton, rotations, np.zeros((60, 3)), 20.0).resample(30.0)
    angle = swing.rotations[6:-6, 1, 2]
    exact = 0.5 * np.sin(2 * np.pi * 1.3 * np.arange(6, 84) / 30.0)
    jerk = np.abs(np.diff(angle, 3)).max() * 30 ** 3
    assert np.abs(angle - exact).max() < 0.01
    assert jerk < 1.3 * 0.5 * (2 * np.pi * 1.3) ** 3     # the swing's own largest jerk, within 30 %


def test_quat_log_unsigned_matches_scipy():
    q = Rotation.random(5000, random_state=4).as_quat()
    q[::3] *= -1.0                    # both signs: -q turns by 2 pi minus the angle, about the same axis
    shortest = Rotation.from_quat(q).as_rotvec()
    angle = np.linalg.norm(shortest, axis=1)
    expected = np.where(q[:, 3:] < 0, -shortest * ((2 * np.pi - angle) / angle)[:, None], shortest)
    np.testing.assert_allclose(rot.quat_log_unsigned(q), expected, rtol=1e-13, atol=1e-15)



def test_the_sandwich_is_the_two_products():
    a, b = Rotation.random(5, random_state=8).as_quat(), Rotation.random(5, random_state=9).as_quat()
    q = Rotation.random(300 * 5, random_state=10).as_quat().reshape(300, 5, 4)
    np.testing.assert_allclose(rot.quat_sandwich(a, q, b), rot.quat_mul(a[None], rot.quat_mul(q, b[None])), atol=1e-15)


def test_the_arctangent_is_within_two_ulp_of_the_exact_one():
    rng = np.random.default_rng(7)
    y = np.concatenate([rng.random(50000), 10.0 ** rng.uniform(-30, 5, 50000), [0.0, 1.0, 0.0, 2.0, 1e-300]])
    x = np.concatenate([rng.random(50000), 10.0 ** rng.uniform(-30, 5, 50000), [1.0, 0.0, 0.0, 2.0, 1.0]])
    exact = np.arctan2(y.astype(np.longdouble), x.astype(np.longdouble))
    got = rot._atan2_nonnegative(y, x)
    ulp = np.spacing(exact.astype(np.float64))
    assert np.max(np.abs(got - exact) / np.where(exact > 0, ulp, 1.0)) <= 2.0
    assert got[-5:-1].tolist() == [0.0, np.pi / 2, 0.0, np.pi / 4]


def test_quat_log_unsigned_gives_the_same_bits_in_any_memory_layout():
    q = Rotation.random(20000, random_state=4).as_quat()
    q[::3] *= -1.0
    first = rot.quat_log_unsigned(q)
    assert np.array_equal(rot.quat_log_unsigned(q), first)
    for offset in range(1, 4):        # the same values at other addresses, strided or not
        moved = np.zeros(q.size * 2 + offset)[offset:offset + q.size * 2].reshape(-1, 8)[:, :4]
        moved[:] = q
        assert np.array_equal(rot.quat_log_unsigned(moved), first)
        assert np.array_equal(rot.quat_log_unsigned(np.ascontiguousarray(moved)), first)


def test_fk_of_some_joints_is_the_full_fk_there_and_nan_elsewhere():
    skeleton = small_skeleton()
    motion = random_motion(skeleton)
    positions, globals_ = fk(motion)
    leaf = skeleton.num_joints - 1
    wanted = {leaf, 0}
    j = leaf
    while j > 0:
        j = int(skeleton.parents[j])
        wanted.add(j)
    some_positions, some_globals = fk(motion, joints=[leaf])
    for j in range(skeleton.num_joints):
        if j in wanted:
            assert np.array_equal(some_positions[:, j], positions[:, j])
            assert np.array_equal(some_globals[:, j], globals_[:, j])
        else:
            assert np.isnan(some_positions[:, j]).all() and np.isnan(some_globals[:, j]).all()


def test_pruned_motion_keeps_the_kept_joints_poses():
    skeleton = small_skeleton()
    motion = random_motion(skeleton)
    leaf = skeleton.names[-1]
    pruned = motion.pruned([leaf])
    kept = [skeleton.names.index(n) for n in pruned.skeleton.names]
    assert pruned.skeleton.names[0] == skeleton.names[0] and leaf in pruned.skeleton.names
    assert len(kept) < skeleton.num_joints
    positions, globals_ = fk(motion)
    pruned_positions, pruned_globals = fk(pruned)
    np.testing.assert_array_equal(pruned_positions, positions[:, kept])
    np.testing.assert_array_equal(pruned_globals, globals_[:, kept])
    assert motion.pruned(skeleton.names) is motion


@pytest.mark.parametrize("mode", rot.EULER_MODES)
def test_euler_modes_in_numpy_agree_with_scipy(mode):
    """Mode 'XYZ' is scipy's extrinsic 'xyz'; angles stay in x, y, z order."""
    rotation = Rotation.random(200, random_state=1)
    columns = ["xyz".index(a) for a in mode.lower()]
    values = np.empty((200, 3))
    values[:, columns] = rotation.as_euler(mode.lower())
    q = rot.euler_mode_to_quat(values, mode)
    assert np.degrees(rot.angle_between_unit_quats(q, rotation.as_quat())).max() < 1e-5  # arccos: ~1e-6 floor
    # the written-out product of the three axis rotations: the same quaternions to rounding
    exact = Rotation.from_euler(mode.lower(), values[:, columns]).as_quat()
    np.testing.assert_allclose(q, exact * np.sign(np.sum(q * exact, axis=1))[:, None], atol=1e-14)
    back = rot.quat_to_euler_mode(rotation.as_quat(), mode)
    assert np.degrees(rot.angle_between_unit_quats(rot.euler_mode_to_quat(back, mode), rotation.as_quat())).max() < 1e-5
    locked = values.copy()
    locked[:, columns[1]] = np.pi / 2  # gimbal lock: still a triple of the same rotation
    q = rot.euler_mode_to_quat(locked, mode)
    back = rot.quat_to_euler_mode(q, mode)
    assert np.degrees(rot.angle_between_unit_quats(rot.euler_mode_to_quat(back, mode), q)).max() < 1e-4
    assert np.allclose(rot.quat_to_expmap_numpy(rotation.as_quat()), rotation.as_rotvec())


def test_the_numpy_part_needs_no_scipy():
    """Blender's main thread imports this module with the add-on; a stock Blender has no scipy."""
    script = ("import sys\nsys.modules['scipy'] = None\n"
              "from core.motion import rotations as rot\n"
              "q = rot.euler_mode_to_quat([[0.1, 0.2, 0.3]], 'XYZ')\n"
              "print(rot.quat_to_euler_mode(q, 'XYZ'), rot.angle_between_unit_quats(rot.quat_mul(q, q), q))\n")
    result = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_soft_limit_swing_eases_only_above_the_knee_and_keeps_the_twist():
    d = np.array([0.0, 1.0, 0.0])
    angles = np.radians(np.linspace(0.0, 179.0, 400))
    # a swing about x by each angle, after a twist of 0.7 rad about the direction itself
    twist = rot.expmap_to_quat(np.array([0.0, 0.7, 0.0]))
    q = rot.quat_mul(rot.expmap_to_quat(np.stack([angles, 0 * angles, 0 * angles], axis=1)), twist[None])
    eased = rot.soft_limit_swing(q, d, 110.0, 85.0)
    bend = np.degrees(np.arccos(np.clip(rot.quat_apply(eased, np.broadcast_to(d, (400, 3))) @ d, -1, 1)))
    below = np.degrees(angles) <= 85.0
    np.testing.assert_allclose(bend[below], np.degrees(angles[below]), atol=1e-6)
    np.testing.assert_allclose(rot.angle_between_quats(eased[below], q[below]), 0.0, atol=1e-7)
    assert bend.max() < 110.0 and np.all(np.diff(bend) > 0)          # monotone, never reaches the limit
    steps = np.diff(bend)
    assert steps.max() <= np.degrees(angles[1] - angles[0]) + 1e-6     # no jump: slope at most 1
    # the twist about the direction is untouched: the eased rotation differs by a swing only
    swing = rot.quat_mul(eased, rot.quat_inv(q))
    axis = rot.quat_to_expmap(swing)
    np.testing.assert_allclose(axis @ d, 0.0, atol=1e-7)


def test_expmap_near_keeps_the_reference_branch():
    from core.motion.rotations import expmap_near, expmap_to_quat, quat_to_expmap

    axis = np.array([0.0, 0.6, 0.8])
    reference = axis * 3.3                       # past pi: the motion's own branch
    q = expmap_to_quat(axis * 3.25)              # a small change of that frame
    near = expmap_near(q, reference)
    assert np.allclose(near, axis * 3.25)
    assert np.linalg.norm(quat_to_expmap(q) - reference) > 1.0   # the principal branch would jump
    assert np.allclose(expmap_near(q[None], np.zeros((1, 3))), quat_to_expmap(q[None]))
