"""Each metric on constructed cases whose answer is known."""
import re

import numpy as np
import pytest

from core.evaluation import metrics as M

FPS = 20.0


def test_frechet_self_is_zero_and_grows_with_shift():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(400, 8))
    assert M.frechet_distance(a, a) == pytest.approx(0.0, abs=1e-6)
    previous = 0.0
    for shift in (0.1, 0.5, 1.0, 2.0):
        value = M.frechet_distance(a, a + shift)
        # equal covariances: the distance is exactly ||shift||^2 = D * shift^2
        assert value == pytest.approx(8 * shift**2, rel=1e-5)
        assert value > previous
        previous = value


def test_frechet_matches_closed_form_for_one_dimension():
    # N(m1, s1^2) vs N(m2, s2^2): (m1 - m2)^2 + (s1 - s2)^2
    value = M.frechet_distance_from_stats([1.0], [[4.0]], [-2.0], [[9.0]])
    assert value == pytest.approx(9.0 + 1.0)


def test_frechet_scaled_covariance():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(5000, 3))
    # same mean, std doubled: trace term D * (1 - 2)^2 = 3 (up to sampling error)
    assert M.frechet_distance(a, 2 * a) == pytest.approx(3.0 * np.var(a, axis=0, ddof=1).mean(), rel=0.05)


def test_frechet_is_finite_for_singular_covariances():
    rng = np.random.default_rng(2)
    base = rng.normal(size=(50, 3))
    a = np.concatenate([base, base, np.zeros((50, 4))], axis=1)  # rank 3 in 10 dims
    b = a + 0.3
    value = M.frechet_distance(a, b)
    assert np.isfinite(value)
    assert value == pytest.approx(10 * 0.09, rel=1e-3)
    with pytest.raises(ValueError):
        M.frechet_distance(a[:1], b)


def _line_motion(x):
    """One joint moving along x with the given positions (T,), a second joint still."""
    positions = np.zeros((len(x), 2, 3))
    positions[:, 0, 0] = x
    positions[:, 1, 1] = 1.0
    return positions


def test_jerk_and_acceleration_of_constant_velocity_are_zero():
    t = np.arange(100) / FPS
    positions = _line_motion(0.7 * t)
    assert M.jerk(positions, FPS) == pytest.approx(0.0, abs=1e-9)
    assert M.acceleration(positions, FPS) == pytest.approx(0.0, abs=1e-9)
    speed = M.joint_speed(positions, FPS)
    np.testing.assert_allclose(speed[:, 0], 0.7)
    np.testing.assert_allclose(speed[:, 1], 0.0)


def test_constant_acceleration_has_known_acceleration_and_zero_jerk():
    t = np.arange(100) / FPS
    positions = _line_motion(0.5 * 3.0 * t**2)
    # joint 0 accelerates at 3 m/s^2, joint 1 is still: mean over joints 1.5
    assert M.acceleration(positions, FPS) == pytest.approx(1.5, rel=1e-6)
    assert M.jerk(positions, FPS) == pytest.approx(0.0, abs=1e-6)
    # cubic: constant jerk 6 m/s^3 on joint 0
    cubic = _line_motion(t**3)
    assert M.jerk(cubic, FPS) == pytest.approx(3.0, rel=1e-6)


def _motion_with_beats_at(onsets, duration, fps=FPS):
    """Speed = distance in time to the nearest onset (+ a floor): minima exactly at onsets."""
    t = (np.arange(int(duration * fps)) + 0.5) / fps
    speed = np.min(np.abs(t[:, None] - np.asarray(onsets)[None, :]), axis=1) + 0.05
    x = np.concatenate([[0.0], np.cumsum(speed) / fps])
    return _line_motion(x)


def test_motion_beats_found_at_speed_minima():
    onsets = np.array([0.8, 1.6, 2.9, 3.5, 4.6, 6.0, 7.1, 8.4])
    beats = M.motion_beats(_motion_with_beats_at(onsets, 9.0), FPS)
    assert len(beats) == len(onsets)
    np.testing.assert_allclose(beats, onsets, atol=0.5 / FPS + 1e-9)


