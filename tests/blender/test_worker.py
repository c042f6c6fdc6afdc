"""The warm worker: one persistent process serves every Generate (the model stays loaded), is
started again when it dies, cancels without dying, and goes with the add-on. In process, the
loaded model is kept until its checkpoint changes."""
import importlib
import os
import shutil
import signal
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import addon_helpers as h  # noqa: E402

pytestmark = h.needs_diffusion_checkpoint()


def _mods(addon):
    return (importlib.import_module(f"{addon.__name__}.gesture_addon.runner"),
            importlib.import_module(f"{addon.__name__}.gesture_addon.job"),
            importlib.import_module(f"{addon.__name__}.core.errors"))


def _job(addon, rig):
    job = h.make_job(addon, rig, seconds=1.0)
    job.generator, job.steps = "diffusion", 2
    return job


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _same(a, b):
    for x, y in zip(a, b):
        for bone in x.channels:
            for path in x.channels[bone]:
                assert np.allclose(x.channels[bone][path], y.channels[bone][path], atol=1e-6)


def test_one_warm_worker_serves_every_generate(scene, addon):
    pytest.importorskip("torch")
    runner, _jobs, errors = _mods(addon)
    rig = h.rigify_metarig()
    job = _job(addon, rig)
    runner.stop_worker()
    messages = []
    first = runner.run_in_worker_process(job, sys.executable, progress=lambda f, m: messages.append(m))
    pid = runner.worker.pid
    assert pid is not None and "loading the generator" in messages
    messages.clear()
    second = runner.run_in_worker_process(job, sys.executable, progress=lambda f, m: messages.append(m))
    assert runner.worker.pid == pid and "using the loaded generator" in messages
    _same(first, second)
    # Esc: the job stops, the worker stays
    with pytest.raises(errors.Cancelled):
        runner.run_in_worker_process(job, sys.executable, should_cancel=lambda: True)
    assert runner.worker.pid == pid
    # a dead worker is started again on the next Generate
    os.kill(pid, signal.SIGKILL)
    _same(first, runner.run_in_worker_process(job, sys.executable))
    assert runner.worker.pid not in (None, pid)
    # and it goes with the add-on
    pid = runner.worker.pid
    h.disable_addon()
    try:
        assert not _alive(pid)
    finally:
        h.enable_addon()


def test_worker_errors_are_reports_and_it_keeps_serving(scene, addon, tmp_path):
    pytest.importorskip("torch")
    runner, _jobs, errors = _mods(addon)
    rig = h.rigify_metarig()
    job = _job(addon, rig)
    job.checkpoint = str(tmp_path / "missing.safetensors")
    with pytest.raises(errors.GestureError, match="checkpoint not found"):
        runner.run_in_worker_process(job, sys.executable)
    pid = runner.worker.pid
    job.checkpoint = ""
    assert len(runner.run_in_worker_process(job, sys.executable)) == 1 and runner.worker.pid == pid
    with pytest.raises(errors.GestureError, match="did not start"):
        runner.run_in_worker_process(job, "/bin/false")
    runner.stop_worker()


def test_in_process_model_is_kept_until_its_checkpoint_changes(addon, tmp_path):
    pytest.importorskip("torch")
    _runner, jobs, _errors = _mods(addon)
    assert jobs._load_generator("diffusion", "") is jobs._load_generator("diffusion", "")
    copy = tmp_path / "model.safetensors"
    shutil.copy(h.DIFFUSION_CHECKPOINT, copy)
    shutil.copy(h.DIFFUSION_CHECKPOINT.with_name("model.config.json"), tmp_path / "model.config.json")
    loaded = jobs._load_generator("diffusion", str(copy))
    assert jobs.generator_loaded("diffusion", str(copy)) and jobs._load_generator("diffusion", str(copy)) is loaded
    os.utime(copy, ns=(copy.stat().st_atime_ns, copy.stat().st_mtime_ns + 10**9))  # a retrained file
    assert not jobs.generator_loaded("diffusion", str(copy))
    assert jobs._load_generator("diffusion", str(copy)) is not loaded
