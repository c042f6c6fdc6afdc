"""Datasets: shared data pairing and split, user folder layouts, windows, pose encoding, `core info`."""
import json

import numpy as np
import pytest
import soundfile as sf

from conftest import shared_path
from core.speech.audio import load_audio, n_frames
from core.motion.bvh import write_bvh
from core.commands.cli import main as cli_main
from core.training.dataset import group_name, load_dataset, nine_joint_motion, windows
from core.errors import DatasetError
from core.models.representation import PoseEncoding
from core.motion.zeggs import UPPER9_NAMES, read_zeggs_bvh


@pytest.fixture(scope="module")
def shared_dataset(tmp_path_factory):
    root = shared_path()
    return load_dataset(root, cache=tmp_path_factory.mktemp("cache"))


def test_group_names():
    assert group_name("001_Neutral_0_mirror_x_1_0") == group_name("001_Neutral_0_x_1_0") == "001_Neutral_0"


def test_every_shared_pair_has_equal_feature_and_motion_frames(shared_dataset):
    clips = shared_dataset.train + shared_dataset.val
    k = shared_dataset.features.subframes
    assert {c.name.split("[")[0] for c in clips} == {
        "001_Neutral_0_x_1_0", "001_Neutral_0_mirror_x_1_0", "003_Neutral_2_x_1_0",
        "003_Neutral_2_mirror_x_1_0", "067_Speech_2_x_1_0", "067_Speech_2_x_1_0_mirror_aug"}
    for clip in clips:
        assert clip.features.shape[0] == clip.num_frames * k, clip.name
        assert clip.motion.fps == 20 and clip.motion.skeleton.names == UPPER9_NAMES
    # whole takes: train + val of a take together are exactly n_frames of its audio
    for name in {c.name.split("[")[0] for c in clips}:
        parts = [c for c in clips if c.name.split("[")[0] == name]
        audio = load_audio(parts[0].audio_path)
        assert sum(c.num_frames for c in parts) == n_frames(len(audio), 20), name
    val = shared_dataset.val[0]
    piece = val.load_audio()
    assert n_frames(len(piece), 20) == val.num_frames
    start = val.start_frame * 800
    np.testing.assert_array_equal(piece[:1000], load_audio(val.audio_path)[start:start + 1000])


def test_split_has_no_leakage(shared_dataset):
    for group in {c.group for c in shared_dataset.val}:
        train_end = max(c.start_frame + c.num_frames for c in shared_dataset.train if c.group == group)
        val_start = min(c.start_frame for c in shared_dataset.val if c.group == group)
        assert train_end <= val_start, group  # a take and its mirror are cut at the same time
    seconds = sum(c.num_frames for c in shared_dataset.val) / 20
    total = seconds + sum(c.num_frames for c in shared_dataset.train) / 20
    assert 0.15 < seconds / total < 0.25


def test_take_split_keeps_groups_apart(tmp_path):
    dataset = load_dataset(shared_path(), split="take", cache=tmp_path)
    train_groups = {c.group for c in dataset.train}
    val_groups = {c.group for c in dataset.val}
    assert val_groups == {"067_Speech_2"} and not (train_groups & val_groups)
    assert {c.mirrored for c in dataset.val} == {True, False}


def test_excluded_takes_leave_with_their_mirrors(tmp_path):
    dataset = load_dataset(shared_path(), cache=tmp_path, exclude_groups=["067_Speech_2"])
    assert {c.group for c in dataset.train + dataset.val} == {"001_Neutral_0", "003_Neutral_2"}
    with pytest.raises(DatasetError, match="no take named 999_Nothing.*001_Neutral_0"):
        load_dataset(shared_path(), cache=tmp_path, exclude_groups=["999_Nothing"])