def test_beat_alignment_of_motion_built_on_onsets_is_one():
    onsets = np.array([0.8, 1.6, 2.9, 3.5, 4.6, 6.0, 7.1, 8.4])
    motion = _motion_with_beats_at(onsets, 9.0)
    score = M.beat_alignment(onsets, M.motion_beats(motion, FPS), sigma_s=0.1)
    assert score > 0.95
    # the same motion against onsets moved by 0.3 s scores much lower
    assert M.beat_alignment(onsets + 0.3, M.motion_beats(motion, FPS), sigma_s=0.1) < 0.2


def test_beat_alignment_known_values_and_edge_cases():
    assert M.beat_alignment([1.0, 2.0], [1.0, 2.0], sigma_s=0.1) == pytest.approx(1.0)
    assert M.beat_alignment([1.0], [1.1], sigma_s=0.1) == pytest.approx(np.exp(-0.5))
    assert M.beat_alignment([1.0, 2.0], [], sigma_s=0.1) == 0.0
    assert np.isnan(M.beat_alignment([], [1.0]))
    # a frozen pose has no beats, hence scores 0
    still = np.zeros((100, 3, 3))
    assert len(M.motion_beats(still, FPS)) == 0


def _bursts(times, duration, sr=16000, length=0.12, seed=0):
    rng = np.random.default_rng(seed)
    audio = 1e-4 * rng.normal(size=int(duration * sr))
    n = int(length * sr)
    envelope = np.exp(-np.arange(n) / (0.03 * sr))
    for k, t in enumerate(times):
        start = int(t * sr)
        tone = np.sin(2 * np.pi * (200 + 50 * k) * np.arange(n) / sr) + 0.3 * rng.normal(size=n)
        audio[start:start + n] += 0.5 * envelope * tone
    return audio.astype(np.float32)


def test_speech_onsets_on_synthetic_bursts():
    times = np.array([0.5, 1.3, 1.9, 3.0, 3.4, 4.4])
    found = M.speech_onsets(_bursts(times, 5.0))
    assert len(found) == len(times)
    np.testing.assert_allclose(found, times, atol=0.02)
    silence = np.zeros(16000 * 2, dtype=np.float32)
    assert len(M.speech_onsets(silence)) == 0


def test_onsets_and_motion_built_on_them_align_end_to_end():
    times = np.array([0.5, 1.3, 1.9, 3.0, 3.4, 4.4])
    onsets = M.speech_onsets(_bursts(times, 5.0))
    motion = _motion_with_beats_at(times, 5.0)
    assert M.beat_alignment(onsets, M.motion_beats(motion, FPS), sigma_s=0.1) > 0.9


def test_diversity_and_multimodality():
    same = np.ones((20, 4))
    assert M.diversity(same) == pytest.approx(0.0)
    two = np.array([[0.0, 0.0], [1.0, 2.0]])
    assert M.diversity(two) == pytest.approx(3.0)
    rng = np.random.default_rng(0)
    f = rng.normal(size=(30, 5))
    assert M.multimodality([f, f, f]) == pytest.approx(0.0)
    assert M.multimodality([f, f + 0.2]) == pytest.approx(1.0)
    assert np.isnan(M.multimodality([f]))


def test_hellinger_and_speed_histogram():
    p = np.array([0.5, 0.5, 0.0])
    assert M.hellinger_distance(p, p) == pytest.approx(0.0, abs=1e-7)
    assert M.hellinger_distance(p, np.array([0.0, 0.0, 1.0])) == pytest.approx(1.0)
    t = np.arange(50) / FPS
    slow, fast = _line_motion(0.2 * t), _line_motion(1.2 * t)
    h_slow = M.speed_histogram([slow], FPS)
    assert h_slow.sum() == pytest.approx(1.0)
    assert M.hellinger_distance(h_slow, M.speed_histogram([slow], FPS)) == pytest.approx(0.0, abs=1e-7)
    assert M.hellinger_distance(h_slow, M.speed_histogram([fast], FPS)) > 0.5


