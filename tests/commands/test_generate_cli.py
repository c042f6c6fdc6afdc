"""`python -m core generate` end to end with the shipped diffusion checkpoint, and its errors."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from core.speech.audio import n_frames
from core.motion.bvh import read_bvh
from core.commands.cli import main
from core.models.generator import DEFAULT_CHECKPOINTS

REPO = Path(__file__).resolve().parents[2]
ZEGGS_UPPER9 = ["Hips", "Spine2", "Spine3", "RightArm", "RightForeArm", "RightHand",
                "LeftArm", "LeftForeArm", "LeftHand"]


@pytest.fixture(scope="module")
def speech_wav(tmp_path_factory):
    """3.3 s of a speech-like signal: voiced bursts (harmonics with syllable-rate envelope)."""
    rate, seconds = 16000, 3.3
    t = np.arange(int(rate * seconds)) / rate
    pitch = 120 + 20 * np.sin(2 * np.pi * 0.7 * t)
    voiced = sum(np.sin(2 * np.pi * h * np.cumsum(pitch) / rate) / h for h in range(1, 8))
    envelope = np.clip(np.sin(2 * np.pi * 4 * t), 0, None) ** 2
    path = tmp_path_factory.mktemp("audio") / "speech.wav"
    sf.write(path, (0.3 * voiced * envelope).astype(np.float32), rate)
    return path


def test_the_diffusion_checkpoint_is_shipped():
    assert DEFAULT_CHECKPOINTS["diffusion"].is_file()
    assert DEFAULT_CHECKPOINTS["diffusion"].stat().st_size < 50 * 2 ** 20


@pytest.mark.parametrize("kind", ["diffusion", "flow"])
def test_the_shipped_readable_config_is_the_one_that_loads(kind):
    """Settings are read from the checkpoint's own metadata; the .config.json beside it is what
    people read and edit, so it must say the same (save_checkpoint writes both)."""
    import json

    from core.checkpoint import load_checkpoint

    path = DEFAULT_CHECKPOINTS[kind]
    readable = json.loads(path.with_name(path.stem + ".config.json").read_text())
    assert load_checkpoint(path)[1] == readable


def test_generate_end_to_end_in_a_subprocess(speech_wav, tmp_path):
    out = tmp_path / "gestures.bvh"
    completed = subprocess.run(
        [sys.executable, "-m", "core", "generate", "--audio", str(speech_wav), "--out", str(out),
         "--steps", "4", "--takes", "2", "--seed", "5", "--threads", "1", "--quiet"],
        cwd=REPO, capture_output=True, text=True, timeout=300)
    assert completed.returncode == 0, completed.stderr
    samples = sf.info(str(speech_wav)).frames
    first, second = read_bvh(out), read_bvh(tmp_path / "gestures_take2.bvh")
    for motion in (first, second):
        assert motion.num_frames == n_frames(samples, 20.0)
        assert set(ZEGGS_UPPER9) < set(motion.skeleton.names)
        assert np.isfinite(motion.rotations).all() and np.isfinite(motion.root_positions).all()
    assert np.abs(first.rotations - second.rotations).mean() > 1e-3   # two different takes


def test_same_seed_same_file_and_other_fps(speech_wav, tmp_path):
    a, b, c = tmp_path / "a.bvh", tmp_path / "b.bvh", tmp_path / "c.bvh"
    for path, extra in ((a, []), (b, []), (c, ["--fps", "30"])):
        assert main(["generate", "--audio", str(speech_wav), "--out", str(path), "--steps", "3",
                     "--seed", "11", "--quiet"] + extra) == 0
    assert a.read_bytes() == b.read_bytes()
    samples = sf.info(str(speech_wav)).frames
    motion = read_bvh(c)
    assert motion.num_frames == n_frames(samples, 30.0) and abs(motion.fps - 30.0) < 1e-6


def test_bad_audio_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "not_audio.wav"
    bad.write_text("this is not a wave file")
    assert main(["generate", "--audio", str(bad), "--out", str(tmp_path / "x.bvh")]) == 2
    message = capsys.readouterr().err
    assert "error:" in message and "not_audio.wav" in message and "WAV" in message
    assert not (tmp_path / "x.bvh").exists()


def test_missing_audio_and_missing_checkpoint(speech_wav, tmp_path, capsys):
    assert main(["generate", "--audio", str(tmp_path / "nope.wav"), "--out", str(tmp_path / "x.bvh")]) == 2
    assert "--audio" in (err := capsys.readouterr().err) and "does not exist" in err
    assert main(["generate", "--audio", str(speech_wav), "--out", str(tmp_path / "x.bvh"),
                 "--checkpoint", str(tmp_path / "missing.safetensors")]) == 2
    assert "--checkpoint" in (err := capsys.readouterr().err) and "does not exist" in err


def test_unknown_option_and_bad_values(speech_wav, tmp_path, capsys):
    assert main(["generate", "--audio", str(speech_wav), "--out", str(tmp_path / "x.bvh"), "--colour", "red"]) == 2
    assert "unrecognized arguments: --colour" in capsys.readouterr().err
    assert main(["generate", "--audio", str(speech_wav), "--out", str(tmp_path / "x.bvh"), "--takes", "0"]) == 2
    assert "--takes" in capsys.readouterr().err
    assert main(["generate", "--audio", str(speech_wav), "--out", str(tmp_path / "none" / "x.bvh")]) == 2
    assert "folder of --out does not exist" in capsys.readouterr().err


def test_a_style_reference_changes_the_diffusion_output_and_bad_strengths_are_refused(speech_wav, tmp_path, capsys):
    reference = tmp_path / "ref.bvh"
    assert main(["generate", "--audio", str(speech_wav), "--out", str(reference), "--steps", "2", "--seed", "5",
                 "--quiet"]) == 0
    styled = tmp_path / "styled.bvh"
    assert main(["generate", "--audio", str(speech_wav), "--out", str(styled), "--steps", "2", "--quiet",
                 "--style", str(reference)]) == 0
    plain = tmp_path / "plain.bvh"
    assert main(["generate", "--audio", str(speech_wav), "--out", str(plain), "--steps", "2", "--quiet"]) == 0
    assert read_bvh(styled).num_frames == read_bvh(plain).num_frames
    assert styled.read_bytes() != plain.read_bytes()
    capsys.readouterr()
    assert main(["generate", "--audio", str(speech_wav), "--out", str(tmp_path / "y.bvh"),
                 "--style", str(reference), "--style-strength", "3"]) == 2
    assert "--style-strength: must be between 0 and 1" in capsys.readouterr().err


def test_benchmark_command_writes_its_table(speech_wav, tmp_path):
    out = tmp_path / "BENCHMARK.md"
    assert main(["benchmark", "--audio", str(speech_wav), "--seconds", "2", "--steps", "2", "--no-ddpm",
                 "--generators", "diffusion", "--out", str(out)]) == 0
    text = out.read_text()
    assert "| 2.0 | dpmpp 2 steps | sampling |" in text and "Machine:" in text


def test_the_bvh_has_the_whole_body(speech_wav, tmp_path):
    """Head, neck, clavicles and fingers move on the full ZEGGS skeleton; the feet stay on the floor;
    --upper-body keeps the generators' 9 joints only."""
    from core.rig.body import FINGERS
    from core.training.body_fit import head_on_chest
    from core.motion.skeleton import fk

    whole, upper = tmp_path / "whole.bvh", tmp_path / "upper.bvh"
    assert main(["generate", "--audio", str(speech_wav), "--out", str(whole), "--steps", "3", "--quiet"]) == 0
    assert main(["generate", "--audio", str(speech_wav), "--out", str(upper), "--steps", "3", "--quiet",
                 "--upper-body"]) == 0
    assert read_bvh(upper).skeleton.names == ZEGGS_UPPER9
    motion = read_bvh(whole)
    names = motion.skeleton.names
    assert len(names) == 75 and {"Neck", "Head", "RightShoulder", "LeftHandIndex2", "RightFoot"} <= set(names)
    assert (head_on_chest(motion).std(axis=0) > 0.5).all()
    for side in ("Right", "Left"):
        assert np.ptp(motion.rotations[:, names.index(f"{side}Shoulder")], axis=0).max() > 0.005
        curled = [f for f in FINGERS if np.linalg.norm(motion.rotations[:, names.index(f"{side}Hand{f}")],
                                                       axis=-1).mean() > 0.1]
        assert len(curled) >= 4      # relaxed on average (moving, they pass their rest as the real take's do)
    # the feet stand on the floor (the rest pose's ankle height) under the hips wherever they can
    # reach it
    positions, _ = fk(motion)
    rest, _ = motion.skeleton.rest_globals()
    for foot in ("RightFoot", "LeftFoot"):
        height = positions[:, names.index(foot), 1]
        assert np.median(np.abs(height - rest[0, names.index(foot), 1])) < 0.005


