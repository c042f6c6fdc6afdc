"""The classifier two-sample test (core.evaluation.naturalness) and the checks behind the
naturalness report (core.evaluation.body_checks)."""
import numpy as np
import pytest

from core.evaluation import body_checks as B
from core.evaluation import naturalness as N
from core.motion.motion import Motion
from core.motion.zeggs import zeggs_upper9_skeleton


def _upper(seconds: float, fps: float = N.FPS, seed: int = 0) -> Motion:
    """9-joint motion with smooth random arm rotations."""
    from scipy.ndimage import gaussian_filter1d

    frames = int(seconds * fps)
    rng = np.random.default_rng(seed)
    rotations = gaussian_filter1d(rng.normal(scale=2.0, size=(frames, 9, 3)), 3.0, axis=0)
    root = np.tile([0.0, 0.88, 0.0], (frames, 1))
    return Motion(zeggs_upper9_skeleton(), rotations, root, fps)


def test_features_of_windows_and_their_groups():
    features, groups = N.windows_of(_upper(45.0), "take")
    assert features.shape == (22, len(N.feature_names())) and np.isfinite(features).all()
    assert list(groups[:10]) == ["take#0"] * 10 and groups[10] == "take#1" and groups[-1] == "take#2"
    # another rate is resampled to the test's
    faster, _ = N.windows_of(_upper(45.0, fps=60.0), "take")
    assert faster.shape == features.shape


def test_band_shares_find_the_wrists_rhythm():
    t = np.arange(int(N.WINDOW_S * N.FPS)) / N.FPS
    shares = N.band_shares(1.0 + 0.5 * np.sin(2 * np.pi * 4.0 * t))
    assert shares[[low for low, _ in N.BANDS].index(3.0)] > 0.95 and shares.sum() == pytest.approx(1.0)
    slow = N.band_shares(1.0 + 0.5 * np.sin(2 * np.pi * 1.0 * t))
    assert slow.argmax() == 0 and slow[0] > 0.75


def _sets(shift: float, groups: int = 12, per_group: int = 10, features: int = 6, seed: int = 0):
    rng = np.random.default_rng(seed)
    n = groups * per_group

    def side(offset, name):
        x = rng.normal(size=(n, features))
        x[:, 0] += offset
        return N.WindowSet(x, np.repeat([f"{name}{g}" for g in range(groups)], per_group))

    return side(0.0, "a"), side(shift, "b")


@pytest.mark.parametrize("model", N.MODELS)
def test_classifier_auc_separates_only_what_differs(model):
    same_a, same_b = _sets(0.0)
    assert 0.3 < N.classifier_auc(same_a, same_b, model) < 0.7
    apart_a, apart_b = _sets(3.0)
    assert N.classifier_auc(apart_a, apart_b, model) > 0.95


def test_feature_aucs_name_the_feature_that_differs():
    a, b = _sets(3.0)
    aucs = N.feature_aucs(a, b)
    assert aucs[0] > 0.95 and (aucs[1:] < 0.7).all() and (aucs >= 0.5).all()
    # direction-free: a feature lower in b counts as much
    flipped = N.feature_aucs(b, a)
    assert flipped[0] == pytest.approx(aucs[0])


def test_grouped_folds_keep_a_group_together():
    a, b = _sets(0.0, groups=2)
    with pytest.raises(ValueError):
        N.classifier_auc(N.WindowSet(a.features, np.array(["one"] * len(a))), b, "logistic")
    assert 0.0 <= N.classifier_auc(a, b, "logistic") <= 1.0


def test_pop_shares_name_the_joint_that_moved():
    motion = _upper(1.0)
    motion.rotations[:] = 0.0
    arm = motion.skeleton.index("RightArm")
    motion.rotations[5:, arm] = [0.0, 0.0, 0.4]
    shares = B.pop_shares(motion, 5, "Right")
    assert shares[B.CHAIN.index("Arm")] == pytest.approx(1.0) and shares.sum() == pytest.approx(1.0)
    motion.root_positions[6:] += [0.3, 0.0, 0.0]
    assert B.pop_shares(motion, 6, "Right")[B.CHAIN.index("root")] == pytest.approx(1.0)


def test_body_model_variants_keep_the_relaxed_parts():
    from core.motion.measures import measure
    from core.rig.body import BodyModel

    model = BodyModel.load()
    upper = _upper(6.0)
    shipped = measure(model.whole_body(upper, None, seed=3))
    relaxed = measure(B.body_model_variant(model, wrist_following=False, own_motion=False).whole_body(upper, None, seed=3))
    assert np.ptp(relaxed.finger_bend, axis=0).max() < 1e-6 < np.ptp(shipped.finger_bend, axis=0).max()
    head = B.body_model_variant(model, head_motion=False).whole_body(upper, None, seed=3)
    assert np.allclose(np.ptp(head.rotations[:, head.skeleton.index("Head")], axis=0), 0.0)
    # the shipped model is not changed by its variants
    again = measure(model.whole_body(upper, None, seed=3))
    assert np.array_equal(again.finger_bend, shipped.finger_bend)
    assert B.finger_deviation_angles(model, upper, 3).shape == (upper.num_frames, 40)
    assert B.wrist_deviation(model, upper).shape == (upper.num_frames, 2)


@pytest.fixture(scope="module")
def generators():
    from core.models.generator import load_generator

    return {kind: load_generator(kind) for kind in ("diffusion", "flow")}


@pytest.mark.parametrize("kind", ["diffusion", "flow"])
def test_staged_full_variant_is_generate_bit_for_bit(generators, kind):
    from core.pipeline.generate import generate
    from core.rig.guard import guarded

    rng = np.random.default_rng(1)
    audio = (0.1 * rng.standard_normal(16000 * 3)).astype(np.float32)
    generator = generators[kind]
    takes = B.staged_takes(generator, audio, 5)
    plain = generate(generator, audio, seed=5)[0]
    assert np.array_equal(takes[B.FULL].rotations, plain.rotations)
    assert np.array_equal(takes[B.FULL].root_positions, plain.root_positions)
    alone = takes["the model alone (no gain, smoothing, rhythm, guards)"]
    unshaped = generate(generator, audio, seed=5, smoothing_frames=0, pause_calm=0, emphasis=0)[0]
    if not B.has_gain(generator):
        assert np.array_equal(guarded(alone).rotations, unshaped.rotations)
    span = B.channel_range(generator, [plain])
    assert not B.outside_real(generator, plain, span).any()


@pytest.mark.slow
def test_the_naturalness_section_on_real_capture_alone(tmp_path):
    from conftest import shared_path

    from core.commands.cli import main

    data = shared_path()
    out = tmp_path / "reports" / "NATURALNESS.md"
    out.parent.mkdir()
    out.write_text("kept above\n")
    assert main(["evaluate", "--sections", "naturalness", "--generators", "--data", str(data),
                 "--out", str(tmp_path / "reports" / "EVALUATION.md")]) == 0
    text = out.read_text()
    assert text.startswith("kept above") and "<!-- naturalness:end -->" in text
    for heading in ("## Joint limits", "## The measures on real capture", "## Classifier two-sample test"):
        assert heading in text
    assert "| real against real: session 001_Neutral_0 against 003_Neutral_2" in text
    assert (tmp_path / "reports" / "naturalness" / "elbow_and_wrist_speed.png").is_file()
    assert not (tmp_path / "reports" / "EVALUATION.md").exists()
