"""Where generation runs: torch in Blender's interpreter (worker thread in the UI, synchronously
under `blender -b`) or, when torch does not import there, the bundled core in a worker process on
the interpreter set in the preferences, exchanging arrays through .npz files (no pickle)."""
import collections
import importlib.metadata
import importlib.util
import json
import os
import queue
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import job as jobs
from .job import results_from_arrays, run_job
from ..core.errors import Cancelled, GestureError

WORKER = Path(__file__).resolve().parent / "worker.py"


# What generation imports, in Blender or in the worker (safetensors loads the checkpoints;
# silero_vad holds the VAD's weights and parselmouth the pitch of the speech features).
REQUIRED = ("torch", "numpy", "scipy", "soundfile", "safetensors", "silero_vad", "parselmouth")
# pip's name where it is not the import name (PyPI's "parselmouth" is another package)
PIP_NAMES = {"silero_vad": "silero-vad", "parselmouth": "praat-parselmouth"}
# Run by the worker Python: what imports there, with versions, as one JSON line.
PROBE = """
import json, sys
found, missing = {}, {}
for name in %r:
    try:
        found[name] = getattr(__import__(name), "__version__", "")
    except Exception as error:
        missing[name] = f"{type(error).__name__}: {error}"
print(json.dumps({"python": sys.version.split()[0], "found": found, "missing": missing}))
""" % (REQUIRED,)
PREFERENCES_PLACE = "(Edit > Preferences > Add-ons > Speech Gestures)"


@dataclass
class RuntimeStatus:
    mode: str        # "in-process" | "worker" | "none" | "checking"
    usable: bool
    summary: str
    hint: str = ""

    @property
    def icon(self) -> str:
        return "CHECKMARK" if self.usable else "TIME" if self.mode == "checking" else "ERROR"


def available(name: str) -> bool:
    """Whether `import name` can work in this interpreter (without importing it)."""
    if name in sys.modules:
        return sys.modules[name] is not None
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def missing_in_process() -> list:
    return [name for name in REQUIRED if not available(name)]


def torch_in_process() -> bool:
    return not missing_in_process()


def probe_worker(python_path: str) -> RuntimeStatus:
    """Run the worker Python once (up to 60 s) and say what it lacks. Never call it from draw()."""
    try:
        result = subprocess.run([python_path, "-c", PROBE], capture_output=True, text=True, timeout=60)
        lines = result.stdout.strip().splitlines() or result.stderr.strip().splitlines() or [""]
        report = json.loads(lines[-1]) if result.returncode == 0 else None
        detail = lines[-1] or f"exit code {result.returncode}"
    except (OSError, subprocess.TimeoutExpired, ValueError) as error:
        report, detail = None, str(error)
    if report is None:
        return RuntimeStatus("none", False, "the worker Python does not run",
                             f"{python_path}: {detail}\nSet 'Worker Python' to a Python 3 interpreter.")
    versions = f"Python {report['python']}"
    if "torch" in report["found"]:
        versions += f", torch {report['found']['torch']}"
    missing = report["missing"]
    if not missing:
        return RuntimeStatus("worker", True, f"worker process: {python_path} ({versions})")
    names = ", ".join(missing)
    return RuntimeStatus("none", False, f"the worker Python ({versions}) cannot import {names}",
                         "\n".join(f"{name}: {error}" for name, error in missing.items()) +
                         f"\nInstall {names} for that interpreter ({python_path} -m pip install "
                         f"{' '.join(PIP_NAMES.get(name, name) for name in missing)}).")


def _extension_wheels_dir() -> Path:
    """Where Blender installs the wheels of extensions, the platform zip's torch among them
    (addon_utils: <extensions>/.local/lib/pythonX.Y/site-packages). Read once, on the main
    thread: runner is imported when the add-on registers."""
    import bpy

    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    return Path(bpy.utils.user_resource("EXTENSIONS")) / ".local" / "lib" / version / "site-packages"


EXTENSION_WHEELS = _extension_wheels_dir()


def in_process_torch() -> tuple:
    """(version, where from) of the torch Blender imports, without importing it: the version
    from the metadata next to the package that would load (Blender's own Python may have
    another torch elsewhere on sys.path)."""
    module = sys.modules.get("torch")
    origin = getattr(module, "__file__", None) or importlib.util.find_spec("torch").origin
    site = Path(origin).resolve().parent.parent
    found = next(iter(importlib.metadata.distributions(name="torch", path=[str(site)])), None)
    version = found.version if found is not None else getattr(module, "__version__", "(version unknown)")
    bundled = site == EXTENSION_WHEELS.resolve()
    return version, "the extension's bundled wheels" if bundled else "Blender's Python"