def test_windows_and_encoding_round_trip(shared_dataset):
    encoding = shared_dataset.fit_encoding()
    batch = windows(shared_dataset.train, length=60, stride=30, encoding=encoding)
    k = shared_dataset.features.subframes
    n = batch["pose"].shape[0]
    assert batch["pose"].shape == (n, 60, encoding.dim) and batch["speech"].shape[:2] == (n, 60 * k)
    assert batch["pose"].dtype == np.float32
    # a window is exactly the encoded clip slice and its feature rows
    clip_index, start = batch["clip"][5], batch["start"][5]
    clip = shared_dataset.train[clip_index]
    np.testing.assert_array_equal(batch["pose"][5], encoding.encode(clip.motion)[start:start + 60])
    np.testing.assert_array_equal(batch["speech"][5], clip.features[start * k:(start + 60) * k])
    # normalised training data: about zero mean, unit std on kept channels
    flat = np.concatenate([encoding.encode(c.motion) for c in shared_dataset.train])
    assert np.abs(flat.mean(0)).max() < 1e-3 and np.abs(flat.std(0) - 1).max() < 1e-3
    # serialised through JSON (checkpoint config) and decoded back to the same rotations
    restored = PoseEncoding.from_dict(json.loads(json.dumps(encoding.to_dict())))
    decoded = restored.decode(encoding.encode(clip.motion))
    np.testing.assert_allclose(decoded.rotations, clip.motion.rotations, atol=1e-5)
    np.testing.assert_allclose(decoded.root_positions[:, 1], clip.motion.root_positions[:, 1], atol=1e-6)
    drift = (decoded.root_positions - decoded.root_positions[0]) - (clip.motion.root_positions -
                                                                    clip.motion.root_positions[0])
    assert np.abs(drift[:, [0, 2]]).max() < 1e-4
    with pytest.raises(DatasetError, match="no training window"):
        windows(shared_dataset.val, length=10**6, stride=1, encoding=encoding)


def test_encoding_keeps_rotations_away_from_the_exp_map_singularity(shared_dataset):
    # hanging arms are ~2.6 rad from the ZEGGS rest frames; relative to the reference pose they
    # must stay well inside the ball of radius pi, where the exp-map is smooth
    encoding = shared_dataset.fit_encoding()
    absolute = np.concatenate([np.linalg.norm(c.motion.rotations, axis=-1) for c in shared_dataset.train])
    relative = np.concatenate([np.linalg.norm(encoding.to_raw(c.motion)[:, 3:].reshape(c.num_frames, -1, 3), axis=-1)
                               for c in shared_dataset.train])
    assert absolute.max() > 2.5
    assert relative.max() < 2.5 and relative.mean() < 0.6


def test_near_constant_channels_are_dropped_and_decode_to_their_mean(shared_dataset):
    clip = shared_dataset.train[0]
    motion = clip.motion.copy()
    motion.rotations[:, 2] = [0.1, 0.2, 0.3]  # make one joint constant
    encoding = PoseEncoding(motion.skeleton, 20.0).fit([motion])
    assert encoding.dim == encoding.full_dim - 3
    decoded = encoding.decode(encoding.encode(motion))
    np.testing.assert_allclose(decoded.rotations[:, 2], np.tile([0.1, 0.2, 0.3], (motion.num_frames, 1)))


def write_pair(folder_bvh, folder_wav, stem, seconds=4.0, start=0, names_prefix=""):
    full = read_zeggs_bvh(shared_path("zeggs", "067_Speech_2_x_1_0.bvh"))
    frames = int(seconds * full.fps)
    motion = full.slice(start, start + frames)
    if names_prefix:
        motion.skeleton = motion.skeleton.copy()
        motion.skeleton.names = [names_prefix + n for n in motion.skeleton.names]
    folder_bvh.mkdir(parents=True, exist_ok=True)
    folder_wav.mkdir(parents=True, exist_ok=True)
    write_bvh(folder_bvh / f"{stem}.bvh", motion)
    rng = np.random.default_rng(len(stem))
    sf.write(folder_wav / f"{stem}.wav", 0.1 * rng.normal(size=int(seconds * 16000)).astype(np.float32), 16000)


