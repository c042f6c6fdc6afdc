"""Speaker-independent conditioning (VAD, prosody, per-utterance normalisation), speech
transformations, classifier-free guidance and the unseen-voice metrics."""
import json

import numpy as np
import pytest
import torch

from conftest import REPO, shared_path
from core.speech.audio import SAMPLE_RATE, load_audio
from core.speech.features import FeatureConfig, compute_features

pytest.importorskip("silero_vad", reason="needs silero-vad==6.2.3 (requirements/common.txt)")
pytest.importorskip("parselmouth", reason="needs praat-parselmouth==0.4.7 (requirements/common.txt)")
pytest.importorskip("pedalboard", reason="needs pedalboard==0.9.26 (requirements/common.txt)")

from core.speech import augment, prosody, vad  # noqa: E402
from core.evaluation import voices as V  # noqa: E402


def vowel(seconds, f0=150.0, seed=0):
    """A harmonic 'vowel' with a syllable-rate envelope and a little noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * SAMPLE_RATE)) / SAMPLE_RATE
    voice = sum(np.sin(2 * np.pi * f0 * h * t) / h for h in range(1, 12))
    envelope = 0.5 + 0.5 * np.sin(2 * np.pi * 4 * t)
    return (0.1 * envelope * voice + 0.001 * rng.normal(size=t.size)).astype(np.float32)


@pytest.fixture(scope="module")
def speech():
    return load_audio(shared_path("voices", "en_m_jfk_inaugural1961.wav"))


# ------------------------------------------------------------------------------ VAD

def test_vad_agrees_with_the_packages_own_model(speech):
    silero = pytest.importorskip("silero_vad")
    threads = torch.get_num_threads()
    model = silero.load_silero_vad()  # the package's TorchScript model (an older export)
    torch.set_num_threads(threads)    # its import sets 1 thread as a side effect
    reference = model.audio_forward(torch.from_numpy(speech), SAMPLE_RATE)[0].numpy()
    probability, _ = vad.speech_probability(speech)
    assert probability.shape == reference.shape
    assert np.corrcoef(probability, reference)[0, 1] > 0.97
    assert np.mean(vad.speech_mask(probability) == vad.speech_mask(reference)) > 0.95


def test_vad_finds_speech_and_silence(speech, monkeypatch):
    silence = np.zeros(SAMPLE_RATE * 2, np.float32)
    audio = np.concatenate([silence, speech, silence])
    times = np.array([1.0, 2.0 + 1.5, len(audio) / SAMPLE_RATE - 1.0])  # silence, JFK speaking, silence
    _, mask = vad.speech_activity(audio, times)
    assert mask.tolist() == [False, True, False]
    whole, _ = vad.speech_probability(audio)
    monkeypatch.setattr(vad, "BLOCK", 7)  # many blocks: the LSTM state must carry over
    assert np.abs(vad.speech_probability(audio)[0] - whole).max() < 1e-5


# ------------------------------------------------------------------------------ features

def test_old_configs_give_the_same_bits_and_new_columns_only_add(speech):
    # the features section of the checkpoints shipped before these features existed
    old = {"kind": "logmel", "subframes": 2, "n_mels": 64, "win_length": 800, "n_fft": 1024, "fmin": 60.0,
           "fmax": 7600.0, "energy": True, "flux": True, "pitch": False, "loudness_normalise": True,
           "wavlm_path": None, "wavlm_layer": -1, "wavlm_chunk_seconds": 20.0}
    config = FeatureConfig.from_dict(old)
    assert not (config.vad or config.prosody or config.utterance_normalise) and config.dim == 66
    base = compute_features(speech, 20, config)
    extended = compute_features(speech, 20, FeatureConfig.from_dict({**old, "vad": True, "prosody": True}))
    assert extended.shape == (base.shape[0], 66 + 1 + len(prosody.PROSODY_COLUMNS))
    assert np.array_equal(extended[:, :66], base)


def test_utterance_features_ignore_level_pitch_register_and_timbre(speech):
    config = FeatureConfig(vad=True, prosody=True, utterance_normalise=True)
    clean = compute_features(speech, 20, config)
    for changed in (augment.gain(speech, -20.0), augment.pitch_shift(speech, 4.0),
                    augment.formant_shift(speech, 1.15)):
        other = compute_features(changed, 20, config)
        mel_shift = np.abs(other[:, :64].mean(0) - clean[:, :64].mean(0)).mean()
        assert mel_shift < 0.35  # per-utterance normalised: no global offset left
        speech_rows = clean[:, 66] > 0.5
        f0 = other[speech_rows, 68][clean[speech_rows, 69] > 0.5]
        assert abs(f0.mean()) < 0.4  # F0 z-scored per utterance: a higher voice is not "high"
        assert np.corrcoef(other[:, 67], clean[:, 67])[0, 1] > 0.8  # relative energy keeps its shape


def test_prosody_columns_measure_what_they_say():
    rows_per_second = 40
    audio = np.concatenate([vowel(2.0, 120.0), np.zeros(SAMPLE_RATE, np.float32), vowel(2.0, 240.0)])
    features = compute_features(audio, 20, FeatureConfig(vad=False, prosody=True))
    columns = features[:, 66:]
    times = (np.arange(len(features)) + 0.5) / rows_per_second
    low, pause, high = times < 1.8, (times > 2.2) & (times < 2.8), times > 3.2
    assert columns[pause, 0].max() <= -5.0 and columns[low, 0].mean() > -1.0      # relative energy
    assert columns[high, 1].mean() - columns[low, 1].mean() > 1.5                 # F0 z: an octave up
    assert columns[low, 2].mean() > 0.8 and columns[pause, 2].max() < 0.2          # voicing
    steady = compute_features(vowel(6.0), 20, FeatureConfig(prosody=True))[:, 66 + 4]
    rate = steady[100:140].mean() * prosody.RATE_SCALE  # 2.5-3.5 s: syllables at the envelope's 4 Hz
    assert 3.3 < rate < 4.7


def test_padding_inside_the_features_equals_padded_speech_bit_for_bit(speech):
    """The flow's silence before and after the speech is added inside compute_features, without
    a padded copy of the speech: the same bits as features of the padded array."""
    config = FeatureConfig(vad=True, prosody=True, utterance_normalise=True)
    clip = speech[:8 * SAMPLE_RATE]
    before, after = 3 * 800, 22 * 800
    padded = np.concatenate([np.zeros(before, np.float32), clip, np.zeros(after, np.float32)])
    assert np.array_equal(compute_features(clip, 20, config, pad=(before, after)),
                          compute_features(padded, 20, config))


def test_long_speech_is_pitch_tracked_in_blocks_covering_every_row(monkeypatch):
    audio = np.concatenate([vowel(3.0, 110.0 + 15 * k, seed=k) for k in range(20)])  # 60 s
    times = (np.arange(len(audio) // 400) + 0.5) / 40
    whole_f0, whole_strength = prosody.pitch_track(audio, times)
    monkeypatch.setattr(prosody, "PITCH_BLOCK_SECONDS", 16.0)   # 4 blocks with 5 s overlap
    blocks = list(prosody._pitch_blocks(len(audio), 0.025))
    assert len(blocks) == 4 and blocks[0][0] == 0 and blocks[-1][1] == len(audio)
    assert all(a[1] == b[0] for a, b in zip(blocks, blocks[1:]))          # every row in one block
    assert all(low <= first and stop <= high for first, stop, low, high in blocks)
    f0, strength = prosody.pitch_track(audio, times)
    assert np.mean((f0 > 0) == (whole_f0 > 0)) > 0.97
    voiced = (f0 > 0) & (whole_f0 > 0)
    assert np.median(np.abs(12 * np.log2(f0[voiced] / whole_f0[voiced]))) < 0.1   # semitones
    assert np.abs(strength - whole_strength).mean() < 0.02


# ------------------------------------------------------------------------------ augmentation

def test_pitch_and_formant_shifts_do_what_they_say():
    audio = vowel(1.5, 150.0)
    times = np.arange(20, 130) / 100
    f0 = lambda a: np.median(prosody.pitch_track(a, times)[0])  # noqa: E731
    assert abs(12 * np.log2(f0(augment.pitch_shift(audio, 4.0)) / f0(audio)) - 4.0) < 0.5
    assert abs(12 * np.log2(f0(augment.formant_shift(audio, 1.2)) / f0(audio))) < 0.5  # pitch kept
    assert np.abs(augment.formant_shift(audio, 1.2) - audio).mean() > 0.005


def test_noise_gain_and_time_stretch():
    audio = vowel(2.0)
    noisy = augment.add_noise(audio, 10.0, np.random.default_rng(0))
    snr = 20 * np.log10(augment.speech_rms(audio) / np.std(noisy - audio))
    assert abs(snr - 10.0) < 0.5
    assert np.abs(augment.gain(audio, 40.0)).max() <= 1.0
    assert len(augment.time_stretch(audio, 1.1)) == round(len(audio) * 1.1)
    shifted, what = augment.random_augmentation(audio, np.random.default_rng(1))
    assert len(shifted) == len(audio) and np.isfinite(shifted).all() and "pitch" in what


# ------------------------------------------------------------------------------ guidance

def test_guidance_one_is_the_plain_model_and_old_models_refuse_guidance():
    from core.models.diffusion import DiffMotionV2, DiffusionConfig, sample
    from core.errors import GestureError

    values = dict(pose_dim=4, speech_dim=3, subframes=2, hidden=16, blocks=1, heads=2, window=16,
                  diffusion_steps=20)
    guided = DiffMotionV2(DiffusionConfig(**values, speech_dropout=0.2))
    plain = DiffMotionV2(DiffusionConfig(**values))
    assert "null_condition" in guided.state_dict() and "null_condition" not in plain.state_dict()
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in guided.parameters():
            p.copy_(0.3 * torch.randn(p.shape, generator=generator))
    guided.eval()
    speech = torch.randn(40, 3)
    a = sample(guided, speech, seed=1, steps=4)
    b = sample(guided, speech, seed=1, steps=4, speech_adherence=1.0)
    c = sample(guided, speech, seed=1, steps=4, speech_adherence=2.5)
    assert torch.equal(a, b) and (a - c).abs().mean() > 1e-3
    with pytest.raises(GestureError, match="speech dropout"):
        sample(plain, speech, seed=1, steps=4, speech_adherence=2.0)
    guided.train()
    loss, _ = guided.training_loss({"pose": torch.randn(3, 16, 4), "speech": torch.randn(3, 32, 3)})
    loss.backward()
    assert guided.null_condition.grad is not None  # the null condition is learned


# ------------------------------------------------------------------------------ metrics

def synthetic_take(seconds=12.0, pause=(4.0, 6.0), moving_in_pause=False, drift_cm=0.0):
    """Speech with a pause; wrists swinging with the loudness (still in the pause unless asked)."""
    audio = np.concatenate([vowel(pause[0]), np.zeros(int((pause[1] - pause[0]) * SAMPLE_RATE), np.float32),
                            vowel(seconds - pause[1], seed=1)])
    frames = int(seconds * V.EVAL_FPS)
    t = np.arange(frames) / V.EVAL_FPS
    amplitude = np.where((t >= pause[0]) & (t < pause[1]) & (not moving_in_pause), 0.0, 0.1)
    swing = np.cumsum(amplitude * np.sign(np.sin(2 * np.pi * 1.5 * t))) / V.EVAL_FPS
    wrists = np.zeros((frames, 2, 3))
    wrists[:, :, 0] = swing[:, None]
    wrists[:, :, 1] = -0.3
    hips = np.zeros((frames, 3))
    hips[:, 0] = np.linspace(0, drift_cm / 100, frames)
    return V.Take(wrists, hips, audio)


def test_pause_ratio_loudness_coupling_drift_and_diversity():
    still, busy = synthetic_take(), synthetic_take(moving_in_pause=True, drift_cm=50.0)
    reference = V.Reference([still])
    calm = V.summarise([[still]], reference)
    other = synthetic_take(moving_in_pause=True)
    other.wrists[..., 2] += 0.05  # another seed: 5 cm further forward
    restless = V.summarise([[busy, other]], reference)
    assert calm["pause_ratio"] < 0.1 and restless["pause_ratio"] > 0.9
    assert calm["loudness_r"] > 0.5 and calm["loudness_r"] > restless["loudness_r"] + 0.2
    assert calm["jerk_ratio"] == pytest.approx(1.0) and calm["hellinger"] == pytest.approx(0.0)
    assert restless["drift_worst"] == pytest.approx(50.0, abs=0.5) and calm["drift"] == 0.0
    assert restless["diversity"] == pytest.approx(5.0) and np.isnan(calm["diversity"])  # one take: no pairs


def test_take_of_measures_wrists_in_the_hips_frame():
    from core.motion.motion import Motion
    from core.motion.zeggs import zeggs_upper9_skeleton

    skeleton = zeggs_upper9_skeleton()
    frames = 40
    rotations = np.zeros((frames, skeleton.num_joints, 3))
    rotations[:, 0, 1] = np.linspace(0, np.pi, frames)  # the body turns; arms fixed relative to hips
    root = np.zeros((frames, 3))
    root[:, 0] = np.linspace(0, 1, frames)
    take = V.take_of(Motion(skeleton, rotations, root, 30.0), np.zeros(int(frames / 30 * SAMPLE_RATE), np.float32))
    assert np.abs(V.wrist_speed(take)).max() < 1e-9
    assert V.hips_drift(take) == pytest.approx(100.0, abs=1e-6)


def test_voices_style_styles_every_clip_with_each_reference_at_the_plain_rows_seeds(tmp_path, monkeypatch):
    import argparse

    from core.speech.audio import n_frames
    from core.motion.bvh import write_bvh
    from core.motion.motion import Motion
    from core.motion.zeggs import zeggs_upper9_skeleton

    skeleton = zeggs_upper9_skeleton()
    paths = []
    for name, frames in (("calm", 40), ("lively", 60)):
        path = tmp_path / f"{name}.bvh"
        write_bvh(path, Motion(skeleton, np.zeros((frames, skeleton.num_joints, 3)), np.zeros((frames, 3)), 30.0))
        paths.append(str(path))
    parser = argparse.ArgumentParser()
    V.add_arguments(parser)
    args = parser.parse_args(["--voices-style", *paths, "--voices-style-strength", "0.5", "--voices-seeds", "2"])

    class Recording:
        """A generator whose right forearm swings ten times wider when it is given a style."""
        def __init__(self):
            self.calls = []

        def generate(self, audio, seed=0, style=None, style_strength=1.0):
            self.calls.append((seed, None if style is None else style.num_frames, style_strength))
            frames = n_frames(len(audio), V.EVAL_FPS)
            rotations = np.zeros((frames, skeleton.num_joints, 3))
            swing = 0.5 if style is not None else 0.05
            rotations[:, skeleton.names.index("RightForeArm"), 2] = swing * np.sin(np.arange(frames) / 3)
            return [Motion(skeleton, rotations, np.zeros((frames, 3)), V.EVAL_FPS)]

    clips = [("a", vowel(3.0), vowel(3.0)), ("b", vowel(2.0, seed=1), vowel(2.0, seed=1))]
    generator = Recording()
    # the pipeline's generate() replaced by the recording's own
    monkeypatch.setattr(V, "generate", lambda generator, audio, **options: generator.generate(audio, **options))
    plain, _ = V.generate_takes(generator, clips, args.voices_seeds)
    reference = V.Reference([take for takes in plain for take in takes])
    plain_seeds = [seed for seed, _, _ in generator.calls]
    row = V.styled_row(generator, clips, V.style_references(args.voices_style), args, reference, {})
    styled_calls = generator.calls[len(plain_seeds):]
    # the same clips and seeds as the plain row, with each reference in turn, at the asked strength
    assert [seed for seed, _, _ in styled_calls] == plain_seeds * 2
    assert [frames for _, frames, _ in styled_calls] == [40] * 4 + [60] * 4
    assert {strength for _, _, strength in styled_calls} == {0.5}
    # the row measures the styled takes
    plain_row = V.summarise(plain, reference)
    assert row["speed"] == pytest.approx(10 * plain_row["speed"], rel=0.05)
    results = [V.SystemResult("flow", rows={"unseen voices": plain_row, V.STYLED: row},
                              voices=[("a", plain_row)])]
    lines = V.section(args, V.real_rows(reference), results, [])
    assert any(line.startswith(f"| flow | {V.STYLED} |") for line in lines)
    assert any("`calm`, `lively` in turn" in line for line in lines)


def test_section_replaces_only_itself(tmp_path):
    report = tmp_path / "EVALUATION.md"
    report.write_text("# Report\n\nvalidation tables\n")
    V.replace_section(report, [V.BEGIN, "first", V.END])
    V.replace_section(report, [V.BEGIN, "second", V.END])
    text = report.read_text()
    assert text.startswith("# Report\n\nvalidation tables") and "second" in text and "first" not in text
    assert V.current_section(report) == [V.BEGIN, "second", V.END]


# ------------------------------------------------------------------------------ root encoding

def test_offset_root_encoding_round_trips_and_cannot_drift():
    from core.motion.motion import Motion
    from core.models.representation import PoseEncoding
    from core.motion.zeggs import zeggs_upper9_skeleton

    skeleton = zeggs_upper9_skeleton()
    rng = np.random.default_rng(0)
    frames = 200
    rotations = 0.1 * rng.normal(size=(frames, skeleton.num_joints, 3))
    root = np.zeros((frames, 3))
    root[:, 1] = 0.9
    root[:, [0, 2]] = 0.05 * np.sin(np.arange(frames)[:, None] / 15.0 + np.array([0.0, 1.0]))
    motion = Motion(skeleton, rotations, root + [0.3, 0.0, -0.2], 20.0)
    offset = PoseEncoding(skeleton, 20.0, root="offset").fit([motion])
    back = offset.decode(offset.encode(motion))
    assert np.allclose(back.rotations, motion.rotations, atol=1e-6)
    stood = root.copy()
    stood[:, [0, 2]] -= root[:, [0, 2]].mean(axis=0)
    assert np.allclose(back.root_positions, stood, atol=1e-6)  # relative to where it stood
    restored = PoseEncoding.from_dict(offset.to_dict())
    assert restored.root == "offset" and offset.to_dict()["layout"].startswith("root_xz_offset")
    # a constant bias in every generated frame: velocities integrate it, offsets do not
    velocity = PoseEncoding(skeleton, 20.0).fit([motion])
    for encoding, bounded in ((offset, True), (velocity, False)):
        values = encoding.encode(motion)
        values[:, :2] += 0.5  # half a standard deviation too far, every frame
        drift = np.linalg.norm(encoding.decode(values).root_positions[:, [0, 2]], axis=1).max()
        assert (drift < 0.1) == bounded
    old = velocity.to_dict()
    assert old["layout"] == "root_vxz_heading,root_y,expmap_from_reference"  # what older checkpoints store
    assert PoseEncoding.from_dict(old).root == "velocity"
