"""BVH reading/writing: synthetic files and every BVH in ../shared/data."""
import numpy as np
import pytest

from conftest import shared_path
from core.motion import bvh as bvh_module
from core.motion import rotations as rot
from core.motion.bvh import read_bvh, read_bvh_with_info, write_bvh
from core.errors import MotionFileError
from core.motion.motion import Motion
from core.motion.skeleton import Skeleton, fk

NON_CAPTURE = ("Baseball-Milling-Idle-edited-keyframes.bvh", "traj-example.bvh")

TINY = """HIERARCHY
ROOT Hips
{
  OFFSET 0 90 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Chest
  {
    OFFSET 0 20 0
    CHANNELS 3 Yrotation Xrotation Zrotation
    End Site
    {
      OFFSET 0 10 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
1 90 2 10 20 30 0 0 90
0 91 0 0 0 0 45 0 0
"""


def rotation_error_degrees(a: Motion, b: Motion) -> float:
    return float(np.degrees(rot.angle_between_quats(rot.expmap_to_quat(a.rotations),
                                                    rot.expmap_to_quat(b.rotations))).max())


def test_tiny_file_conventions(tmp_path):
    path = tmp_path / "tiny.bvh"
    path.write_text(TINY)
    motion, info = read_bvh_with_info(path, scale=0.01)
    assert info.units == "given" and info.rotation_orders == ["ZXY", "YXZ"]
    assert motion.fps == pytest.approx(30.0, rel=1e-5)
    np.testing.assert_allclose(motion.root_positions[0], [0.01, 0.9, 0.02])  # channels, OFFSET not added
    expected = rot.euler_to_matrix([10, 20, 30], "ZXY")
    np.testing.assert_allclose(rot.expmap_to_matrix(motion.rotations[0, 0]), expected, atol=1e-12)
    positions, _ = fk(motion)
    # frame 1: chest rotation only, the chest joint sits 20 cm above the hips
    np.testing.assert_allclose(positions[1, 1], [0.0, 1.11, 0.0], atol=1e-12)
    np.testing.assert_allclose(motion.skeleton.end_sites[1], [0, 0.1, 0])


@pytest.mark.parametrize("order", rot.EULER_ORDERS)
def test_write_read_round_trip_all_orders(tmp_path, monkeypatch, order):
    rng = np.random.default_rng(5)
    skeleton = Skeleton(["Hips", "Spine", "Head"], [-1, 0, 1], [[0, 1, 0], [0, 0.2, 0.01], [0.01, 0.3, 0]])
    rotations = rng.uniform(-2.5, 2.5, size=(12, 3, 3))
    motion = Motion(skeleton, rot.expmap_continuity(rotations), rng.normal(size=(12, 3)), 60.0)
    path = tmp_path / f"{order}.bvh"
    write_bvh(path, motion, order=order)
    monkeypatch.setattr(bvh_module, "WRITE_BLOCK_FRAMES", 5)   # written in blocks: the same file
    write_bvh(tmp_path / "blocks.bvh", motion, order=order)
    assert (tmp_path / "blocks.bvh").read_text() == path.read_text()
    back, info = read_bvh_with_info(path, scale=0.01)
    assert info.rotation_orders == [order] * 3
    assert rotation_error_degrees(motion, back) < 1e-4
    np.testing.assert_allclose(fk(back)[0], fk(motion)[0], atol=1e-7)
    assert back.fps == pytest.approx(60.0)


def test_bad_files_raise_named_errors(tmp_path):
    with pytest.raises(MotionFileError, match="cannot read"):
        read_bvh(tmp_path / "missing.bvh")
    garbage = tmp_path / "garbage.bvh"
    garbage.write_bytes(b"\x00\x01 not a bvh")
    with pytest.raises(MotionFileError, match="not a BVH"):
        read_bvh(garbage)
    truncated = tmp_path / "truncated.bvh"
    truncated.write_text(TINY.rsplit("\n", 2)[0])
    with pytest.raises(MotionFileError, match="truncated"):
        read_bvh(truncated)
    nan = tmp_path / "nan.bvh"
    nan.write_text(TINY.replace("0 91 0", "0 nan 0"))
    with pytest.raises(MotionFileError, match="NaN"):
        read_bvh(nan)
    bad_channel = tmp_path / "channel.bvh"
    bad_channel.write_text(TINY.replace("Yrotation Xrotation Zrotation", "Yrotation Xrotation Wrotation"))
    with pytest.raises(MotionFileError, match="unknown channel"):
        read_bvh(bad_channel)
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(MotionFileError, match="cannot write"):
        write_bvh(blocker / "out.bvh", _tiny_motion(tmp_path))


def _tiny_motion(tmp_path):
    path = tmp_path / "tiny_ok.bvh"
    path.write_text(TINY)
    return read_bvh(path, scale=0.01)


def all_shared_bvhs():
    root = shared_path()
    files = sorted(root.rglob("*.bvh"))
    assert len(files) == 462  # 1 ZEGGS + 174 Bandai + 280 Bandai-2 + 7 retarget (README)
    return files


def test_every_shared_bvh_reads_round_trips_and_has_plausible_units(tmp_path):
    # every file is read; the round trip covers every non-Bandai file and one Bandai clip per
    # content type (all 174 share one skeleton and channel layout; this keeps the test fast)
    worst = 0.0
    round_tripped_contents = set()
    for path in all_shared_bvhs():
        if path.name in NON_CAPTURE:
            with pytest.raises(MotionFileError, match="not a capture rate"):
                read_bvh(path)
            motion, info = read_bvh_with_info(path, fps=30.0)
            assert info.units == "m"
        else:
            motion, info = read_bvh_with_info(path)
        positions = motion.global_positions()
        assert np.isfinite(positions).all()
        # metres inside core: a person is 0.5-2.5 m tall in every frame
        extent = np.ptp(positions[:, 1:], axis=1).max(axis=-1)  # Bandai's joint_Root stays behind
        assert 0.5 < np.median(extent) < 2.5, (path.name, np.median(extent))
        if "bandai" in str(path):
            content = path.name.split("_")[1]
            if content in round_tripped_contents:
                continue
            round_tripped_contents.add(content)
        out = tmp_path / "out.bvh"
        write_bvh(out, motion)
        back = read_bvh(out, scale=0.01)
        error = rotation_error_degrees(motion, back)
        worst = max(worst, error)
        assert error < 1e-4, path.name
        np.testing.assert_allclose(fk(back)[0], positions, atol=1e-6, err_msg=path.name)
    assert worst < 1e-4


def test_units_of_each_source():
    zeggs, info = read_bvh_with_info(shared_path("zeggs", "067_Speech_2_x_1_0.bvh"))
    assert info.units == "cm" and zeggs.num_frames == 2065 and zeggs.fps == pytest.approx(30.0)
    assert 0.85 < zeggs.root_positions[0, 1] < 0.9  # hips height in metres
    xia, info = read_bvh_with_info(shared_path("retarget", "Xia", "normal.bvh"))
    assert info.units == "normalised" and xia.fps == pytest.approx(120.0) and xia.num_frames == 360
    assert np.ptp(xia.global_positions()[0, :, 1]) == pytest.approx(1.7)
    joe, info = read_bvh_with_info(shared_path("retarget", "Joe", "Walk-In-Circle.bvh"))
    assert info.units == "cm" and joe.skeleton.names[0].startswith("mixamorig7:")
    bandai, info = read_bvh_with_info(shared_path("bandai", "dataset-1_dash_active_001.bvh"))
    assert info.units == "cm" and info.rotation_orders[1] == "ZXY" and bandai.skeleton.num_joints == 22
