"""core.pipeline.directing: energy over time, keyed poses, a regenerated range joined to the take,
and the command line's --energy, --keys and --regenerate."""
import json

import numpy as np
import pytest
import soundfile as sf

from core.commands.cli import main
from core.errors import ArgumentError
from core.motion import rotations as rot
from core.motion.bvh import read_bvh
from core.paths import REPO
from core.pipeline import directing
from core.pipeline.rhythm import RhythmMap

FPS = 30.0


def _take(frames=300, joints=4, seed=0):
    """Smooth random local rotations (T, J, 4) that move like gestures (a few degrees a frame)."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / FPS
    freq = rng.uniform(0.3, 1.5, (1, joints, 3))
    phase = rng.uniform(0, 2 * np.pi, (1, joints, 3))
    return rot.expmap_to_quat(0.6 * np.sin(2 * np.pi * freq * t[:, None, None] + phase))


def _steps(q):
    return directing.step_speed(q)


# --- energy ---------------------------------------------------------------------------------

def test_energy_one_everywhere_is_no_change_at_all():
    assert directing.energy_gain(None, 100, 20.0) is None
    assert directing.energy_gain(1.0, 100, 20.0) is None
    assert directing.energy_gain(directing.Energy([0.0, 5.0, 9.0], [1.0, 1.0, 1.0]), 100, 20.0) is None
    rhythm = RhythmMap(np.linspace(0.5, 1.5, 100), None)
    assert directing.with_energy(rhythm, None) is rhythm
    assert directing.with_energy(None, None) is None


def test_energy_multiplies_the_rhythm_gain_per_frame():
    energy = directing.Energy([0.0, 1.0, 2.0], [1.0, 0.2, 2.0])
    gain = directing.energy_gain(energy, 60, 20.0)   # 3 s at 20 fps: held after 2 s
    assert gain[0] == 1.0 and gain[20] == pytest.approx(0.2) and gain[59] == 2.0
    assert gain[10] == pytest.approx(0.6)            # linear between points
    rhythm = RhythmMap(np.full(60, 0.5), np.arange(60.0))
    combined = directing.with_energy(rhythm, gain)
    assert np.allclose(combined.gain, 0.5 * gain) and combined.clock is rhythm.clock
    per_channel = directing.with_energy(RhythmMap(np.ones((60, 3)), None), gain)
    assert per_channel.gain.shape == (60, 3) and np.allclose(per_channel.gain[:, 2], gain)
    assert np.array_equal(directing.with_energy(None, gain).gain, gain)


def test_energy_curves_are_checked_and_read_from_csv(tmp_path):
    with pytest.raises(ArgumentError, match="between 0 and 2"):
        directing.Energy.constant(2.5)
    with pytest.raises(ArgumentError, match="increase"):
        directing.Energy([0.0, 0.0], [1.0, 1.0])
    with pytest.raises(ArgumentError, match="finite"):
        directing.Energy([0.0, 1.0], [1.0, np.nan])
    path = tmp_path / "energy.csv"
    path.write_text("time,energy\n0, 1\n# a calm aside\n15.0, 0.2\n\n18.3;0.2\n19, 1\n")
    curve = directing.Energy.read_csv(path)
    assert list(curve.times) == [0.0, 15.0, 18.3, 19.0] and list(curve.values) == [1.0, 0.2, 0.2, 1.0]
    path.write_text("0, 1\n1, loud\n")
    with pytest.raises(ArgumentError, match="line 2"):
        directing.Energy.read_csv(path)
    path.write_text("time,energy\n")
    with pytest.raises(ArgumentError, match="no 'time, energy' rows"):
        directing.Energy.read_csv(path)
    per_frame = directing.Energy.per_frame([1.0, 0.5, 0.5], 30.0)
    assert np.allclose(per_frame.times, [0, 1 / 30, 2 / 30])


# --- keyed poses ----------------------------------------------------------------------------

def test_keys_are_hit_exactly_without_a_snap_and_the_rest_is_untouched():
    take = _take()
    target = rot.expmap_to_quat(np.array([0.9, 0.0, 0.4]))
    keys = {1: {100: target, 200: rot.expmap_to_quat(np.array([0.0, 0.8, 0.0]))}}
    out = directing.follow_keys(take, keys, FPS)
    for frame, q in keys[1].items():
        assert rot.angle_between_quats(out[frame, 1], q) < 1e-9
    reach = int(np.ceil(directing.MAX_KEY_REACH_S * FPS))
    far = np.r_[0:max(100 - reach, 0), min(200 + reach + 1, 300):300]
    assert np.array_equal(out[far], take[far])                       # bit for bit where no key reaches
    assert np.array_equal(out[:, [0, 2, 3]], take[:, [0, 2, 3]])     # other joints untouched
    steps, own = _steps(out)[:, 1], _steps(take)[:, 1]
    assert steps.max() <= 1.5 * np.percentile(own, 99)               # no snap into or out of a key
    assert steps[95:105].min() > 0.2 * own[95:105].mean()            # it moves through the key: no hold


def test_close_keys_are_solved_together_and_anchors_hold():
    take = _take(frames=120, joints=1)
    poses = {40: rot.expmap_to_quat(np.array([0.5, 0.0, 0.0])), 46: rot.expmap_to_quat(np.array([0.0, 0.5, 0.0]))}
    out = directing.follow_keys(take, {0: poses}, FPS, anchors=(30, 60))
    for frame, q in poses.items():
        assert rot.angle_between_quats(out[frame, 0], q) < 1e-9
    outside = np.r_[0:31, 60:120]
    assert np.array_equal(out[outside], take[outside])               # nothing beyond the anchors
    assert directing.follow_keys(take, {}, FPS) is not take and np.array_equal(directing.follow_keys(take, {}, FPS), take)


def test_poses_files_are_read_with_clear_errors(tmp_path):
    path = tmp_path / "poses.json"
    path.write_text(json.dumps({"poses": {"12": {"RightArm": [0, 0, 0, 2]}, "30": {"LeftArm": {"expmap": [0, 0.5, 0]}}}}))
    poses = directing.read_poses(path)
    assert np.allclose(poses[12]["RightArm"], [0, 0, 0, 1]) and np.allclose(
        poses[30]["LeftArm"], rot.expmap_to_quat(np.array([0, 0.5, 0])))
    for text, message in (('{"poses": {"x": {}}}', "not a frame number"), ('{"poses": {"1": {"A": [1, 2]}}}', "quaternion"),
                          ("[]", "expected"), ("{", "cannot read")):
        path.write_text(text)
        with pytest.raises(ArgumentError, match=message):
            directing.read_poses(path)


# --- regenerate a range ---------------------------------------------------------------------

def test_a_joined_range_changes_only_its_window_and_the_joins_are_continuous():
    old, new = _take(seed=0), _take(seed=1)
    start, end = 120, 180
    out = directing.join_rotations(old, new, start, end, FPS)
    first, stop = directing.join_window(300, start, end, FPS)
    assert (first, stop) == (120 - 8, 180 + 8)   # 0.25 s at 30 fps, rounded
    outside = np.r_[0:first, stop:300]
    assert np.array_equal(out[outside], old[outside])                 # bit for bit
    assert rot.angle_between_quats(out[150], old[150]).max() > 0.1   # the inside is the new sample
    steps, own = _steps(out), _steps(old)
    for edge in (first, stop - 1):   # no jump at either join: steps like the take's own
        assert (steps[edge - 10:edge + 10] <= 1.5 * np.percentile(own, 99, axis=0)).all()
    # velocity continuity: across each join the angular velocity changes like the take's own does
    # from frame to frame (a jump in velocity would be a step's worth, many times that)
    def velocity(q):
        return rot.quat_to_expmap(rot.quat_mul(q[1:], rot.quat_inv(q[:-1])))

    change, own_change = (np.linalg.norm(np.diff(velocity(q), axis=0), axis=-1) for q in (out, old))
    for edge in (first, stop - 1):
        assert (change[edge - 2:edge + 1] <= 2.5 * np.percentile(own_change, 99, axis=0)).all()
    moving = 0.3 * np.sin(np.arange(300) / 4.0)[:, None] * np.ones(3)
    values = directing.join_values(np.zeros((300, 3)), moving, start, end, FPS)
    assert np.array_equal(values[outside], np.zeros((len(outside), 3))) and np.abs(values[140:160]).max() > 0.2


def test_the_sign_of_a_quaternion_never_makes_a_join_or_a_key_spin():
    old = _take(seed=0)
    out = directing.join_rotations(old, -old, 120, 180, FPS)   # the same rotations, the other sign
    assert rot.angle_between_quats(out, old).max() < 1e-6
    target = rot.expmap_to_quat(np.array([0.9, 0.0, 0.4]))
    plus = directing.follow_keys(old, {1: {100: target}}, FPS)
    minus = directing.follow_keys(old, {1: {100: -target}}, FPS)
    assert rot.angle_between_quats(plus, minus).max() < 1e-9


def test_a_sample_of_the_window_alone_joins_as_the_whole_new_take_does():
    """--regenerate samples only the frames a range may change (sampled_window): the join of that
    sample, placed at its offset, is the join of a whole take holding it there."""
    from core.motion.motion import Motion
    from core.motion.zeggs import zeggs_upper9_skeleton

    skeleton = zeggs_upper9_skeleton()
    rng = np.random.default_rng(3)
    def motion(frames):
        return Motion(skeleton, 0.2 * rng.normal(size=(frames, skeleton.num_joints, 3)).cumsum(0) / frames,
                      rng.normal(size=(frames, 3)) * 0.01, FPS)
    old, part = motion(300), motion(90)
    first, stop = directing.sampled_window(300, *directing.join_window(300, 120, 180, FPS), FPS)
    assert (first, stop) == (120 - 8 - 8, 180 + 8 + 8)          # and 0.25 s of speech each side
    whole = directing._copy_motion(old)
    whole.rotations[first:first + 90], whole.root_positions[first:first + 90] = part.rotations, part.root_positions
    joined = directing.join_motion(old, part, 120, 180, offset=first)
    assert np.array_equal(joined.rotations, directing.join_motion(old, whole, 120, 180).rotations)
    assert np.array_equal(joined.root_positions[:first], old.root_positions[:first])
    with pytest.raises(ArgumentError, match="does not lie inside"):
        directing.join_motion(old, part, 120, 180, offset=250)
    energy = directing.Energy(np.array([0.0, 10.0]), np.array([0.5, 1.5]))
    assert np.allclose(energy.later(4.0).at([0.0, 6.0]), energy.at([4.0, 10.0]))


def test_a_range_must_lie_inside_the_take():
    for start, end in ((-1, 10), (10, 10), (290, 301)):
        with pytest.raises(ArgumentError, match="inside the take"):
            directing.join_window(300, start, end, FPS)


# --- the command line -----------------------------------------------------------------------

@pytest.fixture(scope="module")
def speech_wav(tmp_path_factory):
    """The first 6 s of the project's speech sample (real speech: the rhythm lets the gestures move)."""
    audio, rate = sf.read(REPO / "assets" / "speech_sample.wav", dtype="float32")
    path = tmp_path_factory.mktemp("speech") / "speech.wav"
    sf.write(path, audio[:6 * rate], rate)
    return path


