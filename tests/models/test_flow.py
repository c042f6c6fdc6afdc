"""Flow generator: invertibility, log-determinants, zero-init identity, Student-t density,
training signal, style transfer direction, CLI end to end."""
import numpy as np
import pytest
import torch

from core.models import flow
from core.models.flow import ActNorm, AffineCoupling, FlowConfig, FlowStep, GestureFlow, InvConv1x1LU, StudentT

torch.set_num_threads(1)


def tiny_config(**overrides):
    values = dict(pose_dim=6, audio_dim=4, history=3, lookahead=2, steps=3, hidden=8, audio_proj=2,
                  tcn_channels=8, pose_tcn_blocks=1, audio_tcn_dilations=(1,), global_dim=5)
    values.update(overrides)
    return FlowConfig(**values)


def randomise(module, scale=0.3, seed=0):
    """Non-trivial parameters (the zero-initialised couplings would make the tests too easy)."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for param in module.parameters():
            param.add_(scale * torch.randn(param.shape, generator=gen))
    return module


def layers(dim=6, cond_dim=5):
    torch.manual_seed(0)
    return {"actnorm": ActNorm(dim), "invconv": InvConv1x1LU(dim, seed=3),
            "coupling": AffineCoupling(dim, cond_dim, hidden=8), "step": FlowStep(dim, cond_dim, 8, seed=1)}


@pytest.mark.parametrize("name", ["actnorm", "invconv", "coupling", "step"])
def test_each_layer_is_exactly_invertible(name):
    layer = layers()[name]
    x = torch.randn(3, 7, 6) * 2 + 0.5
    cond = torch.randn(3, 7, 5)
    layer(x, cond)  # data-dependent ActNorm initialisation happens here
    randomise(layer)
    z, _ = layer(x, cond)
    assert not torch.allclose(z, x, atol=1e-3)
    back, _ = layer.reverse(z, cond)
    assert torch.max(torch.abs(back - x)) < 1e-4


def test_whole_flow_is_exactly_invertible_and_stepwise_reverse_matches():
    model = GestureFlow(tiny_config())
    poses = torch.randn(2, 12, 6)
    audio = torch.randn(2, 14, 4)
    model.loss(poses, audio)  # ActNorm init
    randomise(model, 0.2)
    model.eval()
    cond = model.conditioning(poses, audio)
    x = poses[:, 3:]
    z, _ = model.flow_forward(x, cond)
    back, _ = model.flow_reverse(z, cond)
    assert torch.max(torch.abs(back - x)) < 1e-4
    # frame by frame with carried GRU states (what generation does) gives the same sequence
    states, frames = None, []
    for t in range(z.shape[1]):
        frame, states = model.flow_reverse(z[:, t:t + 1], cond[:, t:t + 1], states)
        frames.append(frame)
    assert torch.max(torch.abs(torch.cat(frames, 1) - x)) < 1e-4


@pytest.mark.parametrize("name", ["actnorm", "invconv", "coupling", "step"])
def test_logdet_equals_autograd_jacobian(name):
    torch.set_default_dtype(torch.float64)
    try:
        layer = layers(dim=4, cond_dim=3)[name].double()
        x = torch.randn(1, 3, 4)
        cond = torch.randn(1, 3, 3)
        layer(x, cond)
        randomise(layer, 0.4)
        _, logdet = layer(x, cond)
        jac = torch.autograd.functional.jacobian(lambda v: layer(v.view(1, 3, 4), cond)[0].reshape(-1),
                                                 x.reshape(-1))
        sign, expected = torch.linalg.slogdet(jac)
        assert abs(float(logdet[0].detach()) - float(expected)) < 1e-8
    finally:
        torch.set_default_dtype(torch.float32)


def test_whole_flow_logdet_equals_autograd_jacobian():
    torch.set_default_dtype(torch.float64)
    try:
        model = GestureFlow(tiny_config(pose_dim=4)).double()
        poses, audio = torch.randn(1, 6, 4), torch.randn(1, 8, 4)
        model.loss(poses, audio)
        randomise(model, 0.2)
        model.eval()
        cond = model.conditioning(poses, audio).detach()
        x = poses[:, 3:]
        _, logdet = model.flow_forward(x, cond)
        jac = torch.autograd.functional.jacobian(
            lambda v: model.flow_forward(v.view(x.shape), cond)[0].reshape(-1), x.reshape(-1))
        assert abs(float(logdet[0]) - float(torch.linalg.slogdet(jac)[1])) < 1e-8
    finally:
        torch.set_default_dtype(torch.float32)


def test_zero_initialised_coupling_is_the_identity():
    coupling = AffineCoupling(6, 5, hidden=8)
    x, cond = torch.randn(2, 9, 6), torch.randn(2, 9, 5)
    y, logdet = coupling(x, cond)
    assert torch.equal(y, x)
    assert torch.all(logdet == 0)


def test_student_t_log_density_matches_scipy():
    from scipy import stats

    for dim, df in [(1, 3.0), (5, 20.0), (30, 7.5)]:
        z = torch.randn(16, dim, dtype=torch.float64) * 2
        ours = StudentT(dim, df).log_prob(z).numpy()
        ref = stats.multivariate_t(loc=np.zeros(dim), shape=np.eye(dim), df=df).logpdf(z.numpy())
        np.testing.assert_allclose(ours, ref, rtol=1e-6, atol=1e-8)


def test_student_t_samples_follow_the_distribution_and_temperature():
    from scipy import stats

    gen = torch.Generator().manual_seed(0)
    dist = StudentT(3, 5.0)
    samples = dist.sample((20000, 3), 1.0, gen).numpy()
    # each marginal of a multivariate t with identity shape is a univariate t with the same df
    assert stats.kstest(samples[:, 0], stats.t(df=5.0).cdf).pvalue > 1e-3
    hot = dist.sample((20000, 3), 0.5, torch.Generator().manual_seed(0)).numpy()
    np.testing.assert_allclose(hot, 0.5 * samples, rtol=1e-6)


def test_nll_decreases_in_a_short_training_run():
    torch.manual_seed(0)
    model = GestureFlow(tiny_config(pose_dim=4, lambda_recon=1.0))
    t = torch.arange(40, dtype=torch.float32)
    audio = torch.sin(t[None, :, None] * torch.tensor([0.3, 0.5, 0.7, 1.1])).repeat(8, 1, 1)
    audio = audio + 0.1 * torch.randn(audio.shape)
    # poses driven by the audio and by their own past: learnable structure
    poses = torch.stack([audio[:, :38, 0] + 0.5 * audio[:, 2:, 1], audio[:, 1:39, 2],
                         -audio[:, :38, 3], audio[:, 2:, 0] * audio[:, 2:, 1]], -1)
    poses = poses + 0.05 * torch.randn(poses.shape)
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    history = []
    for _ in range(60):
        loss, parts = model.loss(poses, audio)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        history.append(parts["nll"])
    assert np.mean(history[-5:]) < np.mean(history[:5]) - 0.3


def test_sampling_is_seeded_and_reproducible():
    model = GestureFlow(tiny_config())
    model.loss(torch.randn(2, 12, 6), torch.randn(2, 14, 4))
    randomise(model, 0.1)
    model.eval()
    audio = torch.randn(2, 20 + 3 + 2, 4)
    start = torch.zeros(2, 3, 6)

    def codes(seed):
        return model.latent.sample((2, 20, 6), 0.8, torch.Generator().manual_seed(seed))

    a = model.sample(audio, start, codes(1))
    b = model.sample(audio, start, codes(1))
    c = model.sample(audio, start, codes(2))
    assert a.shape == (2, 20, 6)
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)


def test_correlated_codes_keep_their_spread_and_persist_over_frames():
    from core.models.flow import correlated_codes

    codes = GestureFlow(tiny_config()).latent.sample((2, 4000, 6), 1.0, torch.Generator().manual_seed(0))
    assert correlated_codes(codes, 0.0) is codes
    smooth = correlated_codes(codes, 1.5)
    assert smooth.shape == codes.shape and smooth.dtype == codes.dtype
    lag1 = lambda x: float((x[:, 1:] * x[:, :-1]).mean() / (x * x).mean())  # noqa: E731
    assert abs(lag1(codes)) < 0.05 and lag1(smooth) > 0.8
    assert float(smooth.std()) == pytest.approx(float(codes.std()), rel=0.05)
    # each take on its own: a take's codes do not depend on the others' (the seed rule)
    assert torch.equal(correlated_codes(codes[1:], 1.5), smooth[1:])


def test_reference_codes_are_tiled_back_and_forth_and_blended_variance_preserving():
    codes = torch.arange(4, dtype=torch.float32)[:, None].repeat(1, 2)
    tiled = flow.fit_codes(codes, 9)
    assert tiled[:, 0].tolist() == [0, 1, 2, 3, 2, 1, 0, 1, 2]
    assert torch.equal(flow.fit_codes(codes, 3), codes[:3])
    ref, rnd = torch.randn(5000, 3), torch.randn(5000, 3)
    assert torch.equal(flow.blend_codes(ref, rnd, 1.0), ref)
    assert torch.equal(flow.blend_codes(ref, rnd, 0.0), rnd)
    assert abs(float(flow.blend_codes(ref, rnd, 0.5).std()) - 1.0) < 0.05


# ---- on the real data and the shipped checkpoint ------------------------------------------------
from conftest import REPO, shared_path  # noqa: E402
from core.pipeline.generate import generate

SHIPPED = REPO / "checkpoints" / "flow" / "model.safetensors"


def shipped_checkpoint():
    if not SHIPPED.is_file():
        pytest.skip(f"no shipped flow checkpoint at {SHIPPED}")
    return SHIPPED


@pytest.fixture(scope="module")
def speech():
    from core.speech.audio import load_audio

    return load_audio(shared_path("zeggs", "067_Speech_2_x_1_0.wav"))


def test_training_hook_checkpoint_and_generator_on_real_data(tmp_path, speech):
    from core.speech.audio import n_frames
    from core.motion.bvh import read_bvh
    from core.training.dataset import load_dataset
    from core.errors import Cancelled, GestureError
    from core.models.flow import FlowGenerator
    from core.training.flow import prepare_flow_training
    from core.training import TrainConfig, fit

    dataset = load_dataset(shared_path())
    model, train, val, config = prepare_flow_training(
        dataset, window=24, stride=60,
        model_overrides=dict(history=3, lookahead=4, steps=2, hidden=16, tcn_channels=8, global_dim=8,
                             audio_tcn_dilations=(1, 2), lambda_perceptual=0.0))
    assert train["pose"].shape[1:] == (24, len(config["active"]))
    assert train["audio"].shape[1] == 24 + 4
    fit(model, train, val, TrainConfig(steps=3, batch_size=4, warmup_steps=1, log_every=1, val_every=3,
                                       val_batch_size=64, ema_decay=None, checkpoint_every_minutes=None),
        tmp_path, config, log=lambda line: None)
    generator = FlowGenerator.from_checkpoint(tmp_path / "model.safetensors")
    audio = speech[:int(3.33 * 16000)]
    a, b = generate(generator, audio, seed=3, takes=2)
    assert a.num_frames == b.num_frames == n_frames(len(audio), 20.0)
    assert a.skeleton.names == generator.skeleton.names
    assert not np.allclose(a.rotations, b.rotations)
    again = generate(generator, audio, seed=3, takes=2)[0]
    assert np.array_equal(a.rotations, again.rotations)
    # strength 0 ignores the reference entirely; strength 1 uses it
    style = read_bvh(shared_path("bandai", "dataset-1_bye_happy_001.bvh"))
    plain = generate(generator, audio, seed=3)[0]
    zero = generate(generator, audio, seed=3, style=style, style_strength=0.0)[0]
    full = generate(generator, audio, seed=3, style=style, style_strength=1.0)[0]
    assert np.array_equal(plain.rotations, zero.rotations)
    assert not np.allclose(plain.rotations, full.rotations)
    with pytest.raises(Cancelled):
        generate(generator, audio, should_cancel=lambda: True)
    with pytest.raises(GestureError):
        generate(generator, audio, style=style, style_strength=1.5)
    with pytest.raises(GestureError):
        generate(generator, audio[:100])


def test_cli_generate_end_to_end_with_the_shipped_checkpoint(tmp_path, speech):
    import subprocess
    import sys

    import soundfile

    from core.speech.audio import n_frames
    from core.motion.bvh import read_bvh

    shipped_checkpoint()
    wav = tmp_path / "speech.wav"
    soundfile.write(wav, speech[:int(4.3 * 16000)], 16000)
    style = shared_path("bandai", "dataset-1_guide_proud_001.bvh")
    outputs = []
    for name, extra in (("a.bvh", []), ("b.bvh", []),
                        ("styled.bvh", ["--style", str(style), "--style-strength", "0.8"])):
        out = tmp_path / name
        result = subprocess.run([sys.executable, "-m", "core", "generate", "--generator", "flow",
                                 "--audio", str(wav), "--out", str(out), "--seed", "2",
                                 "--temperature", "0.7", "--quiet", *extra],
                                cwd=REPO, capture_output=True, text=True, timeout=300)
        assert result.returncode == 0, result.stderr
        outputs.append(out)
    motion = read_bvh(outputs[0])
    assert motion.num_frames == n_frames(int(4.3 * 16000), 20.0)
    assert {"Hips", "Spine3", "RightHand", "LeftHand"} <= set(motion.skeleton.names)
    assert outputs[0].read_bytes() == outputs[1].read_bytes()  # same seed, same bits
    assert outputs[0].read_bytes() != outputs[2].read_bytes()
    bad = subprocess.run([sys.executable, "-m", "core", "generate", "--generator", "flow", "--audio",
                          str(wav), "--out", str(tmp_path / "x.bvh"), "--style", str(tmp_path / "none.bvh")],
                         cwd=REPO, capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "error:" in bad.stderr


def test_random_codes_are_truncated_at_latent_clip_times_temperature(monkeypatch):
    from core.models.flow import FlowGenerator

    generator = FlowGenerator.from_checkpoint(shipped_checkpoint())
    seen = []
    original = generator.model.sample

    def capture(audio, start, codes, *args, **kwargs):
        seen.append(codes.clone())
        return original(audio, start, codes, *args, **kwargs)

    monkeypatch.setattr(generator.model, "sample", capture)
    audio = np.random.default_rng(0).normal(0, 0.1, 16000 * 3).astype(np.float32)
    generate(generator, audio, seed=3, temperature=1.0)
    assert seen and float(seen[-1].abs().max()) <= generator.latent_clip * 1.0 + 1e-6
    generator.latent_clip = 0.0  # disabled: the Student-t tails come through
    generate(generator, audio, seed=3, temperature=1.0)
    assert float(seen[-1].abs().max()) > 2.5


@pytest.mark.parametrize("chunk, history, blocks", [(GestureFlow.CHUNK, 3, 1), (4, 3, 1), (4, 5, 2), (4, 7, 2)])
def test_sampling_loop_equals_the_flow_steps_reverse(chunk, history, blocks):
    """GestureFlow.sample runs FlowStep.reverse with its per-frame constants taken out of the loop,
    the couplings' input weights applied at once and the global encoder folded into dense maps:
    the layers' own reverse, frame by frame with carried GRU states and the encoder's own modules,
    up to float rounding (the products sum in another order). History 5 with two TCN blocks is the
    shipped shape; 7 gives the TCN's head a kernel wider than one frame."""
    model = GestureFlow(tiny_config(history=history, pose_tcn_blocks=blocks))
    model.loss(torch.randn(2, 12, 6), torch.randn(2, 14, 4))
    randomise(model, 0.2)
    model.eval()
    c = model.config
    audio = torch.randn(1, 15 + c.history + c.lookahead, 4)
    start = torch.randn(1, c.history, 6)
    codes = model.latent.sample((1, 15, 6), 1.0, torch.Generator().manual_seed(4))
    model.CHUNK = chunk   # 4: the audio part of the couplings' input over several chunks
    sampled = model.sample(audio, start, codes)
    with torch.no_grad():
        projected, audio_code = model.audio_proj(audio), model.global_encoder.encode_audio(audio)
        history, states, frames = start.clone(), None, []
        for i in range(codes.shape[1]):
            f = model.global_encoder.combine(model.global_encoder.encode_pose(history), audio_code[:, i:i + 1])
            cond = torch.cat([history.flatten(1)[:, None], projected[:, i:i + c.audio_window].flatten(1)[:, None], f], -1)
            x, states = model.flow_reverse(codes[:, i:i + 1], cond, states)
            frames.append(x)
            history = torch.cat([history[:, 1:], x], 1)
    torch.testing.assert_close(sampled, torch.cat(frames, 1), rtol=1e-5, atol=1e-5)
