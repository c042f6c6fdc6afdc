"""Bad-input corpus (issue 16): every command and the Python API refuse bad input with one clear
line (exit code 2) before any long work, never with a traceback, and files that existed before
are still there afterwards. The inputs are generated here and are small."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from core.motion.bvh import parse_bvh, read_bvh, write_bvh
from core.commands.cli import main
from core.errors import ArgumentError, GestureError
from core.pipeline.generate import generate

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A speech WAV (2 s), a style BVH, an existing output, and checkpoints with config keys removed."""
    folder = tmp_path_factory.mktemp("inputs")
    rate = 16000
    t = np.arange(2 * rate) / rate
    voiced = sum(np.sin(2 * np.pi * h * 130 * t) / h for h in range(1, 6))
    speech = (0.3 * voiced * np.clip(np.sin(2 * np.pi * 4 * t), 0, None)).astype(np.float32)
    sf.write(folder / "speech.wav", speech, rate)
    from core.models.generator import load_generator
    flow = load_generator("flow")
    style = generate(flow, speech[:rate], seed=3)[0]
    write_bvh(folder / "style.bvh", style)
    text = (folder / "style.bvh").read_text()
    (folder / "frame_time_0.bvh").write_text(text.replace("Frame Time: 0.0500000000", "Frame Time: 0"))
    head, _, rest = text.partition("Frames: ")
    (folder / "huge_frames.bvh").write_text(head + "Frames: 2.9e2292" + rest[rest.index("\n"):])
    from core.checkpoint import load_checkpoint, save_checkpoint
    from core.models.generator import DEFAULT_CHECKPOINTS
    state, config = load_checkpoint(DEFAULT_CHECKPOINTS["diffusion"])
    for key in ("model", "encoding", "features", "fps"):
        broken = {k: v for k, v in config.items() if k != key}
        save_checkpoint(folder / f"without_{key}.safetensors", state, broken)
    return {"folder": folder, "speech": folder / "speech.wav", "audio": speech, "style": folder / "style.bvh"}


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.err


def assert_refused(capsys, argv, *words):
    code, err = run_cli(capsys, *argv)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), err
    assert "Traceback" not in err
    for word in words:
        assert word in err, err
    return err


def generate_args(files, out, *extra):
    return ["generate", "--audio", files["speech"], "--out", out, "--quiet", *extra]


# ----------------------------------------------------------------------------- generate

@pytest.mark.parametrize("extra, words", [
    (["--seed", str(2 ** 64)], ["--seed", "4294967295"]),
    (["--seed", str(2 ** 64 - 1), "--takes", "2"], ["--seed"]),
    (["--seed", "-1"], ["--seed"]),
    (["--seed", "1.5"], ["--seed"]),
    (["--takes", "0"], ["--takes"]),
    (["--takes", "2.5"], ["--takes"]),
    (["--fps", "inf"], ["--fps"]),
    (["--fps", "0.01"], ["--fps"]),
    (["--fps", "nan"], ["--fps"]),
    (["--temperature", "nan"], ["--temperature"]),
    (["--temperature", "-1"], ["--temperature"]),
    (["--steps", "0"], ["--steps"]),
    (["--steps", "100000"], ["--steps", "500"]),
    (["--steps", "5", "--sampler", "ddpm"], ["--steps", "ddpm"]),
    (["--style-strength", "5"], ["--style-strength"]),
    (["--style-strength", "0.5"], ["--style-strength", "--style"]),
    (["--threads", "0"], ["--threads"]),
    (["--generator", "flow", "--temperature", "nan"], ["--temperature"]),
    (["--generator", "flow", "--steps", "5"], ["--steps", "flow"]),
    (["--generator", "flow", "--sampler", "ddim"], ["--sampler"]),
])
def test_generate_refuses_bad_options(files, tmp_path, capsys, extra, words):
    out = tmp_path / "out.bvh"
    out.write_text("existing")
    assert_refused(capsys, generate_args(files, out, *extra), *words)
    assert out.read_text() == "existing"


def test_output_must_not_be_an_input(files, tmp_path, capsys):
    before = files["speech"].read_bytes()
    assert_refused(capsys, generate_args(files, files["speech"]), "input")
    assert files["speech"].read_bytes() == before
    assert_refused(capsys, generate_args(files, files["style"], "--generator", "flow", "--style", files["style"]),
                   "input")
    assert parse_bvh(files["style"]).data.shape[0] == 20


