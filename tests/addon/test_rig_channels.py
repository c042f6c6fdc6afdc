"""gesture_addon.rig_channels: armatures as core skeletons and pose-bone channels (no bpy)."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import addon_module
from core.motion import rotations as rot
from core.motion.skeleton import fk

rc = addon_module("gesture_addon.rig_channels")


def _angle(a, b):
    return rot.angle_between_quats(a, b)


@pytest.mark.parametrize("mode", ["QUATERNION", "AXIS_ANGLE", *rot.EULER_MODES])
def test_channels_round_trip_and_continuity(mode):
    # a spin of 3 pi about z with wobbles: quaternions cross hemispheres, eulers cross +-pi
    t = np.linspace(0, 1, 400)
    spin = Rotation.from_euler("xyz", np.stack([0.4 * np.sin(9 * t), 0.3 * np.cos(7 * t), 3 * np.pi * t], axis=1))
    r = spin.as_rotvec()
    values = rc.bone_channels(r, mode)
    back = rc.channels_to_expmap(values, mode)
    assert np.max(_angle(rot.expmap_to_quat(r), rot.expmap_to_quat(back))) < 1e-6
    step = np.abs(np.diff(values, axis=0)).max()
    assert step < 0.5  # no sign flips of quaternions, no 2 pi jumps of eulers
    if mode in rot.EULER_MODES:
        # the euler channels reproduce Blender's convention R = Rz Ry Rx for 'XYZ'
        order = mode.lower()
        m = Rotation.from_euler(order, values[:, ["xyz".index(a) for a in order]]).as_matrix()
        assert np.allclose(m, Rotation.from_rotvec(r).as_matrix(), atol=1e-6)


@pytest.mark.parametrize("mode", ["QUATERNION", "AXIS_ANGLE", "XYZ", "ZXY"])
def test_channels_to_quaternions_are_the_rotations_continuous_in_sign(mode):
    t = np.linspace(0, 1, 400)
    r = Rotation.from_euler("xyz", np.stack([0.4 * np.sin(9 * t), 0.3 * np.cos(7 * t), 3 * np.pi * t], axis=1)).as_rotvec()
    values = rc.bone_channels(r, mode)
    if mode == "QUATERNION":   # a sign flip and an unnormalised key, as a user's keys may hold
        values[200:] *= -1.0
        values[50] *= 2.0
    q = rc.channels_to_quat(values, mode)
    assert np.max(_angle(rot.expmap_to_quat(r), q)) < 1e-6
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert (np.sum(q[1:] * q[:-1], axis=1) > 0).all()


@pytest.mark.parametrize("mode", ["QUATERNION", "AXIS_ANGLE", "YXZ"])
def test_channels_of_several_bones_at_once_are_each_bones_own(mode):
    t = np.linspace(0, 1, 300)[:, None]
    bones = np.stack([Rotation.from_euler("xyz", np.hstack([np.sin(5 * t + k), 0.5 * np.cos(3 * t), 4 * t * k]))
                      .as_rotvec() for k in range(3)], axis=1)
    together = rc.bone_channels(bones, mode)
    assert together.shape == (300, 3, 3 if mode == "YXZ" else 4)
    for k in range(3):
        assert np.array_equal(together[:, k], rc.bone_channels(bones[:, k], mode))


def test_euler_xyz_is_blender_order():
    values = rc.bone_channels(Rotation.from_euler("xyz", [[0.3, -0.2, 0.5]]).as_rotvec(), "XYZ")
    assert np.allclose(values, [[0.3, -0.2, 0.5]])
    rz, ry, rx = (Rotation.from_euler(a, v).as_matrix() for a, v in (("z", 0.5), ("y", -0.2), ("x", 0.3)))
    assert np.allclose(Rotation.from_rotvec(rc.channels_to_expmap(values, "XYZ")).as_matrix()[0], rz @ ry @ rx)


def _blender_pose(rest: rc.ArmatureRest, basis):
    """Blender's formula in numpy: pose_j = pose_p @ (Rest_p^-1 Rest_j) @ basis_j (armature space)."""
    frames = basis.shape[0]
    pose = np.zeros((frames, len(rest.names), 4, 4))
    for j, p in enumerate(rest.parents):
        b = np.tile(np.eye(4), (frames, 1, 1))
        b[:, :3, :3] = Rotation.from_rotvec(basis[:, j]).as_matrix()
        if p < 0:
            pose[:, j] = rest.matrix_local[j] @ b
        else:
            pose[:, j] = pose[:, p] @ (np.linalg.inv(rest.matrix_local[p]) @ rest.matrix_local[j]) @ b
    return rest.matrix_world @ pose


def _random_rest(seed=0):
    rng = np.random.default_rng(seed)
    names = ["root", "spine", "arm.L", "arm.R"]
    parents = [-1, 0, 1, 1]
    mats = []
    for k in range(4):
        m = np.eye(4)
        m[:3, :3] = Rotation.random(random_state=seed + k).as_matrix()
        m[:3, 3] = rng.normal(size=3)
        mats.append(m)
    world = np.eye(4)
    world[:3, :3] = Rotation.from_euler("xyz", [0.2, 0.4, 1.0]).as_matrix() * 2.0
    world[:3, 3] = [1.0, -2.0, 0.5]
    return rc.ArmatureRest(names, parents, np.array(mats), world)


def test_armature_skeleton_fk_matches_blender_pose_formula():
    rest = _random_rest()
    basis = np.random.default_rng(5).normal(scale=0.7, size=(6, 4, 3))
    motion = rc.armature_motion(rest, basis, 24.0)
    positions, globals_ = fk(motion)
    world = _blender_pose(rest, basis)
    a = rc.Y_UP_TO_Z_UP
    for j in range(4):
        r_world = np.stack([rc._orthonormal(m[:3, :3]) for m in world[:, j]])
        expected = Rotation.from_matrix(a.T @ r_world).as_quat()
        assert np.max(_angle(globals_[:, j + 1], expected)) < 1e-6
        assert np.allclose(positions[:, j + 1], (a.T @ world[:, j, :3, 3].T).T, atol=1e-6)


def test_bone_location_reproduces_translation():
    rest = _random_rest(1)
    basis = np.zeros((3, 4, 3))
    loc = {1: np.array([[0.0, 0, 0], [0.1, 0.2, -0.3], [0.5, 0, 0.1]])}
    motion = rc.armature_motion(rest, basis, 24.0, loc)
    back = rc.bone_location(motion, 2, rest.object_scale)
    assert np.allclose(back, loc[1], atol=1e-9)


def test_parents_first_order():
    order = rc.parents_first_order([2, -1, 1, 0])
    assert order.index(1) < order.index(2) < order.index(0) < order.index(3)
