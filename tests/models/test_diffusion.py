"""DiffMotion-v2: blocks, schedule closed forms, training step, samplers, windows, determinism."""
import pytest
import torch
import torch.nn.functional as F

from core.models.diffusion import (
    AdaLNCausalBlock,
    CausalSelfAttention,
    DiffMotionV2,
    DiffusionConfig,
    FinalLayer,
    WindowedDenoiser,
    bfloat16_copy,
    blend_weights,
    sample,
    window_starts,
)
from core.models.samplers import NoiseSchedule, sampler_timesteps
from core.errors import GestureError
from core.pipeline.generate import generate
from core.pipeline.shaping import smooth


def tiny_config(**overrides):
    values = dict(pose_dim=6, speech_dim=5, subframes=2, hidden=32, blocks=2, heads=4, window=24)
    values.update(overrides)
    return DiffusionConfig(**values)


def randomised(model, seed=0):
    """Fresh models predict zero noise (adaLN-Zero); give every weight a value so outputs vary."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(0.2 * torch.randn(p.shape, generator=generator))
    return model.eval()


def test_model_output_shape_matches_the_pose_input():
    cfg = tiny_config()
    model = randomised(DiffMotionV2(cfg))
    x = torch.randn(3, 24, cfg.pose_dim)
    speech = torch.randn(3, 24 * cfg.subframes, cfg.speech_dim)
    out = model(x, speech, torch.tensor([0, 10, 499]))
    assert out.shape == x.shape and torch.isfinite(out).all()


def test_attention_output_does_not_depend_on_future_frames():
    torch.manual_seed(0)
    attention = CausalSelfAttention(16, 4).eval()
    x = torch.randn(1, 10, 16)
    changed = x.clone()
    changed[:, 6:] += torch.randn(1, 4, 16)
    a, b = attention(x), attention(changed)
    assert torch.allclose(a[:, :6], b[:, :6], atol=1e-6)
    assert not torch.allclose(a[:, 6:], b[:, 6:], atol=1e-3)
    full = CausalSelfAttention(16, 4, causal=False).eval()
    full.load_state_dict(attention.state_dict())
    assert not torch.allclose(full(x)[:, :6], full(changed)[:, :6], atol=1e-3)   # attention "full" sees ahead
    with pytest.raises(ValueError, match="attention"):
        tiny_config(attention="sideways")


def test_speech_blur_removes_the_syllable_rate_and_keeps_slow_changes():
    """speech_blur: the normalised features are low-passed over time before the network sees
    them (not learned, not saved): a syllable-rate wobble goes, a slow rise stays."""
    cfg = tiny_config(window=80, speech_blur=1.5)
    encoder = DiffMotionV2(cfg).condition_encoder
    assert "blur" not in encoder.state_dict()
    rows = torch.arange(80 * cfg.subframes, dtype=torch.float32) / (20.0 * cfg.subframes)   # seconds at 20 fps
    slow = 0.5 * rows[None, :, None].expand(1, -1, cfg.speech_dim)
    fast = slow + torch.sin(2 * torch.pi * 5.0 * rows)[None, :, None]   # 5 Hz
    captured = {}
    encoder.speech_embedding.register_forward_pre_hook(lambda module, args: captured.update(x=args[0]))
    encoder.speech(fast)
    seen = captured["x"].transpose(1, 2)
    assert (seen - slow)[:, 20:-20].abs().max() < 0.15   # 1 before the blur
    assert tiny_config().speech_blur == 0.0 and DiffMotionV2(tiny_config()).condition_encoder.blur is None


def test_adaln_blocks_start_as_identity_and_the_final_layer_as_zero():
    torch.manual_seed(0)
    block = AdaLNCausalBlock(16, 4, 4.0)
    x, c = torch.randn(2, 7, 16), torch.randn(2, 7, 16)
    assert torch.equal(block(x, c), x)
    assert torch.equal(FinalLayer(16, 6)(x, c), torch.zeros(2, 7, 6))


def test_noise_schedule_closed_forms():
    schedule = NoiseSchedule(500, 1e-4, 0.05)
    betas = torch.linspace(1e-4, 0.05, 500, dtype=torch.float64)
    assert torch.allclose(schedule.betas, betas)
    assert torch.allclose(schedule.alpha_bars, torch.cumprod(1 - betas, 0))
    assert schedule.alpha_bars[-1] < 1e-5                  # x^N is (almost) pure noise
    # beta-tilde_1 = 0: the last ancestral step adds no noise; beta-tilde_n <= beta_n
    assert schedule.posterior_variances[0] == 0
    assert (schedule.posterior_variances <= schedule.betas + 1e-12).all()
    n = 200
    ab = schedule.alpha_bars
    expected = (1 - ab[n - 1]) / (1 - ab[n]) * betas[n]
    assert torch.isclose(schedule.posterior_variances[n], expected)
    # q(x^n | x^0) = N(sqrt(ab) x0, (1 - ab) I), checked on samples
    x0 = torch.full((200_000,), 2.0, dtype=torch.float64)
    index = torch.full((200_000,), n)
    xn = schedule.q_sample(x0, index, torch.randn(200_000, dtype=torch.float64, generator=torch.Generator().manual_seed(0)))
    assert abs(xn.mean() - 2 * ab[n].sqrt()) < 0.01
    assert abs(xn.var() - (1 - ab[n])) < 0.01


def test_one_training_step_lowers_the_loss_on_a_fixed_batch():
    torch.manual_seed(0)
    cfg = tiny_config()
    model = DiffMotionV2(cfg)
    batch = {"pose": torch.randn(8, 24, cfg.pose_dim), "speech": torch.randn(8, 48, cfg.speech_dim)}
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)

    def loss_with_fixed_noise():
        torch.manual_seed(42)
        return model.training_loss(batch)[0]

    before = loss_with_fixed_noise()
    optimizer.zero_grad()
    before.backward()
    optimizer.step()
    with torch.no_grad():
        after = loss_with_fixed_noise()
    assert after < before


def test_the_velocity_loss_penalises_only_frame_to_frame_changes_of_the_error():
    """velocity_weight adds (1 - a_bar) times the squared change of the noise error between frames
    (the clean poses' velocity error, bounded at high noise); 0 leaves the paper's loss alone."""
    batch = {"pose": torch.randn(4, 24, 6), "speech": torch.randn(4, 48, 5)}
    plain, weighted = (randomised(DiffMotionV2(tiny_config(velocity_weight=w))).train() for w in (0.0, 2.0))
    weighted.load_state_dict(plain.state_dict())
    torch.manual_seed(3)
    loss, parts = plain.training_loss(batch)
    torch.manual_seed(3)
    total, weighted_parts = weighted.training_loss(batch)
    assert set(parts) == {"mse"} and torch.equal(loss, weighted_parts["mse"])
    assert weighted_parts["velocity"] > 0
    torch.testing.assert_close(total, loss + 2.0 * weighted_parts["velocity"])


def test_timesteps_run_from_the_noisiest_step_to_zero():
    assert sampler_timesteps(500, 5) == [499, 374, 250, 125, 0]
    assert sampler_timesteps(500, 1) == [499]
    with pytest.raises(GestureError):
        sampler_timesteps(500, 0)


@pytest.mark.parametrize("total,window,overlap", [(24, 24, 8), (100, 24, 8), (173, 40, 13), (41, 40, 13)])
def test_windows_cover_the_sequence_with_the_requested_overlap(total, window, overlap):
    starts = window_starts(total, window, overlap)
    assert starts[0] == 0 and starts[-1] + window == total
    assert all(b - a <= window - overlap for a, b in zip(starts, starts[1:]))
    weights = blend_weights(starts, window, total)
    coverage = torch.zeros(total, dtype=torch.float64)
    for w, s in enumerate(starts):
        coverage[s:s + window] += weights[w]
    assert torch.allclose(coverage, torch.ones(total, dtype=torch.float64))


def test_blending_leaves_no_jump_at_window_joins():
    """Windows that disagree completely (constant 0 vs 1) merge into a gentle ramp, not a step."""
    cfg = tiny_config(window=30)
    model = randomised(DiffMotionV2(cfg))
    total = 100
    denoiser = WindowedDenoiser(model, torch.randn(total * cfg.subframes, cfg.speech_dim), takes=1)
    n_windows = len(denoiser.starts)
    assert n_windows > 2
    per_window = torch.arange(n_windows, dtype=torch.float32).view(1, n_windows, 1, 1).expand(1, n_windows, 30, 1)
    merged = denoiser.merge(per_window)[0, :, 0]
    step = merged.diff().abs().max()
    assert step <= 2.0 / denoiser.overlap                 # a unit jump spread over the overlap
    assert merged.diff().diff().abs().max() <= 8.0 / denoiser.overlap ** 2   # and no kink


@pytest.mark.parametrize("sampler,steps", [("ddim", 4), ("dpmpp", 4), ("ddpm", None)])
def test_samplers_give_exact_length_finite_output(sampler, steps):
    cfg = tiny_config(diffusion_steps=20)
    model = randomised(DiffMotionV2(cfg))
    total = 61
    stats = {}
    out = sample(model, torch.randn(total * cfg.subframes, cfg.speech_dim), takes=2, seed=3,
                 sampler=sampler, steps=steps, stats=stats)
    assert out.shape == (2, total, cfg.pose_dim) and torch.isfinite(out).all()
    assert stats["evaluations"] == (steps or cfg.diffusion_steps) and stats["windows"] >= 3


def test_same_seed_same_bits_different_seed_different_take():
    cfg = tiny_config(diffusion_steps=50)
    model = randomised(DiffMotionV2(cfg))
    speech = torch.randn(50 * cfg.subframes, cfg.speech_dim)
    a = sample(model, speech, seed=7, steps=5)
    b = sample(model, speech, seed=7, steps=5)
    c = sample(model, speech, seed=8, steps=5)
    assert torch.equal(a, b)
    assert (a - c).abs().mean() > 0.1
    takes = sample(model, speech, seed=7, takes=2, steps=5)   # take i is seed + i, batched
    assert torch.allclose(takes[0], a, atol=1e-5) and torch.allclose(takes[1], c, atol=1e-5)


def test_the_bfloat16_copy_predicts_what_autocast_predicts_bit_for_bit():
    """Sampling casts the weights to bfloat16 once (bfloat16_copy) instead of autocast casting them
    on every step: the same numbers."""
    cfg = tiny_config(diffusion_steps=50)
    model = randomised(DiffMotionV2(cfg))
    copied = bfloat16_copy(model)
    x, n = torch.randn(3, cfg.window, cfg.pose_dim), torch.tensor([3, 20, 49])
    with torch.no_grad():
        condition = model.condition_encoder.speech(torch.randn(3, cfg.window * cfg.subframes, cfg.speech_dim))
        with torch.autocast("cpu", torch.bfloat16):
            assert torch.equal(copied.noise_prediction(x, n, condition), model.noise_prediction(x, n, condition))
    assert next(model.parameters()).dtype == torch.float32   # the model itself is left as it was


def test_bfloat16_products_sample_what_float32_samples_to_within_rounding():
    """The network in bfloat16 (torch.autocast) moves a take by rounding only: same shape, the same
    seed's bits again, within a few hundredths of float32's in normalised units."""
    cfg = tiny_config(diffusion_steps=50)
    model = randomised(DiffMotionV2(cfg))
    speech = torch.randn(50 * cfg.subframes, cfg.speech_dim)
    exact = sample(model, speech, seed=7, steps=5)
    rounded = sample(model, speech, seed=7, steps=5, bfloat16=True)
    assert torch.equal(rounded, sample(model, speech, seed=7, steps=5, bfloat16=True))
    assert not torch.equal(rounded, exact)
    assert (rounded - exact).abs().mean() < 0.03 * exact.std()


def test_the_generators_precision_chooses_the_products(monkeypatch):
    from core.models import diffusion
    from core.models.generator import load_generator

    generator = load_generator("diffusion", None)
    monkeypatch.setattr(diffusion, "native_bfloat16", lambda: False)
    assert generator.bfloat16 is False                       # auto, on a CPU without bfloat16
    monkeypatch.setattr(diffusion, "native_bfloat16", lambda: True)
    assert generator.bfloat16 is True
    generator.precision = "float32"
    assert generator.bfloat16 is False
    generator.precision = "half"
    with pytest.raises(GestureError, match="unknown precision 'half'"):
        generator.bfloat16


def test_windows_in_small_batches_sample_what_one_batch_samples(monkeypatch):
    """Long speech goes through the network a few windows at a time (bounded memory); how many
    share a batch must not change the motion."""
    cfg = tiny_config(diffusion_steps=50)
    model = randomised(DiffMotionV2(cfg))
    speech = torch.randn(260 * cfg.subframes, cfg.speech_dim)     # 260 frames: 13 windows of 24
    monkeypatch.setattr(WindowedDenoiser, "batch_windows", 1000)
    whole = sample(model, speech, seed=3, steps=4)
    monkeypatch.setattr(WindowedDenoiser, "batch_windows", 5)
    assert len(WindowedDenoiser(model, speech, 1).batches()) == 3
    assert torch.allclose(sample(model, speech, seed=3, steps=4), whole, rtol=1e-5, atol=1e-4)


def test_cancel_and_progress():
    from core.errors import Cancelled
    cfg = tiny_config(diffusion_steps=20)
    model = randomised(DiffMotionV2(cfg))
    speech = torch.randn(30 * cfg.subframes, cfg.speech_dim)
    seen = []
    sample(model, speech, steps=4, progress=lambda f, _: seen.append(f))
    assert seen[0] == 0.0 and seen[-1] == 1.0 and seen == sorted(seen)
    with pytest.raises(Cancelled):
        sample(model, speech, steps=4, should_cancel=lambda: True)


@pytest.mark.parametrize("prediction", ["noise", "sample"])
def test_fast_samplers_recover_a_point_mass_from_its_exact_prediction(prediction):
    """Given the exact eps (or the exact clean sample) of a point mass at m, DDIM and DPM-Solver++
    in 8 steps and the 500-step ancestral sampler land on m."""
    schedule = NoiseSchedule(500, 1e-4, 0.05)
    m = 1.5   # the exact eps is (x - sqrt(ab) m) / sqrt(1 - ab)

    class PointMass(torch.nn.Module):
        noise_prediction = DiffMotionV2.noise_prediction

        def __init__(self):
            super().__init__()
            self.cfg = tiny_config(pose_dim=1, window=10, prediction=prediction)
            self.schedule = schedule
            self.condition_encoder = type("C", (), {"speech": staticmethod(lambda sp: sp[:, ::2])})()

        def forward(self, x, speech, n, speech_condition=None):
            if prediction == "sample":
                return torch.full_like(x, m)
            ab = schedule.alpha_bars[n].float().view(-1, 1, 1)
            return (x - ab.sqrt() * m) / (1 - ab).sqrt()

    for sampler in ("ddim", "dpmpp", "ddpm"):
        out = sample(PointMass(), torch.zeros(20, 5), sampler=sampler, steps=8)
        assert torch.allclose(out, torch.full_like(out, m), atol=1e-3), sampler


def test_the_spectrum_loss_sees_how_fast_the_motion_changes_not_when():
    """spectrum_weight: the magnitude of the velocity's spectrum over the window. The same
    velocities in another order (a stroke at another time) cost nothing; the same motion at
    another rate does, and the term enters the loss with its weight."""
    from core.models.diffusion import _speed_spectrum

    torch.manual_seed(0)
    velocity = torch.randn(2, 47, 6)
    poses = torch.cat([torch.zeros(2, 1, 6), velocity.cumsum(1)], 1)
    later = torch.cat([torch.zeros(2, 1, 6), velocity.roll(11, dims=1).cumsum(1)], 1)
    assert torch.allclose(_speed_spectrum(poses), _speed_spectrum(later), atol=1e-5)
    assert F.mse_loss(poses, later) > 0.5
    t = torch.arange(48.0)[None, :, None] / 20
    slow, fast = torch.sin(2 * torch.pi * 1.0 * t), torch.sin(2 * torch.pi * 4.0 * t) / 4   # same speed
    assert F.l1_loss(_speed_spectrum(slow), _speed_spectrum(fast)) > 0.05
    model = randomised(DiffMotionV2(tiny_config(prediction="sample", spectrum_weight=2.0)))
    loss, parts = model.training_loss({"pose": torch.randn(4, 24, 6), "speech": torch.randn(4, 48, 5)})
    assert set(parts) == {"mse", "spectrum"} and torch.isclose(loss, parts["mse"] + 2.0 * parts["spectrum"])
    loss.backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


def test_a_clean_sample_model_trains_on_the_poses_and_their_velocity():
    """prediction "sample": the loss is the clean poses' MSE plus the weighted MSE of their
    frame-to-frame change, and it falls when the network fits them."""
    torch.manual_seed(0)
    model = randomised(DiffMotionV2(tiny_config(prediction="sample", velocity_weight=2.0)))
    batch = {"pose": torch.randn(4, 24, 6), "speech": torch.randn(4, 48, 5)}
    loss, parts = model.training_loss(batch)
    assert set(parts) == {"mse", "velocity"}
    assert torch.isclose(loss, parts["mse"] + 2.0 * parts["velocity"])
    model.cfg.acceleration_weight = 3.0
    with_acceleration, parts = model.training_loss(batch)
    assert set(parts) == {"mse", "velocity", "acceleration"}
    assert torch.isclose(with_acceleration, parts["mse"] + 2.0 * parts["velocity"] + 3.0 * parts["acceleration"])
    model.cfg.acceleration_weight = 0.0
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = float(loss)
    for _ in range(60):
        optimiser.zero_grad()
        loss, _ = model.training_loss(batch)
        loss.backward()
        optimiser.step()
    assert float(loss) < 0.8 * first
    with pytest.raises(ValueError, match="prediction"):
        tiny_config(prediction="velocity")


def test_training_hook_checkpoint_and_generator_on_the_shared_data(tmp_path):
    """build_diffusion_for_training -> fit -> DiffusionGenerator.from_checkpoint -> exact-length takes."""
    from argparse import Namespace

    import numpy as np

    from conftest import shared_path
    from core.speech.audio import load_audio, n_frames
    from core.training.dataset import load_dataset
    from core.models.diffusion import DiffusionGenerator
    from core.training.diffusion import build_diffusion_for_training
    from core.training import TrainConfig, fit

    root = shared_path()
    dataset = load_dataset(root)
    args = Namespace(data=root, fps=20.0, diffusion_window=40, diffusion_stride=400, diffusion_hidden=16,
                     diffusion_blocks=1, diffusion_heads=2, diffusion_context=5, diffusion_dropout=0.0,
                     diffusion_default_steps=3)
    model, train, val, config = build_diffusion_for_training(args, dataset)
    assert train["pose"].shape[1:] == (40, model.cfg.pose_dim)
    assert train["speech"].shape[1:] == (40 * dataset.features.subframes, dataset.features.dim)
    assert set(train) == {"pose", "speech"} and val["pose"].shape[0] > 0
    assert "CC BY-NC-ND" in config["licence"] and config["data"]["train_windows"] == train["pose"].shape[0]
    fit(model, train, val, TrainConfig(steps=2, batch_size=4, warmup_steps=1, log_every=1, val_every=2,
                                      checkpoint_every_minutes=None), tmp_path, config, log=lambda _: None)
    generator = DiffusionGenerator.from_checkpoint(tmp_path / "model.safetensors")
    audio = load_audio(shared_path("zeggs", "067_Speech_2_x_1_0.wav"))[:3 * 16000 + 1234]
    motions = generate(generator, audio, seed=4, takes=2)
    assert len(motions) == 2
    for motion in motions:
        assert motion.num_frames == n_frames(len(audio), 20.0)
        assert motion.skeleton.names == dataset.skeleton.names
        assert np.isfinite(motion.rotations).all() and np.isfinite(motion.root_positions).all()


def test_wrong_checkpoint_kind_is_a_clear_error(tmp_path):
    from core.checkpoint import save_checkpoint
    from core.models.diffusion import DiffusionGenerator
    from core.errors import CheckpointError

    save_checkpoint(tmp_path / "flow.safetensors", {"x": torch.zeros(1)}, {"kind": "flow"})
    with pytest.raises(CheckpointError, match="not a diffusion"):
        DiffusionGenerator.from_checkpoint(tmp_path / "flow.safetensors")


def test_shipped_model_has_no_seam_at_window_joins():
    """20 s from the shipped checkpoint: acceleration where windows meet is like anywhere else,
    while windows sampled independently and cut together (the control) show their seams. Measured
    on the sampler's own output: the pipeline's smoothing afterwards would hide a seam."""
    import numpy as np

    from core.models.diffusion import DiffusionGenerator
    from core.models.generator import DEFAULT_CHECKPOINTS
    from core.motion.skeleton import fk

    generator = DiffusionGenerator.from_checkpoint(DEFAULT_CHECKPOINTS["diffusion"])
    t = np.arange(20 * 16000) / 16000
    audio = (0.2 * np.sin(2 * np.pi * 150 * t) * np.clip(np.sin(2 * np.pi * 3 * t), 0, None)).astype(np.float32)
    features = generator.speech_features(audio)
    window, k = generator.model.cfg.window, generator.model.cfg.subframes
    starts = WindowedDenoiser(generator.model, features, 1).starts
    assert len(starts) >= 4
    joins = [(b + a + window) // 2 for a, b in zip(starts, starts[1:])]   # middle of each overlap

    def seam_ratios(poses):
        motion = generator.decode(poses)
        accel = np.linalg.norm(np.diff(fk(motion)[0], n=2, axis=0), axis=-1).mean(axis=1)
        near = np.concatenate([accel[max(0, j - 4):j + 4] for j in joins])
        return near.max() / np.percentile(accel, 99), near.mean() / accel.mean()

    with torch.inference_mode():
        takes = [sample(generator.model, features, seed=seed, steps=10)[0] for seed in range(3)]
        pieces = [sample(generator.model, features[s * k:(s + window) * k], seed=i, steps=10)[0]
                  for i, s in enumerate(starts)]
    blended = takes[0]
    assert blended.shape[0] == 400
    cut = blended.clone()
    bounds = [0] + joins + [400]
    for i, s in enumerate(starts):
        cut[bounds[i]:bounds[i + 1]] = pieces[i][bounds[i] - s:bounds[i + 1] - s]
    # median over seeds: a single take can have a gesture of its own near a join
    peaks, means = zip(*(seam_ratios(take) for take in takes))
    assert np.median(peaks) <= 1.0 and np.median(means) <= 1.2
    control_peak, control_mean = seam_ratios(cut)
    assert control_peak > 1.0 or control_mean > 1.2   # the measure does see real seams


def test_output_smoothing_of_the_shipped_model_lowers_jerk_only():
    import numpy as np

    from core.models.diffusion import DiffusionGenerator
    from core.models.generator import DEFAULT_CHECKPOINTS
    from core.motion.skeleton import fk

    generator = DiffusionGenerator.from_checkpoint(DEFAULT_CHECKPOINTS["diffusion"])
    assert generator.smoothing_frames > 0
    t = np.arange(5 * 16000 + 77) / 16000
    audio = (0.2 * np.sin(2 * np.pi * 140 * t) * np.clip(np.sin(2 * np.pi * 2.5 * t), 0, None)).astype(np.float32)
    raw = generate(generator, audio, seed=2, steps=6, smoothing_frames=0)[0]
    smoothed = generate(generator, audio, seed=2, steps=6)[0]
    assert raw.num_frames == smoothed.num_frames == 100

    def jerk(motion):
        return np.linalg.norm(np.diff(fk(motion)[0], n=3, axis=0), axis=-1).mean()

    assert jerk(smoothed) < 0.7 * jerk(raw)
    # a low-pass filter keeps the pose: the mean pose vector hardly moves
    poses = generator.sample(generator.speech_features(audio), seed=2, steps=6)
    assert (poses.mean(1) - smooth(poses, generator.smoothing_frames).mean(1)).abs().max() < 0.08