def test_l1_div():
    assert M.l1_div(np.ones((10, 2, 3))) == 0.0
    positions = np.zeros((2, 1, 3))
    positions[1, 0, 0] = 2.0  # x = 0, 2 around a mean of 1: |d| = 1 on one coordinate of three
    assert M.l1_div(positions) == pytest.approx(1.0 / 3.0)


# --- FGD autoencoder ---------------------------------------------------------------------------

def _waving(T, freq, amp=0.2, phase=0.0, seed=0):
    """Three joints: a still root, two 'hands' oscillating (x/y) at freq Hz."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / FPS
    p = np.zeros((T, 3, 3))
    p[:, 0, 1] = 1.0
    for j in (1, 2):
        p[:, j, 0] = (-1) ** j * 0.3 + amp * np.sin(2 * np.pi * freq * t + phase + j)
        p[:, j, 1] = 1.2 + amp * np.cos(2 * np.pi * freq * t + phase)
    return p + 0.005 * rng.normal(size=p.shape)


def test_make_windows_shapes_and_translation_invariance():
    from core.evaluation.fgd import make_windows

    p = _waving(100, 1.0)
    w = make_windows([p], 30)
    assert w.shape == (len(range(0, 100 - 30 + 1, 15)), 30, 9)
    moved = p.copy()
    moved[:, :, 0] += 5.0
    moved[:, :, 2] -= 2.0
    np.testing.assert_allclose(make_windows([moved], 30), w, atol=1e-5)
    assert make_windows([p[:10]], 30).shape[0] == 0


def test_fgd_autoencoder_trains_saves_and_evaluates_deterministically(tmp_path):
    import torch

    from core.checkpoint import save_checkpoint
    from core.evaluation.fgd import FGDExtractor, make_windows, raw_pose_fgd, train_autoencoder

    torch.set_num_threads(1)
    train = [_waving(400, f, phase=k, seed=k) for k, f in enumerate((0.5, 0.8, 1.1, 1.4))]
    windows = make_windows(train, 30, stride=5)
    model, config, history = train_autoencoder(windows, 30, steps=80, batch=32, log_every=40,
                                                val_windows=windows[:20])
    assert history[-1]["train_loss"] < history[0]["train_loss"]
    path = tmp_path / "ae_w30.safetensors"
    save_checkpoint(path, model.state_dict(), config.to_dict())
    extractor = FGDExtractor.load(path)
    assert not extractor.model.training
    feats = extractor.features(train)
    assert feats.shape[1] == 32
    # eval mode: a window's features do not depend on the rest of the batch
    one = extractor.features_of_windows(windows[:1])
    np.testing.assert_allclose(one[0], extractor.features_of_windows(windows[:64])[0], rtol=1e-4, atol=1e-5)
    # FGD of a set against itself is 0; a different motion (faster, larger) is far away
    assert extractor.fgd(train, train) == pytest.approx(0.0, abs=1e-4)
    other = [_waving(400, 3.0, amp=0.4, seed=10 + k) for k in range(4)]
    same_kind = [_waving(400, f, phase=k + 0.5, seed=20 + k) for k, f in enumerate((0.5, 0.8, 1.1, 1.4))]
    assert extractor.fgd(train, other) > extractor.fgd(train, same_kind)
    assert raw_pose_fgd(train, train) == pytest.approx(0.0, abs=1e-6)
    assert raw_pose_fgd(train, other) > raw_pose_fgd(train, same_kind)


def test_windows_ignore_heading_when_facing_joints_given():
    from core.evaluation.fgd import make_windows

    p = _waving(90, 1.0)  # joint 1 at -x (right), joint 2 at +x (left)
    theta = np.radians(35.0)
    c, s = np.cos(theta), np.sin(theta)
    turned = p.copy()
    turned[..., 0] = c * p[..., 0] + s * p[..., 2]
    turned[..., 2] = -s * p[..., 0] + c * p[..., 2]
    base = make_windows([p], 30, facing_joints=(1, 2))
    np.testing.assert_allclose(make_windows([turned], 30, facing_joints=(1, 2)), base, atol=1e-5)
    assert np.abs(make_windows([turned], 30) - make_windows([p], 30)).max() > 0.05


# --- the report's scorer on constructed segments --------------------------------------------

def test_scorer_on_constructed_segments():
    import torch

    from core.evaluation.fgd import FGDConfig, FGDExtractor, MotionAutoencoder
    from core.evaluation.scoring import Scorer, Segment, shifted_onsets

    torch.manual_seed(0)
    extractor = FGDExtractor(MotionAutoencoder(6, 30), FGDConfig(window=30, channels=6, mean=[0.0] * 6,
                                                                 std=[1.0] * 6))
    onsets = [np.array([0.8, 1.6, 2.9, 3.5, 4.6, 6.0, 7.1, 8.4]), np.array([1.1, 2.0, 3.3, 5.2, 6.6, 8.0])]
    segments = [Segment(f"s{k}", np.zeros(16000 * 9, np.float32), _motion_with_beats_at(o, 9.0)[:180], None, o, FPS)
                for k, o in enumerate(onsets)]
    train = [_motion_with_beats_at(o + 0.2, 9.0) for o in onsets]
    scorer = Scorer({30: extractor}, train, segments)
    real = scorer.score_one([s.positions for s in segments])
    assert real["jerk"] == pytest.approx(1.0) and real["acc"] == pytest.approx(1.0)
    assert real["hellinger"] == pytest.approx(0.0, abs=1e-7)
    assert real["ba0.1"] > 0.95
    mismatched = scorer.score_one([s.positions for s in segments], [shifted_onsets(s, 0.5) for s in segments])
    assert mismatched["ba0.1"] < 0.5
    assert mismatched["fgd30"] == pytest.approx(real["fgd30"])
    still = [np.repeat(s.positions[:1], len(s.positions), axis=0) for s in segments]
    frozen = scorer.score_one(still)
    assert frozen["ba0.1"] == 0.0 and frozen["jerk"] == 0.0 and frozen["beats_per_s"] == 0.0
    assert frozen["fgd30"] > real["fgd30"]
    result = scorer.score("frozen twice", [still, still])
    assert result.mm == pytest.approx(0.0) and result.metrics["jerk"] == (0.0, 0.0)


# --- the two commands on the shared data -------------------------------------------------------

def test_train_fgd_command_writes_a_loadable_extractor(tmp_path):
    from conftest import shared_path

    from core.commands.cli import main
    from core.evaluation.fgd import FGDExtractor

    data = shared_path()
    out = tmp_path / "fgd"
    assert main(["train-fgd", "--data", str(data), "--out", str(out), "--windows", "30", "--steps", "20"]) == 0
    extractor = FGDExtractor.load(out / "ae_w30.safetensors")
    assert extractor.config.window == 30 and extractor.config.facing_joints == [3, 6]
    assert (out / "train_log.csv").read_text().startswith("window,step")
    assert "python -m core train-fgd" in (out / "TRAINING.md").read_text()


def test_evaluate_command_writes_the_report_with_baselines(tmp_path):
    from conftest import shared_path

    from core.commands.cli import main
    from core.evaluation.fgd import checkpoint_path

    data = shared_path()
    if not checkpoint_path(60).is_file():
        pytest.skip("no shipped FGD autoencoder")
    report = tmp_path / "reports" / "EVALUATION.md"
    assert main(["evaluate", "--data", str(data), "--out", str(report), "--plots", str(tmp_path / "plots"),
                 "--generators", "--seconds", "10"]) == 0
    text = report.read_text()
    links = re.findall(r"!\[[^]]*\]\(([^)]+)\)", text)
    assert links and all(link.startswith("../plots/") and (report.parent / link).is_file() for link in links), links
    for row in ("Real validation motion", "Real motion, mismatched speech", "Mean pose (static)", "Noise"):
        assert f"| {row}" in text
    header = next(line for line in text.splitlines() if line.startswith("| System | n |"))
    real = next(line for line in text.splitlines() if line.startswith("| Real validation motion |"))
    cells = dict(zip([c.strip() for c in header.split("|")], [c.strip() for c in real.split("|")]))
    assert cells["Jerk / real"] == "1.000"  # real motion relative to itself
    assert cells["FGD vs val ↓"] == "0.000"
    assert "WavLM" in text