def test_output_folder_problems_are_found_before_generation(files, tmp_path, capsys):
    assert_refused(capsys, generate_args(files, tmp_path), "folder")
    assert_refused(capsys, generate_args(files, tmp_path / "missing" / "out.bvh"), "does not exist")
    assert not (tmp_path / "missing").exists()


@pytest.mark.parametrize("key", ["model", "encoding", "features", "fps"])
def test_checkpoint_config_without_a_key(files, tmp_path, capsys, key):
    assert_refused(capsys, generate_args(files, tmp_path / "out.bvh", "--checkpoint",
                                         files["folder"] / f"without_{key}.safetensors"), key)


def test_style_reference_with_frame_time_0_needs_style_fps(files, tmp_path, capsys):
    args = generate_args(files, tmp_path / "out.bvh", "--generator", "flow",
                         "--style", files["folder"] / "frame_time_0.bvh")
    assert_refused(capsys, args, "--style-fps")
    assert main([str(a) for a in args] + ["--style-fps", "20"]) == 0
    assert read_bvh(tmp_path / "out.bvh").num_frames == 40


def test_takes_replace_existing_files_as_a_set(files, tmp_path, capsys):
    out = tmp_path / "out.bvh"
    paths = [out, tmp_path / "out_take2.bvh", tmp_path / "out_take3.bvh"]
    for p in paths:
        p.write_text("old")
    code, err = run_cli(capsys, *generate_args(files, out, "--takes", "3", "--steps", "2"))
    assert code == 0, err
    assert all(parse_bvh(p).data.shape[0] == 40 for p in paths)
    assert "replac" in err   # the overwrite is announced


@pytest.mark.parametrize("generator, extra, takes", [("diffusion", ["--steps", "3"], 3), ("flow", [], 2)])
def test_take_k_equals_a_single_run_with_seed_plus_k_minus_1(files, long_speech, tmp_path, generator, extra, takes):
    # 20 s of speech: a batch of flow takes used to drift from single runs as the autoregression
    # carried its different rounding on (0.1 degrees after 15 s)
    def generate(out, *options):
        assert main([str(a) for a in ["generate", "--audio", long_speech, "--out", out, "--quiet",
                                      "--generator", generator, *extra, *options]]) == 0

    together = tmp_path / "together.bvh"
    generate(together, "--takes", str(takes), "--seed", "7")
    for k in range(1, takes + 1):
        alone = tmp_path / f"alone{k}.bvh"
        generate(alone, "--seed", str(7 + k - 1))
        take = together if k == 1 else tmp_path / f"together_take{k}.bvh"
        np.testing.assert_allclose(parse_bvh(take).data, parse_bvh(alone).data, atol=0.01)


