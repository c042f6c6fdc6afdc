"""`python -m core batch` on a real Dask cluster on localhost (a `dask scheduler` and `dask worker`
processes, no mocks): the same bytes as `core generate`, resumable, a killed worker's lines run
again elsewhere, bad lines reported while the others finish."""
import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from core.commands.cli import main
from core.motion.bvh import read_bvh

REPO = Path(__file__).resolve().parents[2]
DASK = Path(sys.executable).parent / "dask"
SPEECH = REPO / "assets" / "speech_sample.wav"

pytestmark = pytest.mark.skipif(not DASK.is_file(), reason=f"needs dask[distributed] in this environment ({DASK})")


def clips(folder: Path, count: int, seconds: float) -> list:
    """Short pieces of the shipped speech sample, each from another place in it."""
    audio, rate = sf.read(SPEECH, dtype="float32")
    hop = (len(audio) - int(seconds * rate)) // max(1, count - 1)
    paths = []
    for k in range(count):
        path = folder / f"clip{k}.wav"
        sf.write(path, audio[k * hop:k * hop + int(seconds * rate)], rate)
        paths.append(path)
    return paths


def write_manifest(path: Path, header, rows) -> Path:
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows(rows)
    return path


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class Cluster:
    """A scheduler and worker processes started as a user would, each in its own process group
    (a worker is its nanny and the worker process under it). Ended by their ids."""

    def __init__(self, folder: Path, workers: int):
        self.folder = folder
        self.address = f"tcp://127.0.0.1:{free_port()}"
        self.processes = []
        self.scheduler = self._start([str(DASK), "scheduler", "--host", "127.0.0.1",
                                      "--port", self.address.rsplit(":", 1)[1], "--no-dashboard",
                                      "--dashboard-address", "127.0.0.1:0"], "scheduler")
        self.workers = [self.add_worker(k) for k in range(workers)]
        self.wait_for(workers)

    def _start(self, command, name):
        log = open(self.folder / f"{name}.log", "w")
        # started outside the checkout: the batch must not need the worker's import path set up
        process = subprocess.Popen(command, cwd=self.folder, stdout=log, stderr=subprocess.STDOUT,
                                   start_new_session=True)
        self.processes.append(process)
        return process

    def add_worker(self, k):
        return self._start([str(DASK), "worker", self.address, "--nthreads", "1", "--no-dashboard",
                            "--name", f"worker{k}", "--local-directory", str(self.folder / f"w{k}")], f"worker{k}")

    def client(self):
        from distributed import Client

        return Client(self.address, timeout="60s")

    def wait_for(self, count):
        deadline = time.monotonic() + 120
        while True:
            try:
                with self.client() as client:
                    client.wait_for_workers(count, timeout=120)
                return
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)

    def kill(self, process):
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=30)

    def close(self):
        for process in reversed(self.processes):
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGTERM)
        for process in self.processes:
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait(timeout=30)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    running = Cluster(tmp_path_factory.mktemp("cluster"), workers=2)
    yield running
    running.close()


def reference(audio: Path, out: Path, *options) -> bytes:
    assert main(["generate", "--audio", str(audio), "--out", str(out), "--quiet", *options]) == 0
    return out.read_bytes()


def report_of(path: Path) -> dict:
    return {line["name"]: line for line in json.loads(path.read_text())["lines"]}


def leftovers(folder: Path) -> list:
    """Anything but finished outputs and the record: temporaries of core.atomic are dot files."""
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(".") and p.name != ".gesture-batch.json")


@pytest.mark.slow
def test_lines_are_generate_s_bytes_a_rerun_skips_and_a_changed_line_reruns(cluster, tmp_path):
    audio = clips(tmp_path, 3, 2.0)
    manifest = write_manifest(tmp_path / "lines.csv", ["audio", "name", "seed", "fps", "generator"],
                              [[audio[0].name, "first", 3, "", ""], [audio[1].name, "", 4, 30, ""],
                               [audio[2].name, "third", 5, "", "flow"]])
    out, report = tmp_path / "out", tmp_path / "report.json"
    command = ["batch", str(manifest), "--out", str(out), "--scheduler", cluster.address, "--report", str(report),
               "--quiet"]
    assert main(command) == 0
    lines = report_of(report)
    assert {name: line["status"] for name, line in lines.items()} == {"first": "done", "clip1": "done", "third": "done"}
    assert all(line["worker"].startswith("tcp://127.0.0.1:") and line["error"] is None for line in lines.values())
    workers = json.loads(report.read_text())["workers"]
    assert all(w["checkpoint_loads"] <= 2 for w in workers.values())   # at most once per checkpoint
    assert (out / "first.bvh").read_bytes() == reference(audio[0], tmp_path / "a.bvh", "--seed", "3")
    assert (out / "clip1.bvh").read_bytes() == reference(audio[1], tmp_path / "b.bvh", "--seed", "4", "--fps", "30")
    assert (out / "third.bvh").read_bytes() == reference(audio[2], tmp_path / "c.bvh", "--seed", "5",
                                                         "--generator", "flow")
    assert leftovers(out) == []

    assert main(command) == 0
    assert {line["status"] for line in report_of(report).values()} == {"skipped"}

    # a new seed on one line, new speech on another: those two run, the third is kept
    sf.write(audio[1], np.zeros(16000, dtype=np.float32), 16000)
    write_manifest(manifest, ["audio", "name", "seed", "fps", "generator"],
                   [[audio[0].name, "first", 7, "", ""], [audio[1].name, "", 4, 30, ""],
                    [audio[2].name, "third", 5, "", "flow"]])
    assert main(command) == 0
    assert {name: line["status"] for name, line in report_of(report).items()} == \
        {"first": "done", "clip1": "done", "third": "skipped"}
    assert (out / "first.bvh").read_bytes() == reference(audio[0], tmp_path / "a7.bvh", "--seed", "7")
    assert read_bvh(out / "clip1.bvh").num_frames == 30