def probe(python_path: str = "") -> RuntimeStatus:
    """The runtime Generate would use, checked now (may run the worker Python: not from draw()):
    torch inside Blender (its own or the platform zip's wheels) first, else the Worker Python."""
    missing = missing_in_process()
    if not missing:
        version, source = in_process_torch()
        return RuntimeStatus("in-process", True, f"in process: torch {version} from {source}",
                             "The Worker Python is not used while torch imports inside Blender." if python_path else "")
    if python_path:
        return probe_worker(python_path)
    return RuntimeStatus("none", False, "no torch runtime found",
                         f"Blender's Python cannot import {', '.join(missing)}. Install the platform zip of the "
                         "add-on, or set\n'Worker Python' to an interpreter with "
                         f"{', '.join(REQUIRED)} (e.g. the project's .venv/bin/python).")


class RuntimeCache:
    """Probe results by worker path, filled by background threads and read by draw(): draw never
    waits on a subprocess. Daemon threads, so a pending probe never keeps `blender -b` from quitting."""

    def __init__(self):
        self._lock = threading.Lock()
        self._results = {}
        self._probing = {}

    def refresh(self, python_path: str = "") -> RuntimeStatus:
        """Probe now and remember the result (the Check Runtime button; a generation thread)."""
        status = probe(python_path)
        with self._lock:
            self._results[python_path] = status
        return status

    def refresh_in_background(self, python_path: str = "") -> threading.Thread:
        with self._lock:
            thread = self._probing.get(python_path)
            if thread is None or not thread.is_alive():
                thread = threading.Thread(target=self.refresh, args=(python_path,), daemon=True,
                                          name="gesture runtime probe")
                self._probing[python_path] = thread
                thread.start()
        return thread

    def cached(self, python_path: str = "") -> RuntimeStatus:
        """The last result without waiting (for draw()); a first look starts a background probe."""
        with self._lock:
            status = self._results.get(python_path)
        if status is None:
            self.refresh_in_background(python_path)
            status = RuntimeStatus("checking", False, "checking the torch runtime...")
        return status

    def usable(self, python_path: str = "") -> RuntimeStatus:
        """A usable cached result, else a probe now (off the main thread, or under `blender -b`)."""
        with self._lock:
            status = self._results.get(python_path)
        return status if status is not None and status.usable else self.refresh(python_path)


runtime = RuntimeCache()


def require_runtime(python_path: str) -> RuntimeStatus:
    status = runtime.usable(python_path)
    if not status.usable:
        raise GestureError(f"{status.summary}: {status.hint.replace(chr(10), ' ')} {PREFERENCES_PLACE}.")
    return status


class _WorkerGone(GestureError):
    def __init__(self, message, started):
        super().__init__(message)
        self.started = started  # it had begun the job (then the job is not run again)


