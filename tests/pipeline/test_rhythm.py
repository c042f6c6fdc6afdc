"""core.pipeline.rhythm: the hands calm in the speech's pauses and move more on loud speech, both generators."""
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO
from core.speech.audio import SAMPLE_RATE, load_audio
from core.errors import ArgumentError

pytest.importorskip("silero_vad", reason="needs silero-vad==6.2.3 (requirements/common.txt)")
pytest.importorskip("parselmouth", reason="needs praat-parselmouth==0.4.7 (requirements/common.txt)")

from core.pipeline import rhythm  # noqa: E402
from core.models.generator import load_generator  # noqa: E402
from core.motion.skeleton import fk  # noqa: E402
from core.pipeline.generate import generate

FPS = 20.0
PAUSE = (5.0, 6.5)   # seconds of the test speech: a silence cut into the bundled TTS sample


@pytest.fixture(scope="module")
def speech_with_pause():
    """The demo speech with 1.5 s of silence (room-tone level noise) inserted at 5 s."""
    audio = load_audio(REPO / "assets" / "speech_sample.wav")
    cut = int(PAUSE[0] * SAMPLE_RATE)
    gap = np.random.default_rng(0).normal(0, 1e-4, int((PAUSE[1] - PAUSE[0]) * SAMPLE_RATE)).astype(np.float32)
    return np.concatenate([audio[:cut], gap, audio[cut:]])


def test_pause_weights_hold_through_pauses_and_release_before_speech():
    speech = np.ones(100, bool)
    speech[40:60] = False       # a 1 s pause at 20 fps
    speech[80:84] = False       # 0.2 s: a gap inside a phrase, no hold
    w = rhythm.pause_weights(speech, FPS)
    assert w[45] > 0.95 and w[30] < 0.01 and w[70] < 0.01
    assert w[80:84].max() < 0.01
    lead = int(round(rhythm.ANTICIPATION_S * FPS))
    assert w[60 - lead] < 0.6 < w[60 - lead - 3]     # the hold ends before speech resumes
    assert np.abs(np.diff(w)).max() < 0.35           # smooth ramps, no velocity step


def test_gain_is_one_when_off_and_redistributes_loudness_over_the_speech():
    pause = np.zeros(50)
    pause[20:30] = 1.0
    loudness = np.linspace(-1.0, 1.0, 50)
    speech = rhythm.SpeechRhythm(pause, loudness)
    assert np.array_equal(speech.gain(0.0, 0.0), np.ones(50))
    gain = speech.gain(1.0, 0.5)
    assert gain[20:30].max() == 0.0
    speaking = pause < 0.5
    assert gain[speaking].mean() == pytest.approx(1.0)
    assert np.all(np.diff(gain[speaking][:19]) > 0)   # louder -> more motion


def test_a_quiet_aside_nearly_stills_the_gestures():
    loudness = np.zeros(60)
    loudness[40:] = -1.5                              # 15 dB below the speech level, no pause
    gain = rhythm.SpeechRhythm(np.zeros(60), loudness).gain(1.0, 1.0)
    assert gain[40:].max() < 0.35 * gain[:40].min()   # real speakers all but hold still on quiet asides


def _one_pause(frames=140, pause=(40, 80)):   # 2 s at 20 fps
    speech = np.ones(frames, bool)
    speech[pause[0]:pause[1]] = False
    return rhythm.pause_weights(speech, FPS)


def test_the_hold_clock_slows_in_a_pause_and_catches_up_before_speech_is_under_way():
    weights = _one_pause()
    clock = rhythm.hold_clock(weights, FPS, rhythm.HOLD)
    rate = np.diff(clock)
    assert np.all(rate > 0)                                          # time never runs backwards
    assert rate[43:60].max() < 1.01 - rhythm.HOLD                    # held in the pause
    assert rate[25:35].min() > 0.999                                 # speaking before it: plain time
    assert rate[70:85].max() > 2.0                                   # the move out of the hold
    assert np.abs(clock[100:] - np.arange(100, 140)).max() < 1e-9      # back in step once speech is under way
    assert rhythm.SpeechRhythm(weights, np.zeros(140)).clock(0.0, FPS) is None   # no calm, no hold
    # in a long silence the posture relaxes after HOLD_S: still, but not frozen for seconds
    long_rate = np.diff(rhythm.hold_clock(_one_pause(frames=200, pause=(20, 120)), FPS, rhythm.HOLD))
    assert long_rate[25:45].max() < 1.01 - rhythm.HOLD and long_rate[90:100].min() > 0.5
    # a pause that runs to the end of the clip has no next phrase: the clock stays behind
    tail = rhythm.hold_clock(_one_pause(pause=(100, 140)), FPS, rhythm.HOLD)
    assert np.all(np.diff(tail) > 0) and tail[-1] < 110


