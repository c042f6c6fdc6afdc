"""ZEGGS: upper9 arrays, the 067 arm correction, mirroring against the dataset's mirrored takes."""
import numpy as np
import pytest

from conftest import shared_path
from core.motion import rotations as rot
from core.errors import MotionFileError
from core.motion.skeleton import fk
from core.motion.zeggs import (
    UPPER9_NAMES,
    UPPER9_OFFSETS,
    load_upper9,
    read_zeggs_bvh,
    upper9_arrays,
    zeggs_bvh_to_upper9,
    zeggs_upper9_skeleton,
)

TAKES = ["001_Neutral_0_x_1_0", "001_Neutral_0_mirror_x_1_0", "003_Neutral_2_x_1_0", "003_Neutral_2_mirror_x_1_0"]
BVH_067 = ("zeggs", "067_Speech_2_x_1_0.bvh")
# upper9 README table: rigid links (child index -> offset in the parent's frame, metres)
RIGID = {2: [0, 0.117467, 0], 4: [0, 0.296284, 0], 5: [0, 0.228576, 0],
         7: [0, 0.287248, 0], 8: [0.006444, 0.257162, -0.003289]}


def local_offsets(positions, global_quats, parents):
    out = np.zeros_like(positions)
    for j in range(1, positions.shape[1]):
        p = parents[j]
        out[:, j] = rot.quat_apply(rot.quat_inv(global_quats[:, p]), positions[:, j] - positions[:, p])
    return out


@pytest.mark.parametrize("take", TAKES)
def test_upper9_fk_reproduces_stored_positions_within_1mm(take):
    path = shared_path("zeggs_upper9", take + ".npy")
    stored = np.load(path)
    motion = load_upper9(path)
    assert motion.fps == 60 and motion.skeleton.names == UPPER9_NAMES
    positions, globals_ = fk(motion)
    assert np.abs(positions - stored[..., :3]).max() < 1e-3
    assert rot.angle_between_quats(globals_, stored[..., 3:]).max() < 1e-6
    # exp-maps are continuous although the stored quaternions flip sign
    assert np.abs(np.diff(motion.rotations, axis=0)).max() < 0.5
    np.testing.assert_allclose(upper9_arrays(motion), stored, atol=1e-6)
    # the rest skeleton (what generators use) stays within a few cm of the stored positions
    rest_positions, _ = fk(type(motion)(motion.skeleton, motion.rotations, motion.root_positions, 60.0))
    assert np.linalg.norm(rest_positions - stored[..., :3], axis=-1).mean() < 0.02


def test_067_correction_matches_the_upper9_format():
    path = shared_path(*BVH_067)
    corrected = zeggs_bvh_to_upper9(read_zeggs_bvh(path))
    raw = zeggs_bvh_to_upper9(read_zeggs_bvh(path, correct_arms=False))
    skeleton = zeggs_upper9_skeleton()
    for motion in (corrected, raw):
        assert motion.num_frames == 2065 and motion.fps == 30
    positions, globals_ = fk(corrected)
    offsets = local_offsets(positions, globals_, skeleton.parents)
    raw_positions, raw_globals = fk(raw)
    raw_offsets = local_offsets(raw_positions, raw_globals, skeleton.parents)
    for j, expected in RIGID.items():
        # corrected: the rigid links are the upper9 offsets in every frame (original ZEGGS frames)
        assert np.abs(offsets[:, j] - expected).max() < 1e-3, UPPER9_NAMES[j]
    # uncorrected, the arm links point along the re-expressed T-pose axes instead
    assert np.abs(raw_offsets[:, 4] - RIGID[4]).max() > 0.1
    # the non-rigid links agree with the upper9 takes' mean offsets within 1 cm
    for j in (1, 3, 6):
        assert np.linalg.norm(offsets[:, j].mean(axis=0) - UPPER9_OFFSETS[j]) < 0.01, UPPER9_NAMES[j]


def test_067_corrected_full_fk_matches_its_9_joint_derivation_within_1cm():
    full = read_zeggs_bvh(shared_path(*BVH_067))
    derived = zeggs_bvh_to_upper9(full)
    indices = [full.skeleton.index(n) for n in UPPER9_NAMES]
    full_positions = fk(full)[0][:, indices]
    assert np.abs(fk(derived)[0] - full_positions).max() < 0.01
    # README: read as written the wrists are ~14 cm away from the original channel values
    raw = read_zeggs_bvh(shared_path(*BVH_067), correct_arms=False)
    wrist = full.skeleton.index("RightHand")
    moved = np.linalg.norm(fk(raw)[0][:, wrist] - fk(full)[0][:, wrist], axis=-1)
    assert 0.12 < moved.mean() < 0.16
    hips = np.linalg.norm(fk(raw)[0][:, 0] - fk(full)[0][:, 0], axis=-1)
    assert hips.max() < 1e-9


def test_mirror_matches_the_datasets_mirrored_take():
    original = load_upper9(shared_path("zeggs_upper9", "001_Neutral_0_x_1_0.npy"))
    shipped = load_upper9(shared_path("zeggs_upper9", "001_Neutral_0_mirror_x_1_0.npy"))
    frames = shipped.num_frames
    ours = original.slice(0, frames).mirrored()
    ours_positions = fk(ours)[0]
    shipped_positions = fk(shipped)[0]
    error = np.linalg.norm(ours_positions - shipped_positions, axis=-1).mean(axis=0)
    # README: 0.1-0.2 cm at hips, spine and wrists, about 3.3 cm at the elbows
    for name in ("Hips", "Spine2", "RightHand", "LeftHand"):
        assert error[UPPER9_NAMES.index(name)] < 0.005, name
    assert error[UPPER9_NAMES.index("RightForeArm")] < 0.05
    twice = ours.mirrored()
    np.testing.assert_allclose(fk(twice)[0], fk(original.slice(0, frames))[0], atol=1e-9)


def test_bad_upper9_arrays_raise(tmp_path):
    wrong = tmp_path / "wrong.npy"
    np.save(wrong, np.zeros((10, 8, 7)))
    with pytest.raises(MotionFileError, match=r"\(frames, 9, 7\)"):
        load_upper9(wrong)
    not_unit = tmp_path / "not_unit.npy"
    np.save(not_unit, np.zeros((10, 9, 7)))
    with pytest.raises(MotionFileError, match="unit length"):
        load_upper9(not_unit)
    text = tmp_path / "text.npy"
    text.write_text("hello")
    with pytest.raises(MotionFileError, match="cannot read"):
        load_upper9(text)


def test_arm_correction_only_for_the_zeggs_joint_set(tmp_path):
    """A T-pose skeleton with ZEGGS-like names but without ZEGGS's end joints is not 'corrected'."""
    from core.motion.bvh import read_bvh
    from core.training.dataset import nine_joint_motion

    text = shared_path(*BVH_067).read_text()
    renamed = tmp_path / "trinity_like.bvh"
    renamed.write_text(text.replace("ForeArmEnd", "ForeArmTip").replace("UpLegEnd", "UpLegTip"))
    with pytest.raises(MotionFileError, match="not a ZEGGS BVH"):
        read_zeggs_bvh(renamed)
    generic = nine_joint_motion(renamed)
    expected = zeggs_bvh_to_upper9(read_bvh(shared_path(*BVH_067)))  # as written, uncorrected
    np.testing.assert_allclose(fk(generic)[0], fk(expected)[0], atol=1e-9)