def start_generation(files, out, *extra):
    return subprocess.Popen([sys.executable, "-m", "core", "generate", "--audio", str(files["long_speech"]),
                             "--out", str(out), "--sampler", "ddpm", *extra],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


@pytest.fixture(scope="module")
def long_speech(files):
    path = files["folder"] / "long.wav"
    sf.write(path, np.tile(files["audio"], 10), 16000)   # 20 s: DDPM-500 takes several seconds
    files["long_speech"] = path
    return path


@pytest.mark.parametrize("signal_number, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupting_generate_keeps_the_old_output(files, long_speech, tmp_path, signal_number, code):
    out = tmp_path / "out.bvh"
    out.write_text("existing")
    process = start_generation(files, out)
    seen = b""
    while b"denoising" not in seen:   # progress lines end in "\r": read bytes, not lines
        chunk = os.read(process.stderr.fileno(), 4096)
        assert chunk, "generate ended before sampling"
        seen += chunk
    process.send_signal(signal_number)
    _, err = process.communicate(timeout=60)
    err = err.decode()
    assert process.returncode == code, err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1].split("\r")[-1].strip().startswith("interrupted")
    assert out.read_text() == "existing"
    assert [p.name for p in tmp_path.iterdir()] == ["out.bvh"]


def test_concurrent_runs_on_one_output_leave_a_complete_file(files, tmp_path):
    out = tmp_path / "out.bvh"
    processes = [subprocess.Popen([sys.executable, "-m", "core", "generate", "--audio", str(files["speech"]),
                                   "--out", str(out), "--steps", "2", "--seed", str(seed), "--quiet"],
                                  cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for seed in range(3)]
    for process in processes:
        _, err = process.communicate(timeout=300)
        assert process.returncode == 0, err
    assert parse_bvh(out).data.shape[0] == 40
    assert [p.name for p in tmp_path.iterdir()] == ["out.bvh"]


# ----------------------------------------------------------------------------- info

def test_info_refuses_bad_values_and_files(files, capsys):
    assert_refused(capsys, ["info", files["folder"] / "huge_frames.bvh"], "Frames")
    for scale in ("0", "-1", "nan"):
        assert_refused(capsys, ["info", files["style"], "--scale", scale], "--scale")
    assert_refused(capsys, ["info", files["style"], "--fps", "0"], "--fps")
    assert_refused(capsys, ["info", files["folder"] / "nothing.bvh"], "does not exist")


@pytest.mark.parametrize("fmt, subtype, suffix", [("AIFF", "PCM_16", ".aiff"), ("OGG", "OPUS", ".opus")])
def test_info_reads_the_audio_formats_generate_reads(files, tmp_path, capsys, fmt, subtype, suffix):
    path = tmp_path / f"speech{suffix}"
    audio = files["audio"]
    try:
        sf.write(path, audio if fmt != "OGG" else np.interp(np.arange(0, len(audio), 1 / 3), np.arange(len(audio)),
                                                            audio).astype(np.float32),
                 16000 if fmt != "OGG" else 48000, format=fmt, subtype=subtype)
    except Exception as error:   # libsndfile without Opus
        pytest.skip(f"this libsndfile cannot write {fmt}/{subtype}: {error}")
    code, err = run_cli(capsys, "info", path)
    assert code == 0, err


# ----------------------------------------------------------------------------- other commands

@pytest.mark.parametrize("argv, words", [
    (["train", "--data", "{folder}", "--out", "{speech}"], ["--out"]),
    (["train", "--data", "{folder}", "--out", "{tmp}", "--lr", "-1"], ["--lr"]),
    (["train", "--data", "{folder}", "--out", "{tmp}", "--batch-size", "0"], ["--batch-size"]),
    (["train", "--data", "{folder}", "--out", "{tmp}", "--steps", "0"], ["--steps"]),
    (["train", "--data", "{folder}", "--out", "{tmp}", "--fps", "inf"], ["--fps"]),
    (["train", "--data", "{folder}", "--out", "{tmp}", "--mels", "0"], ["--mels"]),
    (["train", "--data", "{folder}", "--out", "{tmp}", "--diffusion-attention", "sideways"], ["--diffusion-attention"]),
    (["train-perceptual", "--data", "{folder}", "--out", "{tmp}/p.safetensors", "--steps", "0"], ["--steps"]),
    (["train-fgd", "--data", "{folder}", "--out", "{tmp}", "--steps", "0"], ["--steps"]),
    (["benchmark", "--seconds", "0"], ["--seconds"]),
    (["benchmark", "--seconds", "-5"], ["--seconds"]),
    (["benchmark", "--generators", "foo"], ["--generators"]),
    (["benchmark", "--repeats", "0"], ["--repeats"]),
    (["benchmark", "--audio", "{speech}", "--out", "{speech}"], ["--out", "input"]),
    (["evaluate", "--seeds", "0"], ["--seeds"]),
    (["evaluate", "--seconds", "-1"], ["--seconds"]),
    (["evaluate", "--out", "{tmp}"], ["--out"]),
    (["style-eval", "--seeds", "0"], ["--seeds"]),
])
def test_commands_refuse_bad_values(files, tmp_path, capsys, argv, words):
    values = {"folder": files["folder"], "speech": files["speech"], "tmp": tmp_path}
    before = files["speech"].read_bytes()
    assert_refused(capsys, [a.format(**values) for a in argv], *words)
    assert files["speech"].read_bytes() == before


# ----------------------------------------------------------------------------- Python API

@pytest.fixture(scope="module")
def generators():
    from core.models.generator import load_generator
    return {kind: load_generator(kind) for kind in ("diffusion", "flow")}


@pytest.mark.parametrize("kind", ["diffusion", "flow"])
@pytest.mark.parametrize("audio, options", [
    (0.5, {}),
    (np.float32(0.5), {}),
    (np.zeros(0, np.float32), {}),
    (np.array([0.0, np.nan] * 8000), {}),
    (None, {"takes": 2.5}),
    (None, {"seed": 1.5}),
    (None, {"seed": 2 ** 64}),
    (None, {"seed": -1}),
    (None, {"temperature": float("nan")}),
    (None, {"style_strength": 5.0}),
    (None, {"threads": 0}),
])
def test_api_refuses_bad_values_with_gesture_errors(files, generators, kind, audio, options):
    audio = files["audio"] if audio is None else audio
    with pytest.raises(GestureError):
        generate(generators[kind], audio, **options)


@pytest.mark.parametrize("steps", [0, -1, 501, 2.5])
def test_api_refuses_the_steps_the_cli_refuses(files, generators, steps):
    with pytest.raises(GestureError, match="steps"):
        generate(generators["diffusion"], files["audio"], steps=steps)


@pytest.mark.parametrize("kind", ["diffusion", "flow"])
def test_api_scales_int_pcm_and_mixes_channels_on_either_axis(files, generators, kind):
    generator = generators[kind]
    audio = files["audio"][:16000]
    options = {"steps": 2} if kind == "diffusion" else {}
    pcm = np.round(audio * 32767).astype(np.int16)
    as_pcm = generate(generator, pcm, seed=1, **options)[0].rotations
    scaled = generate(generator, pcm.astype(np.float32) / 32768, seed=1, **options)[0].rotations
    np.testing.assert_allclose(as_pcm, scaled, atol=1e-9)
    reference = generate(generator, audio, seed=1, **options)[0].rotations
    stereo = np.stack([audio, audio], axis=1)
    for layout in (stereo, stereo.T):
        mixed = generate(generator, layout, seed=1, **options)[0]
        assert mixed.num_frames == 20
        np.testing.assert_allclose(mixed.rotations, reference, atol=1e-6)


def test_options_a_generator_lacks_are_refused_by_name(files, generators):
    for option, value in (("steps", 5), ("sampler", "ddim"), ("speech_adherence", 2.0)):
        with pytest.raises(ArgumentError, match=f"{option} does not apply to the flow generator"):
            generate(generators["flow"], files["audio"][:16000], **{option: value})


# ----------------------------------------------------------------------------- BVH reading

@pytest.mark.parametrize("edit, message", [
    (lambda text: text[:len(text) - 40], "truncated"),
    (lambda text: text + "1.0 2.0\n", "truncated or damaged"),
    (lambda text: text.replace("Frames: 20", "Frames: 1000000000000"), "more than the file holds"),
    (lambda text: text.replace("Frames: 20", "Frames: 2.5"), "whole number"),
    (lambda text: text.replace("Frames: 20", "Frames: -3"), "whole number"),
    (lambda text: text[:-30] + " abc " + text[-25:], "not a number"),
    (lambda text: text.rstrip().rsplit(" ", 1)[0] + " nan\n", "NaN"),
    (lambda text: text.replace("MOTION", "MOTON"), "MOTION"),
    (lambda text: "", "not a BVH"),
])
def test_damaged_bvh_files_are_clear_errors(files, tmp_path, edit, message):
    from core.errors import MotionFileError

    path = tmp_path / "damaged.bvh"
    path.write_text(edit(files["style"].read_text()))
    with pytest.raises(MotionFileError, match=message):
        parse_bvh(path)


def test_streamed_bvh_equals_the_file_and_reads_a_prefix(files, tmp_path):
    text = files["style"].read_text()
    values = np.array(text[text.index("Frame Time:"):].split()[3:], dtype=np.float64)
    parsed = parse_bvh(files["style"])
    np.testing.assert_array_equal(parsed.data.ravel(), values)
    assert parse_bvh(files["style"], max_frames=5).data.shape == (5, parsed.data.shape[1])
    np.testing.assert_array_equal(parse_bvh(files["style"], max_frames=5).data, parsed.data[:5])
    one_line = tmp_path / "one_line.bvh"   # data on the Frame Time line, numbers wrapped oddly
    head, _, data = text.partition("Frame Time: 0.0500000000\n")
    one_line.write_text(head + "Frame Time: 0.05 " + data.replace("\n", " ").replace(" 0.0", "\n0.0"))
    np.testing.assert_array_equal(parse_bvh(one_line).data, parsed.data)
