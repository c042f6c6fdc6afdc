"""core/rig/body.py: the whole body (neck, head, clavicles, fingers) around the generated upper body."""
import numpy as np
import pytest

from core.rig import body as bd
from core.errors import GestureError
from core.motion import rotations as rot
from core.motion.motion import Motion
from core.motion.skeleton import fk
from core.motion.zeggs import UPPER9_NAMES, zeggs_upper9_skeleton

from conftest import shared_path


@pytest.fixture(scope="module")
def model():
    return bd.BodyModel.load()


def _upper(frames=200, seed=0, amplitude=0.3):
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / 20.0
    skeleton = zeggs_upper9_skeleton()
    rotations = amplitude * np.sin(2 * np.pi * rng.uniform(0.2, 1.0, (1, 9, 3)) * t[:, None, None]
                             + rng.uniform(0, 6, (1, 9, 3)))
    rotations[:, 0] = [-0.2, 0.0, 0.0]  # ZEGGS hips pitch back at standing
    root = np.stack([np.zeros(frames), 0.9 + 0.01 * np.sin(t), np.zeros(frames)], axis=1)
    return Motion(skeleton, rotations, root, 20.0)


def _speech(seconds, rng, loud=1.0):
    t = np.arange(int(seconds * 16000)) / 16000
    syllables = (np.sin(2 * np.pi * 4.0 * t) > 0.3).astype(float)
    return (loud * 0.1 * syllables * rng.standard_normal(len(t))).astype(np.float32)


def test_upper_body_keeps_the_generated_world_rotations(model):
    upper = _upper()
    full = model.whole_body(upper, _speech(10, np.random.default_rng(0)), seed=1)
    assert full.skeleton.num_joints == 75 and full.num_frames == upper.num_frames
    _, g_up = fk(upper)
    _, g_full = fk(full)
    for name in UPPER9_NAMES:
        angle = rot.angle_between_quats(g_up[:, upper.skeleton.index(name)], g_full[:, full.skeleton.index(name)])
        assert angle.max() < 1e-6, name
    assert np.allclose(full.root_positions, upper.root_positions)


def test_head_moves_on_the_chest_and_more_while_loud(model):
    upper = _upper(400, amplitude=0.05)
    rng = np.random.default_rng(3)
    quiet = model.whole_body(upper, _speech(20, rng, loud=0.0), seed=2)
    loud = model.whole_body(upper, _speech(20, rng), seed=2)
    from core.training.body_fit import head_on_chest, head_speed

    assert (head_on_chest(loud).std(axis=0) > 1.0).all()      # degrees, every axis
    assert head_speed(loud).mean() > 1.1 * head_speed(quiet).mean()


def test_seeded(model):
    upper = _upper()
    audio = _speech(10, np.random.default_rng(0))
    a, b = (model.whole_body(upper, audio, seed=5) for _ in range(2))
    c = model.whole_body(upper, audio, seed=6)
    assert np.array_equal(a.rotations, b.rotations)
    assert not np.allclose(a.rotations, c.rotations)
    # the loudness measured early (the CLI frees hours of speech before generating) is the same
    level = bd.loudness(audio, upper.num_frames, model.fps)
    assert np.array_equal(model.whole_body(upper, level=level, seed=5).rotations, a.rotations)
    with pytest.raises(GestureError, match="loudness curve"):
        model.whole_body(upper, level=level[:-1])


def test_relaxed_hands_and_clavicles_that_follow_the_arm(model):
    upper = _upper()
    full = model.whole_body(upper, None)
    s = full.skeleton
    for side in ("Right", "Left"):
        bent = [f for f in bd.FINGERS if np.degrees(np.linalg.norm(full.rotations[:, s.index(f"{side}Hand{f}")],
                                                                   axis=-1)).mean() > 5.0]
        assert len(bent) >= 4, side                            # relaxed on average, not the flat rest
        moving = [f for f in bd.FINGERS if np.degrees(np.ptp(full.rotations[:, s.index(f"{side}Hand{f}")], axis=0)).max() > 0.5]
        assert len(moving) >= 4, side                          # subtle motion with the wrist
        shoulder = full.rotations[:, s.index(f"{side}Shoulder")]
        assert np.degrees(np.ptp(shoulder, axis=0)).max() > 1.0
    # raising the arm raises the clavicle: the shoulder joint goes up with the elbow
    heights = []
    for angle in (2.6, 1.57):   # right upper arm hanging down, then horizontal (ZEGGS frames: bone along +y)
        posed = upper.copy()
        posed.rotations[:, upper.skeleton.index("RightArm")] = [0.0, 0.0, angle]
        p_up, _ = fk(posed)
        p_full, _ = fk(model.whole_body(posed, None))
        heights.append((p_up[:, upper.skeleton.index("RightForeArm"), 1].mean(), p_full[:, s.index("RightArm"), 1].mean()))
    (elbow_down, shoulder_down), (elbow_up, shoulder_up) = heights
    assert elbow_up > elbow_down + 0.1
    assert shoulder_up > shoulder_down + 0.003


