"""Where generation runs: torch in Blender's interpreter (worker thread in the UI, synchronously
under `blender -b`) or, when torch does not import there, the bundled core in a worker process on
the interpreter set in the preferences, exchanging arrays through .npz files (no pickle)."""
import importlib.util
import os
import subprocess
import sys
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import compute
from ..core.errors import Cancelled, GestureError

ADDON_ROOT = Path(__file__).resolve().parent.parent
WORKER = Path(__file__).resolve().parent / "worker.py"


@dataclass
class RuntimeStatus:
    mode: str        # "in-process" | "worker" | "none"
    usable: bool
    summary: str
    hint: str = ""


def available(name: str) -> bool:
    """Whether `import name` can work in this interpreter (without importing it)."""
    if name in sys.modules:
        return sys.modules[name] is not None
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def torch_in_process() -> bool:
    return all(available(name) for name in ("torch", "scipy", "soundfile"))


def _check_interpreter(path: str):
    try:
        result = subprocess.run([path, "-c", "import torch, numpy, scipy, soundfile; print(torch.__version__)"],
                                capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as error:
        return False, str(error)
    return result.returncode == 0, (result.stdout.strip() or result.stderr.strip().splitlines()[-1:] or [""])[-1]


_STATUS_CACHE = {}


def runtime_status(python_path: str = "", refresh: bool = False) -> RuntimeStatus:
    if torch_in_process():
        return RuntimeStatus("in-process", True, "torch runs inside Blender")
    if python_path:
        key = python_path
        if refresh or key not in _STATUS_CACHE:
            _STATUS_CACHE[key] = _check_interpreter(python_path)
        ok, detail = _STATUS_CACHE[key]
        if ok:
            return RuntimeStatus("worker", True, f"worker process: {python_path} (torch {detail})")
        return RuntimeStatus("none", False, "the worker Python cannot import torch",
                             f"{detail}\nInstall torch, numpy, scipy and soundfile for that interpreter.")
    return RuntimeStatus("none", False, "no torch runtime found",
                         "torch is not importable inside Blender. Set 'Worker Python' to an interpreter\n"
                         "with torch, numpy, scipy and soundfile (e.g. the project's .venv/bin/python).")


def require_runtime(python_path: str) -> RuntimeStatus:
    status = runtime_status(python_path)
    if not status.usable:
        raise GestureError(f"{status.summary}: {status.hint.replace(chr(10), ' ')} "
                           "(Edit > Preferences > Add-ons > Speech Gestures).")
    return status


def run_in_worker_process(job, python_path: str, progress=None, should_cancel=None):
    """Run `job` with `python_path worker.py request.npz result.npz`; progress lines on stdout."""
    with tempfile.TemporaryDirectory(prefix="gesture-job-") as folder:
        request, result = os.path.join(folder, "request.npz"), os.path.join(folder, "result.npz")
        np.savez(request, **job.to_arrays())
        process = subprocess.Popen([python_path, str(WORKER), request, result], stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True, cwd=folder)
        import queue

        errors, lines = [], queue.Queue()
        reader = threading.Thread(target=lambda: errors.extend(process.stderr.readlines()), daemon=True)
        reader.start()
        pump = threading.Thread(target=lambda: [lines.put(x) for x in process.stdout] + [lines.put(None)],
                                daemon=True)
        pump.start()
        try:
            while True:  # poll: Esc cancels even while the worker prints nothing (e.g. importing torch)
                if should_cancel is not None and should_cancel():
                    process.terminate()
                    raise Cancelled("generation cancelled")
                try:
                    line = lines.get(timeout=0.1)
                except queue.Empty:
                    continue
                if line is None:
                    break
                if line.startswith("PROGRESS ") and progress is not None:
                    fraction, _, message = line[9:].partition(" ")
                    progress(float(fraction), message.strip())
            process.wait()
        finally:
            if process.poll() is None:
                process.kill()
                process.wait()
        reader.join(timeout=5)
        if process.returncode == 3:
            raise GestureError("".join(errors).strip().splitlines()[-1] if errors else "generation failed")
        if process.returncode != 0:
            raise GestureError("the worker process failed: " + ("".join(errors[-5:]).strip() or
                                                                f"exit code {process.returncode}"))
        with np.load(result, allow_pickle=False) as arrays:
            return compute.results_from_arrays({k: arrays[k] for k in arrays.files})


def run(job, python_path: str = "", progress=None, should_cancel=None):
    """Synchronous: in process when torch imports here, else in the worker process."""
    if torch_in_process():
        return compute.run_job(job, progress, should_cancel)
    require_runtime(python_path)
    return run_in_worker_process(job, python_path, progress, should_cancel)


class BackgroundJob:
    """Runs `run(job)` in a thread; the modal operator polls it from Blender's main thread.
    The thread never touches bpy."""

    def __init__(self, job, python_path: str = ""):
        self.job = job
        self.python_path = python_path
        self.progress = 0.0
        self.message = "starting"
        self.results = None
        self.error = None
        self.cancel_requested = False
        self._thread = threading.Thread(target=self._main, daemon=True)

    def start(self):
        self._thread.start()
        return self

    def _report(self, fraction, message):
        self.progress, self.message = float(fraction), message

    def _main(self):
        try:
            self.results = run(self.job, self.python_path, self._report, lambda: self.cancel_requested)
        except BaseException as error:  # handed to the main thread, which reports it
            self.error = error

    @property
    def done(self) -> bool:
        return not self._thread.is_alive()

    def cancel(self):
        self.cancel_requested = True

    def join(self, timeout=None):
        self._thread.join(timeout)


def python_executable_hint() -> str:
    return sys.executable
