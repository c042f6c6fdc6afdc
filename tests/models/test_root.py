"""Where the generated speaker stands: core.models.representation.settle_root and the CLI's hips."""
import numpy as np
import pytest

from conftest import shared_path
from core.motion.bvh import read_bvh
from core.commands.cli import main
from core.motion.motion import Motion
from core.models.representation import ROOT_SWAY_KNEE, ROOT_SWAY_LIMIT, settle_root
from core.motion.zeggs import zeggs_upper9_skeleton


def test_settle_root_keeps_weight_shifts_and_removes_wander_and_lunges():
    fps, frames = 20.0, 1200
    t = np.arange(frames) / fps
    shift = 0.08 * np.sin(2 * np.pi * t / 5.0)                        # weight shifts, 5 s period
    wander = np.stack([0.6 * t / t[-1], 0.3 * np.sin(2 * np.pi * t / 60.0)], axis=1)  # walks off slowly
    lunge = 0.4 * np.exp(-0.5 * ((t - 30.0) / 0.3) ** 2)               # 40 cm out and back in a second
    root = np.zeros((frames, 3))
    root[:, 0] = shift + wander[:, 0] + lunge
    root[:, 2] = wander[:, 1]
    root[:, 1] = 0.9 + 0.01 * np.sin(t)
    skeleton = zeggs_upper9_skeleton()
    rotations = 0.1 * np.random.default_rng(0).normal(size=(frames, skeleton.num_joints, 3))
    settled = settle_root(Motion(skeleton, rotations, root, fps), start_xz=(0.5, -0.2))
    xz = settled.root_positions[:, [0, 2]] - [0.5, -0.2]
    assert np.linalg.norm(xz, axis=1).max() < ROOT_SWAY_LIMIT
    assert np.linalg.norm(xz - xz[0], axis=1).max() < 2 * ROOT_SWAY_LIMIT
    away = np.abs(t - 30.0) > 8.0            # the weight shifts away from the lunge are kept
    inner = slice(200, frames - 200)         # (the running centre is one-sided at the ends)
    kept = away[inner]
    assert np.abs(xz[inner, 0][kept] - shift[inner][kept]).max() < 0.02
    assert np.abs(xz[inner, 1]).max() < 0.03                        # a tenth of the slow wander is left
    assert ROOT_SWAY_KNEE < np.abs(xz[:, 0]).max()                  # the lunge is there, bounded
    assert np.array_equal(settled.rotations, rotations)
    assert np.array_equal(settled.root_positions[:, 1], root[:, 1])


def test_settle_root_keeps_a_slow_sway_and_takes_out_a_jitter_no_real_hips_show():
    """Real hips shift weight slowly (a swaying take's speed lies below 0.5 Hz); the models' root
    channel also moves at 1-4 Hz, which settle_root takes out and the slow sway keeps."""
    fps, frames = 20.0, 800
    t = np.arange(frames) / fps
    sway, jitter = 0.05 * np.sin(2 * np.pi * 0.3 * t), 0.02 * np.sin(2 * np.pi * 3.0 * t)
    root = np.zeros((frames, 3))
    root[:, 0], root[:, 1] = sway + jitter, 0.9
    skeleton = zeggs_upper9_skeleton()
    settled = settle_root(Motion(skeleton, np.zeros((frames, skeleton.num_joints, 3)), root, fps))
    x = settled.root_positions[100:-100, 0]
    assert np.abs(np.fft.rfft(x - x.mean())).argmax() == round(0.3 * len(x) / fps)   # the sway stays
    def amplitude(signal, hertz):
        return 2 * np.abs(np.exp(-2j * np.pi * hertz * t[100:-100]) @ signal) / len(signal)
    assert amplitude(x, 0.3) > 0.8 * 0.05 and amplitude(x, 3.0) < 0.02 * 0.02      # the jitter goes


@pytest.mark.parametrize("kind", ["diffusion", "flow"])
def test_cli_hips_stay_where_the_speaker_stands_over_a_minute_of_unseen_voices(kind, tmp_path):
    import soundfile as sf

    from core.speech.audio import SAMPLE_RATE, load_audio

    voices = shared_path("voices")
    parts = [load_audio(voices / f"{name}.wav") for name in
             ("en_m_jfk_inaugural1961", "fr_f_fleurs_fr-fr_01", "es_m_fleurs_es-419_01", "de_m_fleurs_de-de_02")]
    audio = np.concatenate(parts)[:60 * SAMPLE_RATE]
    assert len(audio) == 60 * SAMPLE_RATE
    wav, out = tmp_path / "speech.wav", tmp_path / "out.bvh"
    sf.write(str(wav), audio, SAMPLE_RATE)
    assert main(["generate", "--audio", str(wav), "--out", str(out), "--generator", kind,
                 "--threads", "1", "--quiet"]) == 0
    xz = read_bvh(out).root_positions[:, [0, 2]]
    # the bound: within 30 cm of the start; and no frame leaves the sway radius about
    # where the speaker stands (the decoded offsets of both shipped models reach 21-31 cm)
    assert np.linalg.norm(xz - xz[0], axis=1).max() < 0.30
    assert np.linalg.norm(xz, axis=1).max() < ROOT_SWAY_LIMIT + 1e-6