def test_a_held_posture_is_still_in_the_pause_and_the_same_while_speaking():
    weights = _one_pause()
    t = np.arange(140) / FPS
    poses = np.stack([np.sin(2 * np.pi * 0.3 * t), np.sin(2 * np.pi * 2.0 * t)], axis=1)  # slow drift + gestures
    speech = rhythm.SpeechRhythm(weights, np.zeros(140))
    calm_only = rhythm.apply_rhythm(poses, speech.gain(1.0, 0.0), FPS)
    mapped = speech.map(1.0, 0.0, FPS)
    held = rhythm.apply_rhythm(poses, mapped.gain, FPS, mapped.clock)
    inside = slice(43, 60)
    drift, hold = (np.abs(np.diff(x[inside], axis=0)).mean() for x in (calm_only, held))
    assert hold < 0.25 * drift                       # a tenth of the drift, plus the gain ramps
    assert np.array_equal(held[:30], calm_only[:30]) and np.allclose(held[100:], calm_only[100:], atol=1e-12)
    # the differentiable decoder of the style guidance applies the same map
    import torch
    from core.pipeline.style import PoseDecoder
    generator = load_generator("diffusion")
    decoder = PoseDecoder(generator.encoding, FPS, rhythm=mapped)
    x = torch.as_tensor(np.random.default_rng(0).normal(size=(1, 140, 4)))
    expected = rhythm.apply_rhythm(x.numpy(), mapped.gain, FPS, mapped.clock)
    np.testing.assert_allclose(decoder.smooth(x).numpy(), expected, atol=1e-9)


def test_loudness_windows_block_by_block_equal_one_pass():
    """Hours of speech are measured a block of frames at a time; blocks must not change the result."""
    audio = np.random.default_rng(0).normal(0, 0.1, 7 * SAMPLE_RATE).astype(np.float32)
    times = (np.arange(140) + 0.5) / 20
    one_pass = rhythm._window_energy(audio, times, block=len(times))
    np.testing.assert_allclose(rhythm._window_energy(audio, times, block=9), one_pass, rtol=1e-9)
    np.testing.assert_allclose(one_pass[10:-10], 0.01, rtol=0.2)   # about the noise's mean square


def test_features_give_the_same_rhythm_as_the_audio(speech_with_pause):
    generator = load_generator("diffusion")
    features = generator.speech_features(speech_with_pause).numpy()
    frames = len(features) // generator.feature_config.subframes
    from_features = rhythm.rhythm_from_features(features, generator.feature_config, generator.fps, frames)
    from_audio = rhythm.rhythm_from_audio(speech_with_pause, generator.fps, frames)
    assert np.mean(np.abs(from_features.pause - from_audio.pause) < 0.2) > 0.95
    assert np.corrcoef(from_features.loudness, from_audio.loudness)[0, 1] > 0.9
    middle = int(np.mean(PAUSE) * generator.fps)
    assert from_features.pause[middle] > 0.95 and from_audio.pause[middle] > 0.95


def _wrist_speed(motion):
    positions, _ = fk(motion)
    names = motion.skeleton.names
    wrists = positions[:, [names.index("RightHand"), names.index("LeftHand")]]
    return np.linalg.norm(np.diff(wrists, axis=0), axis=-1).mean(axis=1) * motion.fps


@pytest.mark.parametrize("kind", ["diffusion", "flow"])
def test_hands_calm_in_the_pause_and_off_is_the_plain_model(kind, speech_with_pause):
    generator = load_generator(kind)
    plain = generate(generator, speech_with_pause, seed=3, pause_calm=0.0, emphasis=0.0)[0]
    calm = generate(generator, speech_with_pause, seed=3)[0]           # the defaults: calm 1, emphasis 1
    again = generate(generator, speech_with_pause, seed=3, pause_calm=0.0, emphasis=0.0)[0]
    assert np.array_equal(plain.rotations, again.rotations)
    fps = generator.fps
    inside = slice(int((PAUSE[0] + 0.3) * fps), int((PAUSE[1] - 0.3) * fps))
    plain_speed, calm_speed = _wrist_speed(plain), _wrist_speed(calm)
    speaking = np.ones(len(plain_speed), bool)
    speaking[int((PAUSE[0] - 0.5) * fps):int((PAUSE[1] + 0.5) * fps)] = False
    speaking[int(13 * fps):] = False     # the sample's last words and trailing silence
    # what is left in the pause is the slow component, a hold drifting toward where the next
    # phrase starts; a model that already rests there keeps its rest, one that does not is calmed
    assert calm_speed[inside].mean() < 0.25 * calm_speed[speaking].mean()
    assert calm_speed[inside].mean() < max(0.65 * plain_speed[inside].mean(), 0.15 * plain_speed[speaking].mean())
    # while speaking the motion keeps its size (emphasis moves it around, it does not shrink it)
    ratio = calm_speed[speaking].mean() / plain_speed[speaking].mean()
    assert 0.8 < ratio < 1.3


def test_settings_are_checked():
    generator = load_generator("diffusion")
    audio = np.zeros(SAMPLE_RATE, np.float32)
    for option, value in (("pause_calm", 1.5), ("pause_calm", -0.1), ("emphasis", float("nan")), ("emphasis", 3)):
        with pytest.raises(ArgumentError, match=option.replace("_", " ")):
            generate(generator, audio, **{option: value})


def test_cli_refuses_out_of_range_settings(tmp_path):
    result = subprocess.run([sys.executable, "-m", "core", "generate", "--audio", str(REPO / "assets" / "speech_sample.wav"),
                             "--out", str(tmp_path / "x.bvh"), "--pause-calm", "2"],
                            cwd=REPO, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "--pause-calm" in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "x.bvh").exists()