@pytest.mark.parametrize("layout", ["zeggs", "trinity", "beat"])
def test_user_folder_layouts(tmp_path, layout):
    root = tmp_path / layout
    if layout == "zeggs":
        write_pair(root, root, "001_Neutral_0_x_1_0", start=0)
        write_pair(root, root, "002_Neutral_1_x_1_0", start=200)
    elif layout == "trinity":
        write_pair(root / "Motion", root / "Audio", "Recording_001", start=0)
        write_pair(root / "Motion", root / "Audio", "Recording_002", start=300, names_prefix="ns:")
    else:
        write_pair(root / "2", root / "2", "2_scott_0_1_1", start=0)
        write_pair(root / "2", root / "2", "2_scott_0_2_2", start=100)
    dataset = load_dataset(root, val_fraction=0.25, cache=tmp_path / "cache")
    clips = dataset.train + dataset.val
    assert len(dataset.train) == 2 and len(dataset.val) == 2
    assert dataset.skeleton.names == UPPER9_NAMES
    for clip in clips:
        assert clip.features.shape[0] == clip.num_frames * dataset.features.subframes
    assert sum(c.num_frames for c in clips) == 2 * n_frames(4 * 16000, 20)
    encoding = dataset.fit_encoding()
    assert windows(dataset.train, 20, 10, encoding)["pose"].shape[1:] == (20, encoding.dim)


def test_bad_user_data_gives_named_errors(tmp_path):
    with pytest.raises(DatasetError, match="not found"):
        load_dataset(tmp_path / "absent")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DatasetError, match="no BVH files"):
        load_dataset(empty)
    lonely = tmp_path / "lonely"
    write_pair(lonely, lonely, "take")
    (lonely / "take.wav").unlink()
    with pytest.raises(DatasetError, match="take.bvh"):
        load_dataset(lonely)
    mismatch = tmp_path / "mismatch"
    write_pair(mismatch, mismatch, "take")
    sf.write(mismatch / "take.wav", np.zeros(16000, np.float32), 16000)
    with pytest.raises(DatasetError, match="same length"):
        load_dataset(mismatch, cache=tmp_path / "cache")
    mixamo = tmp_path / "mixamo"
    mixamo.mkdir()
    (mixamo / "walk.bvh").write_bytes(shared_path("retarget", "Joe", "Walk-In-Circle.bvh").read_bytes())
    sf.write(mixamo / "walk.wav", np.zeros(int(12.55 * 16000), np.float32), 16000)
    with pytest.raises(DatasetError, match="Spine3"):
        load_dataset(mixamo, cache=tmp_path / "cache")
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "x.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    sf.write(broken / "x.wav", np.zeros(16000, np.float32), 16000)
    with pytest.raises(DatasetError, match="x.bvh"):
        load_dataset(broken)
    bad_audio = tmp_path / "bad_audio"
    write_pair(bad_audio, bad_audio, "take")
    (bad_audio / "take.wav").write_bytes(b"not audio at all")
    with pytest.raises(DatasetError, match="take.wav"):
        load_dataset(bad_audio, cache=tmp_path / "cache")
    bad_array = tmp_path / "shared_like" / "zeggs_upper9"
    bad_array.mkdir(parents=True)
    np.save(bad_array / "001.npy", np.zeros((5, 3)))
    sf.write(bad_array / "001.wav", np.zeros(16000, np.float32), 16000)
    with pytest.raises(DatasetError, match="001.npy"):
        load_dataset(bad_array.parent)


