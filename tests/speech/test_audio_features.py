"""Audio loading (formats, rates, bad input, long input) and frame-aligned speech features."""
import tracemalloc

import numpy as np
import pytest
import soundfile as sf
from scipy.signal import resample_poly

from conftest import shared_path
from core.speech.audio import SAMPLE_RATE, load_audio, n_frames
from core.errors import AudioError
from core.speech.features import (
    FeatureConfig,
    FeatureError,
    cache_dir,
    compute_features,
    features_for_file,
    frame_centres,
)


def speechlike(seconds, rate, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * rate)) / rate
    envelope = 0.5 + 0.5 * np.sin(2 * np.pi * 3 * t)
    return (0.3 * envelope * np.sin(2 * np.pi * 180 * t) + 0.02 * rng.normal(size=t.size)).astype(np.float32)


def test_n_frames_definition():
    assert n_frames(16000, 20) == 20
    assert n_frames(1101333, 20) == 1377  # 067: 68.833 s
    assert n_frames(0, 20) == 0
    assert n_frames(399, 20) == 0 and n_frames(401, 20) == 1
    assert n_frames(400, 20) == 0 and n_frames(1200, 20) == 2  # Python round: half to even


@pytest.mark.parametrize("rate,channels,fmt", [(44100, 2, "WAV"), (48000, 1, "FLAC"), (22050, 1, "OGG"),
                                               (16000, 1, "WAV"), (8000, 2, "WAV"), (44100, 1, "MP3")])