class WorkerProcess:
    """One persistent worker process (`python worker.py` on the preferences' interpreter): started
    on first use, started again when it has died or the interpreter changed, stopped by `stop()`
    (unregister). The model stays loaded in it between Generates. One job at a time."""

    READY_TIMEOUT = 120.0   # seconds for a cold interpreter to import numpy and the core
    CANCEL_TIMEOUT = 10.0   # seconds a cancelled job may take to stop before the process is killed

    def __init__(self):
        self._lock = threading.Lock()
        self._process = None
        self._python = None
        self._lines = None
        self._errors = collections.deque(maxlen=40)
        self._jobs = 0

    @property
    def pid(self):
        return self._process.pid if self._process is not None and self._process.poll() is None else None

    def _start(self, python_path):
        process = subprocess.Popen([python_path, str(WORKER)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True, bufsize=1, cwd=tempfile.gettempdir())
        lines, errors = queue.Queue(), collections.deque(maxlen=40)
        threading.Thread(target=lambda: [lines.put(x) for x in process.stdout] + [lines.put(None)],
                         daemon=True, name="gesture worker stdout").start()
        threading.Thread(target=lambda: errors.extend(process.stderr), daemon=True,
                         name="gesture worker stderr").start()
        self._process, self._python, self._lines, self._errors = process, python_path, lines, errors
        self._expect_ready()

    def _expect_ready(self):
        try:
            line = self._lines.get(timeout=self.READY_TIMEOUT)
        except queue.Empty:
            line = None
        if line is None or line.strip() != "READY":
            self.stop()
            raise GestureError("the worker process did not start: " + self._stderr_tail())

    def _stderr_tail(self):
        return "".join(list(self._errors)[-5:]).strip() or "no message"

    def _send(self, line):
        self._process.stdin.write(line + "\n")
        self._process.stdin.flush()

    def run(self, job, python_path, progress=None, should_cancel=None):
        with self._lock, tempfile.TemporaryDirectory(prefix="gesture-job-") as folder:
            request, result = os.path.join(folder, "request.npz"), os.path.join(folder, "result.npz")
            np.savez(request, **job.to_arrays())
            for attempt in (1, 2):  # a worker found dead before it took the job is started again
                if self._process is not None and (self._process.poll() is not None or self._python != python_path):
                    self.stop()  # died, or another interpreter chosen: a fresh one
                if self._process is None:
                    self._start(python_path)
                self._jobs += 1
                try:
                    self._send("RUN " + json.dumps({"id": self._jobs, "request": request, "result": result}))
                    self._await(progress, should_cancel)
                    break
                except _WorkerGone as gone:
                    if gone.started or attempt == 2:
                        raise
                except OSError:  # broken pipe: it died just now
                    self.stop()
                    if attempt == 2:
                        raise GestureError("the worker process could not be reached: " + self._stderr_tail()) from None
            with np.load(result, allow_pickle=False) as arrays:
                return results_from_arrays({k: arrays[k] for k in arrays.files})

    def _await(self, progress, should_cancel):
        deadline, started = None, False
        while True:  # poll: Esc cancels even while the worker prints nothing (e.g. importing torch)
            if deadline is None and should_cancel is not None and should_cancel():
                self._send(f"CANCEL {self._jobs}")
                deadline = time.monotonic() + self.CANCEL_TIMEOUT
            if deadline is not None and time.monotonic() > deadline:
                self.stop()
                raise Cancelled("generation cancelled")
            try:
                line = self._lines.get(timeout=0.1)
            except queue.Empty:
                continue
            if line is None:
                self._process.wait()
                code = self._process.returncode
                self.stop()
                raise _WorkerGone(f"the worker process stopped (exit code {code}): {self._stderr_tail()}; "
                                  "Generate again starts a new one.", started)
            verb, _, rest = line.rstrip("\n").partition(" ")
            started = True
            if verb == "PROGRESS" and progress is not None:
                fraction, _, message = rest.partition(" ")
                progress(float(fraction), message.strip())
            elif verb == "DONE":
                return
            elif verb == "CANCELLED":
                raise Cancelled("generation cancelled")
            elif verb == "ERROR":
                raise GestureError(rest)
            elif verb == "CRASH":
                raise GestureError(f"the worker process failed: {rest}")

    def stop(self):
        """Ask the worker to quit (it also quits when Blender's end of the pipe closes); kill it if
        it does not within a few seconds."""
        process, self._process = self._process, None
        if process is None:
            return
        try:
            if process.poll() is None:
                process.stdin.write("QUIT\n")
                process.stdin.flush()
            process.stdin.close()
            process.wait(timeout=3)
        except (OSError, ValueError, subprocess.TimeoutExpired):
            process.kill()
            process.wait()


worker = WorkerProcess()


def run_in_worker_process(job, python_path: str, progress=None, should_cancel=None):
    """Run `job` in the persistent worker process on `python_path`."""
    return worker.run(job, python_path, progress, should_cancel)


def stop_worker():
    worker.stop()


def run(job, python_path: str = "", progress=None, should_cancel=None):
    """Synchronous: in process when torch imports here, else in the worker process."""
    if torch_in_process():
        return run_job(job, progress, should_cancel)
    require_runtime(python_path)
    return run_in_worker_process(job, python_path, progress, should_cancel)


def preload(kind: str = "diffusion", checkpoint: str = "") -> bool:
    """Load the generator in a background thread where torch runs in Blender (jobs.preloader), so
    that the first Generate finds it loaded; never under `blender -b`, whose scripts generate at
    once (and whose exit no thread may race). Never waits: draw() calls it."""
    import bpy

    if bpy.app.background or jobs.preloader.asked(kind, checkpoint) or not torch_in_process():
        return False
    return jobs.preloader.start(kind, checkpoint)


def preload_scene_generator():
    """bpy.app.timers callback after the add-on is enabled: the current scene's generator."""
    import bpy

    settings = getattr(getattr(bpy.context, "scene", None), "gesture", None)
    if settings is not None:
        preload(settings.generator.lower(), settings.checkpoint)
    else:
        preload()
    return None   # once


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