def test_info_command(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("GESTURE_ADDON_CACHE", str(tmp_path / "cache"))  # keep the user's cache clean
    assert cli_main(["info", str(shared_path("zeggs", "067_Speech_2_x_1_0.bvh"))]) == 0
    out = capsys.readouterr().out
    assert "75" in out and "2065" in out and "30 fps" in out and "68.833 s" in out and "cm" in out
    assert cli_main(["info", str(shared_path("zeggs_upper9", "003_Neutral_2_x_1_0.npy"))]) == 0
    assert "7799" in capsys.readouterr().out
    assert cli_main(["info", "--joints", str(shared_path("retarget", "Xia", "normal.bvh"))]) == 0
    out = capsys.readouterr().out
    assert "31" in out and "120 fps" in out and "normalised" in out and "LHipJoint" in out and "parent" in out
    assert cli_main(["info", str(shared_path("retarget", "Joe", "traj-example.bvh"))]) == 2
    assert "not a capture rate" in capsys.readouterr().err
    assert cli_main(["info", "--fps", "30", str(shared_path("retarget", "Joe", "traj-example.bvh"))]) == 0
    bad = tmp_path / "bad.bvh"
    bad.write_text("nonsense")
    assert cli_main(["info", str(bad)]) == 2
    assert "not a BVH" in capsys.readouterr().err
    assert cli_main(["info", str(tmp_path / "missing.bvh")]) == 2
    folder = tmp_path / "pairs"
    write_pair(folder, folder, "take")
    assert cli_main(["info", str(folder)]) == 0
    assert "train" in capsys.readouterr().out


def test_nine_joint_motion_from_each_format():
    from core.motion.skeleton import fk

    bvh = nine_joint_motion(shared_path("zeggs", "067_Speech_2_x_1_0.bvh"), fps=20)
    assert bvh.skeleton.names == UPPER9_NAMES and bvh.fps == 20 and bvh.num_frames == 1377
    # the 067 correction is applied: the elbow-wrist link is the upper9 table's (0, 22.86 cm, 0)
    positions, globals_ = fk(bvh)
    from core.motion import rotations as rot
    local = rot.quat_apply(rot.quat_inv(globals_[:, 4]), positions[:, 5] - positions[:, 4])
    np.testing.assert_allclose(local, np.tile([0, 0.228576, 0], (len(local), 1)), atol=1e-5)
    npy = nine_joint_motion(shared_path("zeggs_upper9", "003_Neutral_2_x_1_0.npy"))
    assert npy.fps == 60 and npy.num_frames == 7799
    from core.errors import MotionFileError
    with pytest.raises(MotionFileError, match="Spine3"):
        nine_joint_motion(shared_path("retarget", "Xia", "normal.bvh"))


def test_shortened_pauses_cut_only_pauses_and_join_without_a_pop(tmp_path):
    pytest.importorskip("silero_vad", reason="needs silero-vad==6.2.3 (requirements/common.txt)")
    from core.speech.features import FeatureConfig
    from core.training.dataset import pause_shortened_clips

    config = FeatureConfig(vad=True, prosody=True, utterance_normalise=True)
    dataset = load_dataset(shared_path(), fps=20, features=config, cache=tmp_path)
    clip = next(c for c in dataset.train if c.name.startswith("001_Neutral_0_x"))
    (short,) = pause_shortened_clips([clip], config, keep=0.2)
    k = config.subframes

    def speech_frames(c):
        return (c.features[:, config.base_dim] > 0.5).reshape(-1, k).any(axis=1)

    before, after = speech_frames(clip), speech_frames(short)
    assert short.features.shape[0] == short.num_frames * k
    assert short.num_frames < 0.8 * clip.num_frames
    assert abs(after.sum() - before.sum()) < 0.05 * before.sum()   # the speech is all still there
    edges = np.diff(np.concatenate([[1], after.astype(int), [1]]))
    pauses = np.nonzero(edges == 1)[0] - np.nonzero(edges == -1)[0]
    assert pauses.max() <= 0.2 * 20 + 4   # the VAD of the joined speech: every pause cut short
    assert after.mean() > 0.9 > before.mean()

    def largest_step(c):
        hands = c.motion.global_positions()[:, [5, 8]]
        return np.linalg.norm(np.diff(hands, axis=0), axis=-1).max()

    assert largest_step(short) <= largest_step(clip) * 1.05   # the seams add no pop


def test_shortened_pauses_need_the_voice_activity_feature(tmp_path, capsys):
    code = cli_main(["train", "--data", str(shared_path()), "--out", str(tmp_path / "out"),
                     "--generator", "diffusion", "--shorten-pauses", "0.2"])
    assert code != 0 and "--vad" in capsys.readouterr().err