@pytest.mark.slow
def test_bad_lines_are_reported_while_the_others_finish(cluster, tmp_path):
    audio = clips(tmp_path, 1, 1.5)[0]
    (tmp_path / "noise.wav").write_text("not a sound file")
    manifest = write_manifest(tmp_path / "lines.csv", ["audio", "name", "seed", "style_strength"],
                              [[audio.name, "good", 1, ""], ["noise.wav", "unreadable", 1, ""],
                               ["missing.wav", "missing", 1, ""], [audio.name, "badseed", "-1", ""],
                               [audio.name, "nostyle", 1, "0.5"]])
    out, report = tmp_path / "out", tmp_path / "report.json"
    assert main(["batch", str(manifest), "--out", str(out), "--scheduler", cluster.address, "--report", str(report),
                 "--quiet"]) == 3
    lines = report_of(report)
    assert lines["good"]["status"] == "done" and (out / "good.bvh").is_file()
    assert {name for name, line in lines.items() if line["status"] == "failed"} == \
        {"unreadable", "missing", "badseed", "nostyle"}
    assert "noise.wav" in lines["unreadable"]["error"] and "WAV" in lines["unreadable"]["error"]
    assert "does not exist" in lines["missing"]["error"]
    assert "--seed" in lines["badseed"]["error"]
    assert "--style-strength needs a --style" in lines["nostyle"]["error"]
    assert sorted(p.name for p in out.iterdir()) == [".gesture-batch.json", "good.bvh"]