def test_speech_adherence_is_diffusion_only(speech_wav, tmp_path, capsys):
    out = str(tmp_path / "x.bvh")
    assert main(["generate", "--audio", str(speech_wav), "--out", out, "--generator", "flow",
                 "--speech-adherence", "2", "--quiet"]) == 2
    assert "--speech-adherence does not apply to the flow generator" in capsys.readouterr().err
    assert main(["generate", "--audio", str(speech_wav), "--out", out, "--steps", "2",
                 "--speech-adherence", "1.5", "--quiet"]) == (0 if _shipped_diffusion_is_guidable() else 2)


def _shipped_diffusion_is_guidable() -> bool:
    from core.checkpoint import load_checkpoint
    from core.models.generator import DEFAULT_CHECKPOINTS

    return load_checkpoint(DEFAULT_CHECKPOINTS["diffusion"])[1]["model"].get("speech_dropout", 0) > 0


@pytest.mark.parametrize("generator,extra", [("diffusion", ["--steps", "2"]), ("flow", [])])
def test_the_speech_is_freed_before_sampling(speech_wav, tmp_path, monkeypatch, generator, extra):
    """The CLI hands the generator its only reference to the speech (0.7 GB at the 3-hour limit):
    by the time the model samples, the samples must be gone (a call through *args/**kwargs, for
    example, would keep them alive until generate returns)."""
    import weakref

    import core.speech.audio
    from core.models.diffusion import DiffusionGenerator
    from core.models.flow import FlowGenerator

    loaded, alive_at_sampling = [], []
    load_audio = core.speech.audio.load_audio

    def tracked_load(*args, **kwargs):
        audio = load_audio(*args, **kwargs)
        loaded.append(weakref.ref(audio))
        return audio

    cls = DiffusionGenerator if generator == "diffusion" else FlowGenerator
    original_sample = cls.sample

    def checked_sample(self, *args, **kwargs):
        alive_at_sampling.append(any(ref() is not None for ref in loaded))
        return original_sample(self, *args, **kwargs)

    monkeypatch.setattr(core.speech.audio, "load_audio", tracked_load)
    monkeypatch.setattr(cls, "sample", checked_sample)
    assert main(["generate", "--audio", str(speech_wav), "--out", str(tmp_path / "x.bvh"), "--generator",
                 generator, "--quiet"] + extra) == 0
    assert loaded and alive_at_sampling == [False]


def test_precision_float32_and_auto_write_nearby_takes_and_the_flow_refuses_bfloat16(speech_wav, tmp_path, capsys):
    exact, auto = tmp_path / "exact.bvh", tmp_path / "auto.bvh"
    assert main(["generate", "--audio", str(speech_wav), "--out", str(exact), "--seed", "2", "--quiet",
                 "--precision", "float32", "--upper-body"]) == 0
    assert main(["generate", "--audio", str(speech_wav), "--out", str(auto), "--seed", "2", "--quiet",
                 "--upper-body"]) == 0
    a, b = read_bvh(exact), read_bvh(auto)
    assert a.rotations.shape == b.rotations.shape
    assert np.abs(a.root_positions - b.root_positions).max() < 0.02   # metres: rounding, not another take
    assert main(["generate", "--generator", "flow", "--audio", str(speech_wav), "--out", str(tmp_path / "f.bvh"),
                 "--precision", "bfloat16", "--quiet"]) != 0
    assert "--precision bfloat16 applies to the diffusion generator" in capsys.readouterr().err
