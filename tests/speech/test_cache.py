"""The speech cache: a new seed, style or energy on the same speech does not compute its features
again (counted calls, not time); other audio or other settings do."""
import numpy as np
import pytest
import soundfile as sf

from core.paths import REPO
from core.speech import cache, features, vad
from core.speech.cache import SpeechCache
from core.speech.features import FeatureConfig, compute_features


def test_the_same_samples_and_settings_compute_once_and_hand_out_copies():
    store, calls = SpeechCache(), []

    def compute():
        calls.append(1)
        return np.arange(5.0)

    audio = np.ones(100, np.float32)
    first = store.get(audio, {"fps": 20}, compute)
    first[0] = 99.0   # a caller's change in place stays its own
    second = store.get(audio.copy(), {"fps": 20}, compute)
    assert len(calls) == 1 and second[0] == 0.0
    store.get(audio, {"fps": 30}, compute)            # other settings
    changed = audio.copy()
    changed[50] = 0.5
    store.get(changed, {"fps": 20}, compute)          # other samples
    store.get(audio[:99], {"fps": 20}, compute)       # fewer samples
    assert len(calls) == 4
    assert (store.computed, store.reused) == (4, 1)


def test_the_oldest_entries_and_those_over_the_memory_bound_go():
    store = SpeechCache(entries=2, max_bytes=1000)
    calls = []

    def compute(size):
        return lambda: calls.append(size) or np.zeros(size, np.uint8)

    a, b, c = (np.full(10, value, np.float32) for value in (1, 2, 3))
    store.get(a, {}, compute(10))
    store.get(b, {}, compute(10))
    store.get(c, {}, compute(10))     # a goes
    store.get(b, {}, compute(10))
    store.get(a, {}, compute(10))
    assert calls == [10, 10, 10, 10]
    big = np.full(10, 4, np.float32)
    store.get(big, {}, compute(2000))  # larger than the bound: returned, not kept
    store.get(big, {}, compute(2000))
    assert calls[-2:] == [2000, 2000]


@pytest.fixture()
def counted(monkeypatch):
    """Counts the log-mel feature computations and the rhythm's VAD passes; empty caches."""
    counts = {"features": 0, "vad": 0}
    logmel, probability = features._logmel_features, vad._probability

    def count_features(*args, **kwargs):
        counts["features"] += 1
        return logmel(*args, **kwargs)

    def count_vad(*args, **kwargs):
        counts["vad"] += 1
        return probability(*args, **kwargs)

    monkeypatch.setattr(features, "_logmel_features", count_features)
    monkeypatch.setattr(vad, "_probability", count_vad)
    monkeypatch.setattr(features, "FEATURES", SpeechCache())
    monkeypatch.setattr(vad, "PROBABILITIES", SpeechCache())
    return counts


def test_compute_features_is_computed_again_only_for_other_audio_or_settings(counted):
    audio = np.random.default_rng(0).normal(0, 0.1, 16000).astype(np.float32)
    config = FeatureConfig()
    a = compute_features(audio, 20.0, config)
    b = compute_features(audio.copy(), 20.0, config)
    assert counted["features"] == 1 and np.array_equal(a, b)
    compute_features(audio, 30.0, config)
    compute_features(audio, 20.0, FeatureConfig(n_mels=32))
    compute_features(audio, 20.0, config, pad=(320, 0))
    louder = audio * 2
    compute_features(louder, 20.0, config)
    assert counted["features"] == 5
    timings = {}
    compute_features(audio, 20.0, config, timings=timings)   # a measurement computes
    assert counted["features"] == 6 and timings


@pytest.fixture(scope="module")
def generators():
    from core.models.generator import load_generator

    return {kind: load_generator(kind) for kind in ("diffusion", "flow")}


@pytest.mark.parametrize("kind", ["diffusion", "flow"])
def test_a_new_seed_style_or_energy_reuses_the_speech_features(generators, counted, kind):
    from core.pipeline.generate import generate, generate_takes
    from core.speech.audio import load_audio

    generator = generators[kind]
    speech = load_audio(REPO / "assets" / "speech_sample.wav")[:4 * 16000]
    first = generate(generator, speech.copy(), seed=0)[0]
    assert counted["features"] == 1
    vad_passes = counted["vad"]
    again = generate(generator, speech.copy(), seed=0)[0]
    assert np.array_equal(first.rotations, again.rotations)   # the cached features: the same bits
    generate(generator, speech.copy(), seed=5)
    generate(generator, speech.copy(), seed=5, energy=0.3)
    generate_takes(generator, speech.copy(), seed=2, takes=2)
    generate(generator, speech.copy(), seed=1, style=first.slice(0, 60), style_strength=0.5)
    assert counted["features"] == 1
    assert counted["vad"] == vad_passes   # nor the rhythm's voice activity
    other = speech.copy()
    other[:1600] = 0.0
    generate(generator, other, seed=0)
    assert counted["features"] == 2