def test_load_audio_any_rate_and_channels_equals_one_shot_resampling(tmp_path, rate, channels, fmt):
    mono = speechlike(3.3, rate)
    data = np.stack([mono, 0.5 * mono], axis=1) if channels == 2 else mono
    path = tmp_path / f"speech.{fmt.lower()}"
    sf.write(path, data, rate, format=fmt)
    audio = load_audio(path)
    assert audio.dtype == np.float32 and audio.ndim == 1
    if fmt == "MP3":  # lossy: the decoder's output is the reference
        assert len(audio) == int(np.ceil(len(sf.read(path)[0]) * SAMPLE_RATE / rate))
        return
    decoded, _ = sf.read(path, dtype="float32", always_2d=True)
    reference = decoded.mean(axis=1)
    if rate != SAMPLE_RATE:
        from math import gcd
        g = gcd(rate, SAMPLE_RATE)
        reference = resample_poly(reference.astype(np.float64), SAMPLE_RATE // g, rate // g)
    assert len(audio) == len(reference)
    np.testing.assert_allclose(audio, reference, atol=1e-5)
    assert load_audio(path.read_bytes()).shape == audio.shape


def test_block_resampling_is_seamless_across_blocks(tmp_path, monkeypatch):
    import core.speech.audio as audio_module

    monkeypatch.setattr(audio_module, "_BLOCK_SECONDS", 1)  # many block borders in a short file
    mono = speechlike(5.7, 44100, seed=1)
    path = tmp_path / "blocks.wav"
    sf.write(path, mono, 44100, subtype="FLOAT")
    reference = resample_poly(mono.astype(np.float64), 160, 441)
    np.testing.assert_allclose(load_audio(path), reference, atol=1e-6)


def test_bad_audio_raises_audio_error(tmp_path):
    with pytest.raises(AudioError, match="not found"):
        load_audio(tmp_path / "missing.wav")
    garbage = tmp_path / "garbage.wav"
    garbage.write_bytes(b"RIFF nonsense" * 10)
    with pytest.raises(AudioError, match="cannot read"):
        load_audio(garbage)
    with pytest.raises(AudioError, match="cannot read"):
        load_audio(b"\x00" * 100)
    empty = tmp_path / "empty.wav"
    sf.write(empty, np.zeros(0, np.float32), 16000)
    with pytest.raises(AudioError, match="no audio samples"):
        load_audio(empty)
    nan = tmp_path / "nan.wav"
    values = speechlike(1.0, 16000)
    values[100] = np.nan
    sf.write(nan, values, 16000, subtype="FLOAT")
    with pytest.raises(AudioError, match="NaN"):
        load_audio(nan)
    with pytest.raises(AudioError, match="minutes long"):
        load_audio(nan, max_seconds=0.5)


def test_silence_is_valid_and_gives_finite_features(tmp_path):
    path = tmp_path / "silence.wav"
    sf.write(path, np.zeros(16000 * 2, np.float32), 16000)
    audio = load_audio(path)
    assert np.all(audio == 0)
    features = compute_features(audio, 20)
    assert features.shape == (40 * 2, FeatureConfig().dim)
    assert np.isfinite(features).all()


def test_thirty_minute_input_with_bounded_memory(tmp_path):
    seconds = 30 * 60
    rate = 8000
    path = tmp_path / "long.wav"
    with sf.SoundFile(path, "w", rate, 1, subtype="PCM_16") as handle:
        block = speechlike(60, rate)
        for _ in range(seconds // 60):
            handle.write(block)
    tracemalloc.start()
    audio = load_audio(path)
    _, peak_load = tracemalloc.get_traced_memory()
    output_bytes = audio.nbytes
    tracemalloc.reset_peak()
    features = compute_features(audio, 20)
    _, peak_features = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert len(audio) == seconds * SAMPLE_RATE
    assert features.shape[0] == n_frames(len(audio), 20) * 2
    # the result itself is 115 MB; reading and resampling in blocks adds only a small margin
    assert peak_load < 1.5 * output_bytes
    assert peak_features < output_bytes + features.nbytes + 100 * 2**20


@pytest.mark.parametrize("samples", [1, 399, 400, 401, 16000, 16123, 33333])
@pytest.mark.parametrize("fps,subframes", [(20, 2), (20, 1), (30, 3), (25, 4)])
def test_feature_rows_equal_n_frames_times_subframes(samples, fps, subframes):
    audio = speechlike(samples / 16000 + 1e-9, 16000)[:samples]
    config = FeatureConfig(subframes=subframes)
    features = compute_features(audio, fps, config)
    assert features.shape == (n_frames(samples, fps) * subframes, config.dim)
    assert features.dtype == np.float32 and np.isfinite(features).all()


def test_features_are_aligned_to_motion_frames():
    """A click at time s lands in the row whose interval contains s, for any fps."""
    for fps, subframes in [(20, 2), (30, 1)]:
        config = FeatureConfig(subframes=subframes, win_length=400, loudness_normalise=False)
        rows_per_second = fps * subframes
        audio = np.zeros(16000 * 3, np.float32)
        click_time = 1.2345
        audio[int(click_time * 16000):int(click_time * 16000) + 40] = 0.9
        features = compute_features(audio, fps, config)
        energy = features[:, config.n_mels]
        row = int(np.argmax(energy))
        assert row == int(click_time * rows_per_second)
        centre = frame_centres(len(features), fps, subframes)[row]
        assert abs(centre - click_time) <= 0.5 / rows_per_second


def test_loudness_normalisation_removes_gain_differences():
    audio = speechlike(4.0, 16000)
    loud = compute_features(audio, 20)
    quiet = compute_features(audio * 0.2, 20)
    np.testing.assert_allclose(loud, quiet, atol=1e-3)
    raw = FeatureConfig(loudness_normalise=False)
    assert np.abs(compute_features(audio, 20, raw) - compute_features(audio * 0.2, 20, raw)).max() > 1.0


def test_feature_cache_keyed_by_content_and_config(tmp_path):
    wav = tmp_path / "a.wav"
    sf.write(wav, speechlike(2.0, 16000), 16000)
    cache = tmp_path / "cache"
    first = features_for_file(wav, 20, FeatureConfig(), cache=cache)
    entries = list(cache_dir(cache).glob("*.npy"))
    assert len(entries) == 1
    again = features_for_file(wav, 20, FeatureConfig(), cache=cache)
    np.testing.assert_array_equal(first, again)
    features_for_file(wav, 20, FeatureConfig(n_mels=40), cache=cache)
    assert len(list(cache_dir(cache).glob("*.npy"))) == 2
    sf.write(wav, speechlike(2.0, 16000, seed=9), 16000)  # same name, new content
    changed = features_for_file(wav, 20, FeatureConfig(), cache=cache)
    assert len(list(cache_dir(cache).glob("*.npy"))) == 3
    assert not np.array_equal(changed, first)
    # a cached entry is what computing gives
    np.testing.assert_array_equal(changed, compute_features(load_audio(wav), 20, FeatureConfig()))


def test_cache_location_default_is_outside_the_repository(monkeypatch, tmp_path):
    monkeypatch.delenv("GESTURE_ADDON_CACHE", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert cache_dir() == tmp_path / ".cache" / "gesture_addon" / "features"
    monkeypatch.setenv("GESTURE_ADDON_CACHE", str(tmp_path / "elsewhere"))
    assert cache_dir() == tmp_path / "elsewhere" / "features"


def test_wavlm_missing_folder_is_a_clear_error(tmp_path):
    config = FeatureConfig(kind="wavlm", wavlm_path=str(tmp_path / "no-such-model"))
    with pytest.raises(FeatureError, match="no-such-model"):
        compute_features(np.zeros(16000, np.float32), 20, config)
    with pytest.raises(FeatureError, match="wavlm_path"):
        compute_features(np.zeros(16000, np.float32), 20, FeatureConfig(kind="wavlm"))


def test_wavlm_tiny_random_model_is_aligned(tmp_path):
    transformers = pytest.importorskip("transformers")
    import torch

    torch.manual_seed(0)
    config = transformers.WavLMConfig(hidden_size=16, num_hidden_layers=2, num_attention_heads=2,
                                      intermediate_size=32, conv_dim=(16, 16, 16, 16, 16, 16, 16),
                                      num_buckets=32, max_bucket_distance=100)
    transformers.WavLMModel(config).save_pretrained(tmp_path / "tiny-wavlm")
    features_config = FeatureConfig(kind="wavlm", wavlm_path=str(tmp_path / "tiny-wavlm"), subframes=2,
                                    wavlm_chunk_seconds=1.0)
    for samples in (16000, 40123):
        audio = speechlike(samples / 16000 + 1e-9, 16000)[:samples]
        features = compute_features(audio, 20, features_config)
        assert features.shape == (n_frames(samples, 20) * 2, 16)
        assert np.isfinite(features).all()
    path = str(tmp_path / "tiny-wavlm")
    mean = compute_features(audio, 20, FeatureConfig(kind="wavlm", wavlm_path=path, wavlm_layer="mean"))
    assert mean.shape == (n_frames(len(audio), 20) * 2, 16)
    # a layer-weighted sum: equal weights over the 3 hidden states are the mean
    weighted = compute_features(audio, 20, FeatureConfig(kind="wavlm", wavlm_path=path, wavlm_layer=[1, 1, 1]))
    np.testing.assert_allclose(weighted, mean, atol=1e-5)
    last = compute_features(audio, 20, FeatureConfig(kind="wavlm", wavlm_path=path, wavlm_layer=[0, 0, 2]))
    np.testing.assert_allclose(last, compute_features(audio, 20, FeatureConfig(kind="wavlm", wavlm_path=path)),
                               atol=1e-5)


def test_shared_wavs_have_motion_length():
    for name, frames60 in [("001_Neutral_0_x_1_0", 7286), ("003_Neutral_2_x_1_0", 7799)]:
        audio = load_audio(shared_path("zeggs_upper9", name + ".wav"))
        assert n_frames(len(audio), 20) == round(frames60 / 3)


def test_optional_pitch_channels_find_f0_and_voicing():
    config = FeatureConfig(pitch=True)
    assert config.dim == FeatureConfig().dim + 2
    t = np.arange(32000) / 16000
    for f0 in (110.0, 180.0, 260.0):
        voiced = sum(np.sin(2 * np.pi * f0 * h * t) / h for h in range(1, 6)).astype(np.float32) * 0.2
        features = compute_features(voiced, 20, config)
        voicing, log_f0 = features[:, config.n_mels + 1], features[:, config.n_mels + 2]
        inner = slice(4, -4)  # away from the zero padding at the ends
        assert (voicing[inner] > 0.9).all()
        np.testing.assert_allclose(np.exp(log_f0[inner]), f0, rtol=0.02)
    noise = (0.2 * np.random.default_rng(0).normal(size=32000)).astype(np.float32)
    features = compute_features(noise, 20, config)
    assert np.median(features[:, config.n_mels + 1]) < 0.3
    silent = compute_features(np.zeros(16000, np.float32), 20, config)
    assert np.isfinite(silent).all() and (silent[:, config.n_mels + 1:config.n_mels + 3] == 0).all()
    # the default (shipped) features are unchanged by the option's existence
    assert FeatureConfig.from_dict({k: v for k, v in FeatureConfig().to_dict().items() if k != "pitch"}).pitch is False


def test_a_few_samples_of_silence_more_change_no_feature_row():
    """A sound strip covers whole scene frames, so the add-on hands over the speech with up to
    half a frame of silence more (or less) than the file: every row the two share is the same
    (speech files end in a pause; Praat's frames do not move with the length)."""
    from core.speech.audio import over_frames

    from core.paths import REPO

    speech = load_audio(REPO / "assets" / "speech_sample.wav")   # ends in a pause, as speech files do
    strip = over_frames(speech, 30.0)
    assert len(strip) == round(n_frames(len(speech), 30.0) / 30.0 * SAMPLE_RATE) != len(speech)
    config = FeatureConfig(vad=True, prosody=True, utterance_normalise=True, loudness_normalise=True)
    for longer in (strip, np.concatenate([speech, np.zeros(186, np.float32)])):
        a, b = compute_features(speech, 20, config), compute_features(longer, 20, config)
        rows = min(len(a), len(b)) - 2 * config.subframes   # the last frame may see the padding
        np.testing.assert_allclose(a[:rows], b[:rows], rtol=0, atol=1e-5)   # float32 sums of more rows
