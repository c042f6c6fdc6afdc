"""The preferences' runtime report: probed off the main thread, drawn from the cache, naming
exactly what the worker Python lacks and which Python and torch it runs."""
import importlib
import importlib.metadata
import importlib.util
import platform
import sys
import threading
from pathlib import Path
from types import SimpleNamespace
from unittest.mock import MagicMock

import bpy


def _modules(addon):
    return (importlib.import_module(f"{addon.__name__}.gesture_addon.preferences"),
            importlib.import_module(f"{addon.__name__}.gesture_addon.runner"))


def _labels(prefs, python_path):
    layout = MagicMock()
    prefs.GestureAddonPreferences.draw(SimpleNamespace(layout=layout, python_path=python_path), bpy.context)
    return [c.kwargs.get("text", "") for c in layout.box.return_value.label.call_args_list]


def test_preferences_are_registered_under_the_extension(addon):
    prefs, _runner = _modules(addon)
    assert prefs.ADDON_PACKAGE == addon.__name__
    assert prefs.get() is not None and prefs.python_path() == ""


def test_draw_shows_the_cache_and_never_waits_for_the_probe(addon, monkeypatch, tmp_path):
    prefs, runner = _modules(addon)
    python = str(tmp_path / "python")
    gate, probed_on = threading.Event(), []

    def slow_probe(path):
        probed_on.append(threading.current_thread())
        gate.wait(60)
        return runner.RuntimeStatus("worker", True, f"worker process: {path}")

    monkeypatch.setattr(runner, "probe_worker", slow_probe)
    monkeypatch.setattr(runner, "missing_in_process", lambda: ["torch"])  # as in a stock Blender
    assert _labels(prefs, python) == ["checking the torch runtime..."]  # returned while the probe waits
    gate.set()
    runner.runtime.refresh_in_background(python).join(60)
    assert _labels(prefs, python) == [f"worker process: {python}"]
    assert probed_on and threading.main_thread() not in probed_on


def test_probe_names_the_missing_package_and_the_versions(addon, tmp_path):
    """An interpreter with torch but a broken soundfile is reported as lacking soundfile."""
    _prefs, runner = _modules(addon)
    shadow = tmp_path / "shadow"
    shadow.mkdir()
    (shadow / "soundfile.py").write_text("raise OSError('sndfile library not found')\n")
    python = tmp_path / "python"
    python.write_text(f'#!/bin/sh\nPYTHONPATH={shadow} exec {sys.executable} "$@"\n')
    python.chmod(0o755)
    status = runner.probe_worker(str(python))
    versions = f"Python {platform.python_version()}, torch {importlib.metadata.version('torch')}"
    assert not status.usable and status.summary == f"the worker Python ({versions}) cannot import soundfile"
    assert "sndfile library not found" in status.hint and "pip install soundfile" in status.hint
    good = runner.probe_worker(sys.executable)
    assert good.usable and good.summary == f"worker process: {sys.executable} ({versions})"
    missing = runner.probe_worker(str(tmp_path / "nonexistent"))
    assert not missing.usable and missing.summary == "the worker Python does not run"


def test_probe_asks_for_the_speech_feature_packages_by_their_pip_names(addon, tmp_path):
    """The VAD's and the pitch's packages are required too; pip knows them as silero-vad and
    praat-parselmouth (PyPI's parselmouth is another package)."""
    _prefs, runner = _modules(addon)
    assert {"silero_vad", "parselmouth"} <= set(runner.REQUIRED)
    shadow = tmp_path / "shadow"
    shadow.mkdir()
    for name in ("silero_vad", "parselmouth"):
        (shadow / f"{name}.py").write_text(f"raise ImportError('no {name}')\n")
    python = tmp_path / "python"
    python.write_text(f'#!/bin/sh\nPYTHONPATH={shadow} exec {sys.executable} "$@"\n')
    python.chmod(0o755)
    status = runner.probe_worker(str(python))
    assert not status.usable and status.summary.endswith("cannot import silero_vad, parselmouth")
    assert "pip install silero-vad praat-parselmouth)" in status.hint


def test_check_runtime_button_refreshes_the_cache(addon):
    _prefs, runner = _modules(addon)
    assert bpy.ops.anim.gesture_check_runtime() == {"FINISHED"}  # torch imports in the test Pythons
    status = runner.runtime.cached("")
    assert status.usable and status.mode == "in-process"
    assert status.summary == f"in process: torch {importlib.metadata.version('torch')} from Blender's Python"


def test_torch_inside_blender_is_preferred_to_the_worker(addon, tmp_path, monkeypatch):
    """torch importable in Blender runs there even with a Worker Python set; torch from the
    extension's wheel folder is named as the bundled wheels (tests/test_platform_extension.py
    installs the real platform zip)."""
    _prefs, runner = _modules(addon)
    status = runner.probe(str(tmp_path / "nonexistent-python"))
    assert status.usable and status.mode == "in-process" and "Worker Python is not used" in status.hint
    torch_site = Path(importlib.util.find_spec("torch").origin).parent.parent
    monkeypatch.setattr(runner, "EXTENSION_WHEELS", torch_site)
    bundled = runner.probe("")
    assert bundled.summary == f"in process: torch {importlib.metadata.version('torch')} from the extension's bundled wheels"


def test_torch_without_safetensors_in_blender_uses_the_worker(addon, monkeypatch):
    """A Blender with torch but no safetensors could not load the checkpoints: not in process."""
    _prefs, runner = _modules(addon)
    monkeypatch.setitem(sys.modules, "safetensors", None)  # `import safetensors` fails
    assert not runner.torch_in_process()
    alone = runner.probe("")
    assert not alone.usable and "cannot import safetensors" in alone.hint
    worker = runner.probe(sys.executable)  # the probe runs in its own process, which has safetensors
    assert worker.usable and worker.mode == "worker"


def test_a_pending_probe_does_not_keep_blender_from_quitting(tmp_path):
    """The probe of a Worker Python that hangs must not hold the process at exit (`blender -b`)."""
    import os
    import signal
    import subprocess

    hanging = tmp_path / "python"
    pid_file = tmp_path / "probe.pid"
    hanging.write_text(f"#!/bin/sh\necho $$ > {pid_file}\nexec sleep 300\n")
    hanging.chmod(0o755)
    script = tmp_path / "run.py"
    script.write_text(
        "import sys\n"
        "sys.modules['torch'] = None\n"  # as in a stock Blender: the worker Python is probed
        f"sys.path.insert(0, {str(Path(__file__).resolve().parent)!r})\n"
        "import bpy, addon_helpers as h\n"
        "h.enable_addon()\n"
        f"bpy.context.preferences.addons[h.PACKAGE].preferences.python_path = {str(hanging)!r}\n"
        "import os, time\n"
        f"while not os.path.exists({str(pid_file)!r}):  # quit while the probe hangs\n"
        "    time.sleep(0.05)\n"
        "print('PROBING', flush=True)\n")
    try:
        result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60,
                                env={**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "user")})
    finally:
        if pid_file.is_file():  # the hanging "interpreter" outlives Blender: end it
            os.kill(int(pid_file.read_text()), signal.SIGTERM)
    assert result.returncode == 0 and "PROBING" in result.stdout, result.stderr[-2000:]