def _angles(a, b):
    return np.degrees(rot.angle_between_quats(rot.expmap_to_quat(a.rotations), rot.expmap_to_quat(b.rotations)))


def test_cli_keys_regenerate_and_energy(speech_wav, tmp_path, capsys):
    poses = tmp_path / "poses.json"
    target = [0.3, 0.0, 0.2, 0.93]
    poses.write_text(json.dumps({"poses": {"60": {"RightArm": target}}}))
    first, second, calm = tmp_path / "a.bvh", tmp_path / "b.bvh", tmp_path / "c.bvh"
    common = ["generate", "--audio", str(speech_wav), "--fps", "30", "--quiet"]
    assert main(common + ["--out", str(first), "--keys", str(poses)]) == 0
    a = read_bvh(first)
    arm = a.skeleton.names.index("RightArm")
    target = np.array(target) / np.linalg.norm(target)
    assert np.degrees(rot.angle_between_quats(rot.expmap_to_quat(a.rotations[60, arm]), target)) < 0.01
    assert main(common + ["--out", str(second), "--keys", str(poses), "--seed", "4",
                          "--regenerate", "90", "119", "--previous", str(first)]) == 0
    b = read_bvh(second)
    change = _angles(a, b).max(axis=1)
    assert change[np.r_[0:82, 128:a.num_frames]].max() < 1e-3   # the file's precision
    assert change[90:120].max() > 1.0
    assert main(common + ["--out", str(calm), "--energy", "0.2"]) == 0
    plain = tmp_path / "plain.bvh"
    assert main(common + ["--out", str(plain), "--energy", "1"]) == 0
    assert main(common + ["--out", str(tmp_path / "none.bvh")]) == 0
    assert (tmp_path / "none.bvh").read_bytes() == plain.read_bytes()   # energy 1: the same bits
    speed = [np.abs(np.diff(read_bvh(p).rotations, axis=0)).mean() for p in (calm, plain)]
    assert speed[0] < 0.6 * speed[1]
    capsys.readouterr()
    for extra, message in ((["--regenerate", "10", "20"], "go together"),
                           (["--previous", str(first)], "go together"),
                           (["--regenerate", "20", "10", "--previous", str(first)], "END must not come before"),
                           (["--regenerate", "10", "20", "--previous", str(first), "--takes", "2"], "one take"),
                           (["--regenerate", "10", "9000", "--previous", str(first)], "previous take has frames"),
                           (["--regenerate", "10", "20", "--previous", str(first), "--fps", "20"], "give --fps 30"),
                           (["--energy", "3"], "between 0 and 2"),
                           (["--energy", str(tmp_path / "missing.csv")], "missing.csv")):
        args = ["generate", "--audio", str(speech_wav), "--out", str(tmp_path / "x.bvh"), "--quiet"]
        args += [] if "--fps" in extra else ["--fps", "30"]
        assert main(args + extra) != 0
        assert message in capsys.readouterr().err
    poses.write_text(json.dumps({"poses": {"60": {"NoSuchJoint": [0, 0, 0, 1]}}}))
    assert main(common + ["--out", str(tmp_path / "x.bvh"), "--keys", str(poses)]) != 0
    assert "no joint 'NoSuchJoint'" in capsys.readouterr().err
