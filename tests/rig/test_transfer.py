"""core/rig/transfer.py: the whole body on another skeleton with planted feet and the hips in place."""
import numpy as np
import pytest

from core.rig import body as bd
from core.rig import transfer as tr
from core.motion.motion import Motion
from core.motion.skeleton import Skeleton, fk
from core.motion.zeggs import zeggs_upper9_skeleton


@pytest.fixture(scope="module")
def full():
    rng = np.random.default_rng(0)
    frames = 240
    t = np.arange(frames) / 20.0
    rotations = 0.15 * np.sin(2 * np.pi * rng.uniform(0.2, 0.8, (1, 9, 3)) * t[:, None, None]
                              + rng.uniform(0, 6, (1, 9, 3)))
    rotations[:, 0, 0] -= 0.2                    # hips pitched back as in ZEGGS
    rotations[:, 3:, 2] += [1.2, 0.3, 0.0, -1.2, -0.3, 0.0]   # arms roughly down
    root = np.stack([0.3 * t / t[-1], 0.9 + 0.01 * np.sin(2 * t), 0.1 * np.sin(t)], axis=1)  # drifting
    upper = Motion(zeggs_upper9_skeleton(), rotations, root, 20.0)
    return bd.BodyModel.load().whole_body(upper, None)


def _rig(full):
    """The body skeleton under Mixamo names, rest offsets scaled (a shorter character)."""
    s = full.skeleton
    return Skeleton([f"mixamorig:{n}" for n in s.names], s.parents, s.offsets * 0.9)


def test_planted_in_place(full):
    rig = _rig(full)
    mapping = {n: f"mixamorig:{n}" for n in full.skeleton.names}
    take = tr.body_on_rig(full, rig, mapping)
    positions, _ = fk(take.motion)
    assert len(take.legs) == 2
    for leg in take.legs:
        ankle = positions[:, leg.foot]
        assert np.linalg.norm(ankle - ankle[0], axis=-1).max() < 0.01
        assert np.ptp(ankle[:, 1]) < 0.01
        assert leg.thigh in take.rotated and leg.foot in take.rotated
    hips = positions[:, 0]
    assert np.linalg.norm((hips - hips[0])[:, [0, 2]], axis=-1).max() < 0.02   # no horizontal drift
    assert np.ptp(hips[:, 1]) > 0.005                                          # still rises and sinks
    assert take.located == [0]


def test_keep_translation_follows_the_model(full):
    rig = _rig(full)
    mapping = {n: f"mixamorig:{n}" for n in full.skeleton.names}
    take = tr.body_on_rig(full, rig, mapping, root="KEEP")
    positions, _ = fk(take.motion)
    drift = positions[-1, 0, 0] - positions[0, 0, 0]
    assert drift == pytest.approx(0.9 * (full.root_positions[-1, 0] - full.root_positions[0, 0]), abs=0.01)


def test_switches_choose_the_keyed_joints(full):
    rig = _rig(full)
    mapping = {n: f"mixamorig:{n}" for n in full.skeleton.names}
    names = rig.names
    every = tr.body_on_rig(full, rig, mapping)
    bare = tr.body_on_rig(full, rig, mapping, head=False, hands=False, legs="UNTOUCHED")
    keyed = {names[j] for j in every.rotated}
    assert {"mixamorig:Head", "mixamorig:RightHandIndex2", "mixamorig:LeftUpLeg"} <= keyed
    keyed = {names[j] for j in bare.rotated}
    assert "mixamorig:Head" not in keyed and "mixamorig:RightHandIndex2" not in keyed
    assert "mixamorig:LeftUpLeg" not in keyed and not bare.legs
    follow = tr.body_on_rig(full, rig, mapping, legs="FOLLOW")
    assert {f"mixamorig:{s}{p}" for s in ("Left", "Right") for p in ("UpLeg", "Leg", "Foot")} <= \
        {names[j] for j in follow.rotated}
    upper = tr.body_on_rig(full, rig, mapping, drive_hips=False)
    assert 0 not in upper.rotated and not upper.legs and not upper.located


def test_follow_hips_legs_hang_straight_under_the_hips_posture_and_swing_with_them(full):
    """The body model's hips stand pitched back (as ZEGGS hips do): legs at rest under them would
    lean back the whole take; Follow Hips hangs them straight under the hips' posture (their pose
    over 2 s) and they swing, rigid, with the hips' turns about it."""
    rig = _rig(full)
    mapping = {n: f"mixamorig:{n}" for n in full.skeleton.names}
    take = tr.body_on_rig(full, rig, mapping, legs="FOLLOW")
    positions, _ = fk(take.motion)
    rest, _ = rig.rest_globals()
    for leg in take.legs:
        thigh = positions[:, leg.shin] - positions[:, leg.thigh]
        shin = positions[:, leg.foot] - positions[:, leg.shin]
        rest_thigh = rest[0, leg.shin] - rest[0, leg.thigh]
        mean = thigh.mean(axis=0)
        assert np.degrees(np.arccos(mean @ rest_thigh / np.linalg.norm(mean) / np.linalg.norm(rest_thigh))) < 2.0
        cosine = np.sum(thigh * shin, axis=1) / np.linalg.norm(thigh, axis=1) / np.linalg.norm(shin, axis=1)
        assert np.ptp(cosine) < 1e-6                   # the knee keeps its rest angle
        assert np.ptp(thigh, axis=0).max() > 0.01      # and the legs swing
    hips_pitch = tr.body_on_rig(full, rig, mapping, legs="UNTOUCHED")
    at_rest, _ = fk(hips_pitch.motion)
    leaning = at_rest[:, take.legs[0].shin] - at_rest[:, take.legs[0].thigh]
    rest_thigh = rest[0, take.legs[0].shin] - rest[0, take.legs[0].thigh]
    angle = np.degrees(np.arccos(leaning.mean(axis=0) @ rest_thigh / np.linalg.norm(leaning.mean(axis=0))
                                 / np.linalg.norm(rest_thigh)))
    assert angle > 5.0     # what legs at rest under these hips would do


@pytest.mark.parametrize("drive_hips", [True, False])
def test_torso_leans_as_the_model_with_and_without_the_hips(full, drive_hips):
    rig = _rig(full)
    mapping = {n: f"mixamorig:{n}" for n in full.skeleton.names if n not in ("Spine2",)}  # a 3-bone spine
    take = tr.body_on_rig(full, rig, mapping, drive_hips=drive_hips)
    src, _ = fk(full)
    got, _ = fk(take.motion)

    def lean(p, hips, neck):
        v = p[:, neck] - p[:, hips]
        return np.degrees(np.arccos(v[:, 1] / np.linalg.norm(v, axis=-1)))

    s = full.skeleton
    want = lean(src, 0, s.index("Neck"))
    assert np.ptp(want) > 1.0
    assert np.abs(lean(got, 0, s.index("Neck")) - want).max() < 1.0
    if not drive_hips:
        assert np.abs(take.motion.rotations[:, 0]).max() == 0.0     # the pelvis stays
