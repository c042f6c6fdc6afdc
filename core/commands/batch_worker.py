"""One line of `python -m core batch`, on a Dask worker (or any process).

A BVH line is the generate command itself (core.commands.generate.run) on the line's options,
with its speech and other input files written to a private temporary folder outside the batch's
output folder; the files it writes come back as bytes, so the client writes them atomically
and a worker that dies leaves nothing in the output folder. The generators stay loaded in the
worker process, one per checkpoint file, so each is loaded once per worker.

A Blender line runs the add-on's batch entry (scripts/batch_blender_line.py) in a separate
process: a Blender binary, or this Python when it has the bpy module.
"""
import contextlib
import io
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections import OrderedDict
from pathlib import Path

from ..errors import GestureError
from ..paths import REPO

BLENDER_LINE = REPO / "scripts" / "batch_blender_line.py"
KEPT_GENERATORS = 4   # distinct checkpoints kept loaded in one worker, the least recently used go

_generators = OrderedDict()   # (kind, checkpoint, size, mtime) -> Generator
_loads = {"count": 0}
# the generate command sets torch's threads and writes to stdout: one line at a time per process
_lock = threading.Lock()


def cached_generator(kind, checkpoint=None):
    """load_generator, but each checkpoint file is loaded once in this process (again only when
    the file changes)."""
    from ..models.generator import DEFAULT_CHECKPOINTS, load_generator

    path = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINTS.get(kind)
    identity = (path.stat().st_size, path.stat().st_mtime_ns) if path is not None and path.is_file() else ()
    key = (kind, str(checkpoint or ""), *identity)
    if key in _generators:
        _generators.move_to_end(key)
        return _generators[key]
    generator = load_generator(kind, checkpoint)
    _loads["count"] += 1
    _generators[key] = generator
    while len(_generators) > KEPT_GENERATORS:
        _generators.popitem(last=False)
    return generator


def worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"pid {os.getpid()}"


def _announce(line: dict) -> None:
    """Tell the batch (through the scheduler's event log) that this worker starts the line."""
    if not line.get("topic"):
        return
    try:
        from distributed import get_worker

        get_worker().log_event(line["topic"], {"line": line["name"], "worker": worker_name()})
    except (ImportError, ValueError):
        pass


def _memory() -> dict:
    """This process's resident memory now and at its peak, MiB."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024   # KiB on Linux
    try:
        import psutil

        now = psutil.Process().memory_info().rss / 2 ** 20
    except ImportError:
        now = None
    return {"rss_mib": now, "peak_rss_mib": peak}


def run_line(line: dict) -> dict:
    """line (from core.commands.batch): name, kind "bvh" | "blend", audio (bytes), audio_name,
    audio_label (for messages), options (generate's arguments but --audio, --out and the files),
    files [{option, name, data (bytes), label}], and for Blender lines blend, blender and batch
    (the batch entry's arguments). Returns name, status "done" | "failed", worker, seconds, error,
    files {file name: bytes}, loads (generators loaded so far in this process) and memory."""
    start = time.perf_counter()
    _announce(line)
    folder = Path(tempfile.mkdtemp(prefix="gesture-batch-"))
    result = {"name": line["name"], "status": "done", "worker": worker_name(), "error": None, "files": {}}
    try:
        audio = folder / "speech" / line["audio_name"]
        audio.parent.mkdir()
        audio.write_bytes(line["audio"])
        if line["kind"] == "blend":
            result["files"] = _blend_line(line, audio, folder)
        else:
            result["files"] = _bvh_line(line, audio, folder)
    except GestureError as error:
        result.update(status="failed", error=_readable(str(error), audio, line))
    except Exception as error:   # a bug or a broken input the checks missed: the line fails, not the batch
        result.update(status="failed", error=_readable(f"internal error ({type(error).__name__}: {error})",
                                                       audio, line))
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    result.update(seconds=time.perf_counter() - start, loads=_loads["count"], memory=_memory())
    if result["status"] != "done":
        result["files"] = {}
    return result


def _readable(message: str, audio: Path, line: dict) -> str:
    """Messages name the manifest's files, not the private copies."""
    message = message.replace(str(audio), line["audio_label"])
    for file, copy in zip(line.get("files", ()), _copies(audio.parent.parent, line)):
        message = message.replace(str(copy), file["label"])
    return message


def _copies(folder: Path, line: dict) -> list:
    """Where the line's input files are written in its private folder."""
    return [folder / f"input{k}" / file["name"] for k, file in enumerate(line.get("files", ()))]


def _bvh_line(line: dict, audio: Path, folder: Path) -> dict:
    from . import generate
    from .cli import _Parser

    out = folder / "out" / f"{line['name']}.bvh"
    out.parent.mkdir()
    argv = ["--audio", str(audio), "--out", str(out), "--quiet", *line["options"]]
    for file, copy in zip(line["files"], _copies(folder, line)):
        copy.parent.mkdir()
        copy.write_bytes(file["data"])
        argv += [file["option"], str(copy)]
    parser = _Parser(prog="python -m core generate")
    generate.add_arguments(parser)
    args = parser.parse_args(argv)
    with _lock, contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        generate.run(args, generators=cached_generator)
    return {path.name: path.read_bytes() for path in generate.take_paths(out, args.takes)}


def _blend_line(line: dict, audio: Path, folder: Path) -> dict:
    out = folder / "out"
    out.mkdir()
    files = [out / f"{line['name']}.blend", out / f"{line['name']}.fbx"]
    arguments = ["--", "--scene", line["blend"], "--audio", str(audio), *line["batch"]]
    for path in files:
        arguments += ["--output", str(path)]
    if line.get("blender"):
        command = [line["blender"], "-b", "--factory-startup", "--python-exit-code", "1",
                   "--python", str(BLENDER_LINE), *arguments]
    else:
        import importlib.util

        if importlib.util.find_spec("bpy") is None:
            raise GestureError(f"this worker's Python ({sys.executable}) has no bpy module; start the worker "
                               "in the project's .venv or pass --blender /path/to/blender")
        command = [sys.executable, str(BLENDER_LINE), *arguments]
    # a private Blender user folder: the checkout's add-on is enabled there, the user's preferences
    # and installed extensions stay out of the line
    environment = {**os.environ, "BLENDER_USER_RESOURCES": str(folder / "blender-user")}
    try:
        completed = subprocess.run(command, capture_output=True, text=True, env=environment, cwd=folder)
    except OSError as error:
        raise GestureError(f"cannot start Blender ({command[0]}): {error.strerror or error}") from error
    if completed.returncode != 0:
        errors = [text for text in completed.stderr.splitlines() if text.startswith("error:")]
        detail = errors[-1].removeprefix("error:").strip() if errors else completed.stderr.strip()[-600:]
        raise GestureError(f"the add-on's batch entry failed (exit status {completed.returncode}): {detail}")
    missing = [path.name for path in files if not path.is_file()]
    if missing:
        raise GestureError(f"the add-on's batch entry wrote no {', '.join(missing)}")
    return {path.name: path.read_bytes() for path in files}