def test_spine_and_shoulder_joints_sit_where_capture_puts_them(model):
    """A real take's 9 joints on rigid links (what a generator outputs): the whole body puts its
    chest's base and its shoulder joints nearer to where the capture had them than the rigid
    links do, and they move as the capture's do."""
    from core.motion.zeggs import load_upper9

    take = load_upper9(shared_path("zeggs_upper9", "003_Neutral_2_x_1_0.npy")).resample(20.0)
    rigid = take.rigid()
    full = model.whole_body(rigid, None)

    def link(motion, child, parent):
        p, g = fk(motion)
        names = motion.skeleton.names
        return rot.quat_apply(rot.quat_inv(g[:, names.index(parent)]), p[:, names.index(child)] - p[:, names.index(parent)])

    for child, parent in (("Spine2", "Hips"), ("RightArm", "Spine3"), ("LeftArm", "Spine3")):
        real, placed, kept = (link(m, child, parent) for m in (take, full, rigid))
        placed_error = np.linalg.norm(placed - real, axis=1).mean()
        assert placed_error < 0.008 and placed_error < 0.8 * np.linalg.norm(kept - real, axis=1).mean(), child
        assert np.corrcoef(placed[:, 1], real[:, 1])[0, 1] > 0.25, child


def test_loudness_ignores_the_recording_gain():
    audio = _speech(5, np.random.default_rng(1))
    assert np.allclose(bd.loudness(audio, 100, 20.0), bd.loudness(0.05 * audio, 100, 20.0), atol=1e-6)


def test_against_the_real_take(model):
    """The head on the chest varies like the real take's (std per axis 0.5-2x) and its speed goes
    with the loudness, on the take's real upper body and speech."""
    path = shared_path("zeggs", "067_Speech_2_x_1_0.bvh")
    from core.speech.audio import load_audio
    from core.training.body_fit import measures
    from core.motion.zeggs import read_zeggs_bvh, zeggs_bvh_to_upper9

    full = read_zeggs_bvh(path).resample(20.0)
    audio = load_audio(path.with_suffix(".wav"))
    level = bd.loudness(audio, full.num_frames, 20.0)
    real = measures(full, level)
    ours = measures(model.whole_body(zeggs_bvh_to_upper9(full), audio, seed=0), level)
    ratio = ours["std"] / real["std"]
    assert (ratio > 0.5).all() and (ratio < 2.0).all(), ratio
    assert ours["speed_loudness"] > 0.5 * real["speed_loudness"]


def test_mappable_joints_are_the_body_skeleton_without_its_ends(model):
    """core.motion.joints names the joints a rig is mapped to as plain data (Blender's main thread): they
    are the body model's skeleton without end joints, fingertips and toes, with the same hierarchy."""
    from core.motion.joints import BODY_JOINTS, BODY_PARENTS, UPPER9_NAMES

    skeleton = model.skeleton
    _indices, parents = skeleton.subset_indices(list(BODY_JOINTS))
    assert list(parents) == list(BODY_PARENTS)
    assert set(UPPER9_NAMES) <= set(BODY_JOINTS)
    left_out = set(skeleton.names) - set(BODY_JOINTS)
    assert all(n.endswith(("End", "4", "ToeBase")) for n in left_out), left_out


@pytest.mark.parametrize("seed", range(6))
def test_fingers_stay_within_their_bend_and_never_bend_back(model, seed):
    """However far the generated wrists swing (here up to about 170 degrees from rest), every finger
    joint bends at most core.motion.limits' target, and the middle and end joints do not bend back
    (the real take's own shape of each channel, eased below the limit)."""
    from core.motion.limits import TARGETS
    from core.motion.measures import measure

    whole = model.whole_body(_upper(400, seed=seed, amplitude=1.5), None, seed=seed)
    m = measure(whole)
    assert np.nanmax(m.finger_bend) <= TARGETS.finger_bend
    flexion = m.finger_flexion[:, :, 1:, 1:]   # index to little finger, middle and end joints
    assert np.nanmin(flexion) > -15.0


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["diffusion", "flow"])
def test_both_generators_whole_bodies_keep_the_fingers_within_their_bend(kind):
    """The shipped generators through the pipeline, several seeds of the bundled speech: no finger
    joint bends past core.motion.limits' target, none bends back."""
    from core.models.generator import load_generator
    from core.motion.limits import TARGETS
    from core.motion.measures import measure
    from core.paths import REPO
    from core.pipeline.generate import generate_takes
    from core.speech.audio import load_audio

    speech = load_audio(REPO / "assets" / "speech_sample.wav")
    for take in generate_takes(load_generator(kind), speech, seed=1, takes=3):
        m = measure(take.body)
        assert np.nanmax(m.finger_bend) <= TARGETS.finger_bend
        assert np.nanmin(m.finger_flexion[:, :, 1:, 1:]) > -15.0
