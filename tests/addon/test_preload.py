"""gesture_addon.job.Preloader: the model loads in a background thread before the first Generate,
which then uses it; a failure is reported, not raised, and Generate reports its own (no bpy)."""
import threading

import pytest

from conftest import addon_module

jobs = addon_module("gesture_addon.job")
models = addon_module("core.models.generator")
errors = addon_module("core.errors")


class FakeGenerator:
    kind = "diffusion"


@pytest.fixture()
def loads(monkeypatch):
    """Counted loads of a stand-in generator (no warm-up run), a fresh preloader, nothing loaded."""
    calls = []

    def load(kind, checkpoint=None):
        calls.append((kind, checkpoint))
        return FakeGenerator()

    monkeypatch.setattr(models, "load_generator", load)
    monkeypatch.setattr(jobs, "warm_up", lambda generator: None)
    monkeypatch.setattr(jobs, "preloader", jobs.Preloader())
    monkeypatch.setattr(jobs, "_loaded", {})
    return calls


def test_the_first_generate_uses_the_preloaded_model(loads):
    assert jobs.preloader.start("diffusion", "")
    jobs.preloader.join(10)
    assert not jobs.preloader.loading and jobs.preloader.error is None
    assert jobs.generator_loaded("diffusion", "")
    preloaded = next(iter(jobs._loaded.values()))
    assert jobs.load_generator_hook("diffusion", "") is preloaded   # what run_job asks for
    assert len(loads) == 1
    assert not jobs.preloader.start("diffusion", "")   # loaded: nothing to do


def test_a_generate_during_the_preloading_waits_for_its_model(loads, monkeypatch):
    release, entered = threading.Event(), threading.Event()
    slow = models.load_generator

    def load(kind, checkpoint=None):
        entered.set()
        release.wait(10)
        return slow(kind, checkpoint)

    monkeypatch.setattr(models, "load_generator", load)
    jobs.preloader.start("diffusion", "")
    assert entered.wait(10) and jobs.preloader.loading
    got = []
    generate = threading.Thread(target=lambda: got.append(jobs.load_generator_hook("diffusion", "")))
    generate.start()
    release.set()
    generate.join(10)
    jobs.preloader.join(10)
    assert len(loads) == 1 and got[0] is next(iter(jobs._loaded.values()))


def test_a_failed_preloading_is_reported_and_generate_reports_its_own(loads, monkeypatch):
    def broken(kind, checkpoint=None):
        raise errors.GestureError("the checkpoint is damaged; choose another")

    monkeypatch.setattr(models, "load_generator", broken)
    jobs.preloader.start("diffusion", "")
    jobs.preloader.join(10)
    assert not jobs.preloader.loading
    assert jobs.preloader.error == "the checkpoint is damaged; choose another"
    assert not jobs.preloader.start("diffusion", "")   # not retried on every draw
    with pytest.raises(errors.GestureError, match="damaged"):
        jobs.load_generator_hook("diffusion", "")


def test_an_unexpected_failure_is_named(loads, monkeypatch):
    def crash(kind, checkpoint=None):
        raise MemoryError("out of memory")

    monkeypatch.setattr(models, "load_generator", crash)
    jobs.preloader.start("flow", "")
    jobs.preloader.join(10)
    assert jobs.preloader.error == "MemoryError: out of memory"


def test_the_preloading_thread_never_keeps_the_process_alive(loads, monkeypatch):
    release = threading.Event()
    monkeypatch.setattr(jobs, "warm_up", lambda generator: release.wait(10))
    jobs.preloader.start("diffusion", "")
    assert jobs.preloader._thread.daemon
    release.set()
    jobs.preloader.join(10)


def test_the_warm_up_runs_the_real_pipeline_once():
    generator = models.load_generator("diffusion")
    jobs.warm_up(generator)   # raises if any part of the pipeline fails on a second of noise
