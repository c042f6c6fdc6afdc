"""The real generators through the add-on: a style reference Action changes either generator's output, and
the worker process gives the same keys as running in process. Uses a tiny flow model trained for
three steps on the shared data (an untrained-quality model: these tests check plumbing, not quality)."""
import importlib
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import addon_helpers as h  # noqa: E402


@pytest.fixture(scope="module")
def tiny_flow(tmp_path_factory):
    pytest.importorskip("torch")
    root = h.shared_path()
    from core.training.dataset import load_dataset
    from core.training.flow import prepare_flow_training
    from core.training import TrainConfig, fit

    out = tmp_path_factory.mktemp("flow")
    dataset = load_dataset(root)
    model, train, val, config = prepare_flow_training(
        dataset, window=24, stride=60,
        model_overrides=dict(history=3, lookahead=4, steps=2, hidden=16, tcn_channels=8, global_dim=8,
                             audio_tcn_dilations=(1, 2), lambda_perceptual=0.0))
    fit(model, train, val, TrainConfig(steps=3, batch_size=4, warmup_steps=1, log_every=1, val_every=3,
                                       val_batch_size=64, ema_decay=None, checkpoint_every_minutes=None),
        out, config, log=lambda line: None)
    return out / "model.safetensors"


def _keys(addon, obj):
    return {(c.data_path, c.array_index): h.played(c, *c.range()) for c in h.generated_curves(obj)}


@pytest.mark.parametrize("generator", ["FLOW", "DIFFUSION"])
def test_style_action_changes_the_output(scene, addon, tiny_flow, tmp_path, generator):
    h.needs_audaspace()
    style_rig = h.import_bvh(h.shared_path("bandai", "dataset-1_bye_happy_001.bvh"), frame_start=1,
                             update_scene_fps=False, update_scene_duration=False)
    style_action = style_rig.animation_data.action
    rig = h.rigify_metarig()
    h.add_sound_strip(scene, h.write_wav(tmp_path / "s.wav", 2.0))
    if generator == "FLOW":
        scene.gesture.checkpoint = str(tiny_flow)
    else:
        scene.gesture.steps = 2  # the bundled diffusion checkpoint, few steps: plumbing only
    assert bpy.ops.anim.gesture_generate(armature=rig.name, generator=generator, seed=2) == {"FINISHED"}
    plain = _keys(addon, rig)
    assert bpy.ops.anim.gesture_generate(armature=rig.name, generator=generator, seed=2) == {"FINISHED"}
    again = _keys(addon, rig)
    assert bpy.ops.anim.gesture_generate(armature=rig.name, generator=generator, seed=2,
                                         style_action=style_action.name) == {"FINISHED"}
    styled = _keys(addon, rig)
    assert plain.keys() == styled.keys()
    assert all(np.array_equal(plain[k], again[k]) for k in plain)  # same seed, same keys
    assert max(np.abs(plain[k] - styled[k]).max() for k in plain) > 1e-4


def test_worker_process_matches_in_process(scene, addon, tiny_flow, tmp_path):
    jobs = importlib.import_module(f"{addon.__name__}.gesture_addon.job")
    runner = importlib.import_module(f"{addon.__name__}.gesture_addon.runner")
    rig_mod = importlib.import_module(f"{addon.__name__}.gesture_addon.rig")
    gen = importlib.import_module(f"{addon.__name__}.gesture_addon.generate")
    rig = h.rigify_metarig()
    rest = rig_mod.export_rest(rig)
    audio = (0.1 * np.random.default_rng(0).standard_normal(32000)).astype(np.float32)
    job = jobs.Job(audio=audio, frame_start=1, frame_count=48, scene_fps=24.0, rig=rest,
                   rotation_modes=rig_mod.rotation_modes(rig, rest.names),
                   mapping=rig_mod.mapping_for(rig, gen.model_skeleton()), generator="flow",
                   checkpoint=str(tiny_flow), seed=5, takes=2)
    here = jobs.run_job(job)
    seen = []
    there = runner.run_in_worker_process(job, sys.executable, progress=lambda f, m: seen.append(f))
    assert seen and seen[-1] == pytest.approx(1.0)
    assert len(here) == len(there) == 2
    for a, b in zip(here, there):
        for bone in a.channels:
            for path in a.channels[bone]:
                assert np.allclose(a.channels[bone][path], b.channels[bone][path], atol=1e-6)


def test_worker_process_reports_user_errors(addon, tmp_path):
    jobs = importlib.import_module(f"{addon.__name__}.gesture_addon.job")
    runner = importlib.import_module(f"{addon.__name__}.gesture_addon.runner")
    rc = importlib.import_module(f"{addon.__name__}.gesture_addon.rig_channels")
    errors = importlib.import_module(f"{addon.__name__}.core.errors")
    rest = rc.ArmatureRest(["Hips"], [-1], np.eye(4)[None], np.eye(4))
    job = jobs.Job(audio=np.zeros(16000, np.float32), frame_start=1, frame_count=24, scene_fps=24.0,
                   rig=rest, rotation_modes=["QUATERNION"], mapping={"Hips": "Hips"}, generator="flow",
                   checkpoint=str(tmp_path / "missing.safetensors"))
    with pytest.raises(errors.GestureError, match="checkpoint not found"):
        runner.run_in_worker_process(job, sys.executable)


def test_blender_without_torch_scipy_soundfile_uses_the_worker(tiny_flow, tmp_path):
    """As in a stock Blender (numpy only): the operator reads the scene with numpy, the configured
    worker Python decodes the packed speech, generates and retargets; the keys land on the rig."""
    h.needs_audaspace()
    import os
    import subprocess

    wav = h.write_wav(tmp_path / "s.wav", 1.5)
    script = tmp_path / "run.py"
    script.write_text(
        "import sys\n"
        "for name in ('torch', 'scipy', 'soundfile'):\n"
        "    sys.modules[name] = None\n"
        f"sys.path.insert(0, {str(Path(__file__).resolve().parent)!r})\n"
        "import bpy, addon_helpers as h\n"
        "h.enable_addon()\n"
        "bpy.ops.wm.read_homefile(use_empty=True)\n"
        "rig = h.rigify_metarig()\n"
        f"strip = h.add_sound_strip(bpy.context.scene, {str(wav)!r}, frame_start=3)\n"
        "strip.sound.pack()\n"
        f"bpy.context.preferences.addons[h.PACKAGE].preferences.python_path = {sys.executable!r}\n"
        f"bpy.context.scene.gesture.checkpoint = {str(tiny_flow)!r}\n"
        "assert bpy.ops.anim.gesture_generate(armature=rig.name, generator='FLOW') == {'FINISHED'}\n"
        "assert 'scipy' not in [m for m in sys.modules if sys.modules[m] is not None]\n"
        "import importlib\n"
        "compat = importlib.import_module(h.PACKAGE + '.gesture_addon.compat')\n"
        "curves = compat.action_fcurves(h.generated_action(rig))\n"
        "print('KEYS', len(curves), curves[0].keyframe_points[0].co[0], curves[0].keyframe_points[-1].co[0])\n")
    result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300,
                            env={**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "user")})
    assert result.returncode == 0, result.stderr[-3000:]
    line = next(x for x in result.stdout.splitlines() if x.startswith("KEYS"))
    _, count, first, last = line.split()
    assert int(count) > 20 and float(first) == 3 and float(last) == 3 + 36 - 1  # 1.5 s at 24 fps