@pytest.mark.slow
def test_a_killed_worker_s_lines_run_again_on_another(tmp_path):
    """The batch runs as a user runs it (its own process); once the first output exists, a worker
    that holds lines is killed (its nanny and process, SIGKILL). Every line still ends done, once,
    with generate's bytes, and nothing else is left in the output folder."""
    (tmp_path / "cluster").mkdir()
    running = Cluster(tmp_path / "cluster", workers=2)
    try:
        audio = clips(tmp_path, 8, 3.0)
        manifest = write_manifest(tmp_path / "lines.csv", ["audio", "seed"], [[a.name, k] for k, a in enumerate(audio)])
        out, report = tmp_path / "out", tmp_path / "report.json"
        batch = subprocess.Popen([sys.executable, "-m", "core", "batch", str(manifest), "--out", str(out),
                                  "--scheduler", running.address, "--report", str(report), "--quiet"],
                                 cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        killed, interrupted = None, []
        with running.client() as observer:
            deadline = time.monotonic() + 240
            while killed is None and batch.poll() is None and time.monotonic() < deadline:
                if out.is_dir() and any(out.glob("*.bvh")):
                    info = observer.scheduler_info()["workers"]
                    busy = [address for address, keys in observer.processing().items() if keys]
                    if busy:
                        name = info[busy[0]]["name"]
                        killed = busy[0]
                        # keys are gesture-line-<manifest line>-...; line n is clip(n - 2)
                        interrupted = [f"clip{int(key.split('-')[2]) - 2}" for key in observer.processing()[killed]]
                        running.kill(running.workers[int(str(name).removeprefix("worker"))])
                        continue
                time.sleep(0.02)
        stdout, stderr = batch.communicate(timeout=300)
        assert killed is not None, f"the batch finished before a worker could be killed: {stdout} {stderr}"
        assert batch.returncode == 0, stderr[-3000:]
        lines = json.loads(report.read_text())["lines"]
        assert sorted(line["name"] for line in lines) == sorted(a.stem for a in audio)   # each line once
        assert {line["status"] for line in lines} == {"done"}
        assert interrupted and all(line["worker"] != killed for line in lines if line["name"] in interrupted)
        assert all(line["attempts"][-1] == line["worker"] for line in lines)   # each start announced
        assert sorted(p.name for p in out.iterdir()) == sorted([".gesture-batch.json"] + [f"{a.stem}.bvh" for a in audio])
        for k in (0, 7):
            assert (out / f"clip{k}.bvh").read_bytes() == reference(audio[k], tmp_path / f"r{k}.bvh", "--seed", str(k))
        for a in audio:
            assert read_bvh(out / f"{a.stem}.bvh").num_frames == 60
        # the survivor alone: every line is skipped
        assert main(["batch", str(manifest), "--out", str(out), "--scheduler", running.address, "--report",
                     str(report), "--quiet"]) == 0
        assert {line["status"] for line in report_of(report).values()} == {"skipped"}
    finally:
        running.close()


def test_every_generate_option_is_a_known_kind_of_column():
    """A new generate option must be sorted into value, file sent with the line, or path on the
    worker before a manifest can use it (a path read as a value would miss the record's hash)."""
    from core.commands import batch
    from core.commands.batch import _generate_parser

    known = set(batch.VALUE_COLUMNS + batch.FILE_COLUMNS + batch.PATH_COLUMNS + batch.VALUE_OR_FILE_COLUMNS
                + batch.NOT_COLUMNS)
    options = {action.dest for action in _generate_parser()._actions if action.option_strings}
    assert options - known == set()


def test_a_bad_manifest_is_refused_before_any_work(tmp_path, capsys):
    audio = clips(tmp_path, 1, 1.0)[0]
    cases = [(["audio", "colour"], [[audio.name, "red"]], "column 'colour'"),
             (["name", "seed"], [["a", 1]], "no 'audio' column"),
             (["audio", "name"], [[audio.name, "same"], [audio.name, "same"]], "lines 2, 3 all write same.bvh"),
             (["audio", "takes", "name"], [[audio.name, 2, "a"], [audio.name, 1, "a_take2"]], "all write a_take2.bvh"),
             (["audio", "name", "style"], [[audio.name, "ref", "ref.bvh"]], "which is an input")]
    (tmp_path / "ref.bvh").write_text("a style reference")
    for k, (header, rows, message) in enumerate(cases):
        manifest = write_manifest(tmp_path / f"m{k}.csv", header, rows)
        out = tmp_path if message == "which is an input" else tmp_path / f"out{k}"
        assert main(["batch", str(manifest), "--out", str(out), "--quiet"]) == 2, message
        assert message in capsys.readouterr().err
    manifest = write_manifest(tmp_path / "ok.csv", ["audio"], [[audio.name]])
    assert main(["batch", str(manifest), "--out", str(tmp_path / "o"), "--armature", "Rig"]) == 2
    assert "--armature needs --blend" in capsys.readouterr().err


def test_lines_that_cannot_run_fail_without_a_cluster(tmp_path, capsys):
    """Every line refused by the generate command's checks: exit status 3, a report, no cluster."""
    manifest = write_manifest(tmp_path / "m.csv", ["audio", "name", "seed", "pause_calm", "upper_body"],
                              [["nope.wav", "", 1, "", ""], [SPEECH, "a", 1, "3", ""], [SPEECH, "b", 1, "", "maybe"]])
    report = tmp_path / "r.json"
    assert main(["batch", str(manifest), "--out", str(tmp_path / "out"), "--report", str(report), "--quiet"]) == 3
    errors = [line["error"] for line in json.loads(report.read_text())["lines"]]
    assert "does not exist" in errors[0] and "--pause-calm" in errors[1] and "true or false" in errors[2]


@pytest.mark.slow
def test_blender_lines_write_blend_and_fbx_and_resume(tmp_path):
    """--blend: the add-on's batch entry per line in the bpy module (this Python), on a local
    cluster of one worker."""
    if subprocess.run([sys.executable, "-c", "import bpy"], capture_output=True).returncode != 0:
        pytest.skip("needs the bpy module in this environment (.venv)")
    scene = tmp_path / "scene.blend"
    made = subprocess.run([sys.executable, "-c", (
        "import bpy, sys\n"
        "bpy.ops.wm.read_homefile(use_empty=True)\n"
        "bpy.ops.preferences.addon_enable(module='rigify')\n"
        "bpy.ops.object.armature_human_metarig_add()\n"
        "bpy.context.active_object.name = 'Rig'\n"
        "bpy.context.scene.render.fps = 12\n"
        f"bpy.ops.wm.save_as_mainfile(filepath={str(scene)!r})\n")],
        capture_output=True, text=True, timeout=300, env={**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "u")})
    assert made.returncode == 0, made.stderr[-2000:]
    audio = clips(tmp_path, 1, 1.5)[0]
    manifest = write_manifest(tmp_path / "m.csv", ["audio", "name", "seed"], [[audio.name, "take", 2]])
    out, report = tmp_path / "out", tmp_path / "r.json"
    command = ["batch", str(manifest), "--out", str(out), "--workers", "1", "--blend", str(scene), "--armature", "Rig",
               "--report", str(report), "--quiet"]
    assert main(command) == 0, json.loads(report.read_text())
    assert sorted(p.name for p in out.iterdir()) == [".gesture-batch.json", "take.blend", "take.fbx"]
    # a .blend, plain or zstd-compressed (Blender 5.0 compresses by default)
    assert (out / "take.blend").read_bytes().startswith((b"BLENDER", b"\x28\xb5\x2f\xfd"))
    assert b"Kaydara FBX Binary" in (out / "take.fbx").read_bytes()[:32]
    assert main(command) == 0
    assert report_of(report)["take"]["status"] == "skipped"
