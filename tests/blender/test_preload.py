"""Preloading in Blender: never under `blender -b` (nothing may race its exit), and a Generate
after the preloading uses the preloaded model (counted loads)."""
import importlib

import pytest

import addon_helpers as h  # noqa: E402

pytestmark = h.needs_diffusion_checkpoint()


def _mods(addon):
    return (importlib.import_module(f"{addon.__name__}.gesture_addon.runner"),
            importlib.import_module(f"{addon.__name__}.gesture_addon.job"),
            importlib.import_module(f"{addon.__name__}.core.models.generator"))


def test_no_preloading_in_background_mode(addon, monkeypatch):
    import bpy

    runner, jobs, _models = _mods(addon)
    assert bpy.app.background
    monkeypatch.setattr(jobs, "preloader", jobs.Preloader())
    monkeypatch.setattr(jobs, "_loaded", {})
    assert not runner.preload("diffusion", "")
    runner.preload_scene_generator()
    assert jobs.preloader._thread is None
    # enabling the add-on registered no timer that would start it
    assert not bpy.app.timers.is_registered(runner.preload_scene_generator)


def test_the_first_generate_uses_the_preloaded_model(addon, scene, monkeypatch):
    pytest.importorskip("torch")
    runner, jobs, models = _mods(addon)
    monkeypatch.setattr(jobs, "preloader", jobs.Preloader())
    monkeypatch.setattr(jobs, "_loaded", {})
    loads = []
    load = models.load_generator

    def counted(kind, checkpoint=None):
        loads.append(kind)
        return load(kind, checkpoint)

    monkeypatch.setattr(models, "load_generator", counted)
    assert jobs.preloader.start("diffusion", "")   # what the panel's first draw does with a UI
    jobs.preloader.join(120)
    assert jobs.preloader.error is None and loads == ["diffusion"]
    rig = h.rigify_metarig()
    job = h.make_job(addon, rig, seconds=1.0)
    assert len(runner.run(job)) == 1
    assert loads == ["diffusion"]
