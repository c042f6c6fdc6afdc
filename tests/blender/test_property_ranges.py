"""Every numeric setting of the Gesture panel and of the Generate operator allows exactly what core
accepts: its ends work in core, and where core has a limit the setting stops there."""
import importlib

import bpy
import numpy as np
import pytest


def _mod(addon, name):
    return importlib.import_module(f"{addon.__name__}.{name}")


def _range(rna, name):
    prop = rna.properties[name]
    return prop.hard_min, prop.hard_max


def _settings():
    return bpy.types.Scene.bl_rna.properties["gesture"].fixed_type


@pytest.fixture(scope="module")
def generators(addon):
    compute = _mod(addon, "gesture_addon.job")
    out = {}
    for kind in ("diffusion", "flow"):
        try:
            out[kind] = compute.load_generator_hook(kind, "")
        except Exception as error:  # noqa: BLE001
            pytest.skip(f"bundled {kind} checkpoint not loadable here: {error}")
    return out


def _audio(seconds=0.2):
    return (0.05 * np.random.default_rng(0).standard_normal(int(16000 * seconds))).astype(np.float32)


def test_operator_allows_what_the_panel_allows(addon):
    """The operator's own parameters (0 = the panel's setting for takes) end where the panel's do."""
    settings = _settings()
    operator = bpy.ops.anim.gesture_generate.get_rna_type()
    assert _range(settings, "takes")[1] == _range(operator, "takes")[1]
    assert _range(settings, "seed") == _range(operator, "seed")


def test_generator_settings_are_what_the_generators_accept(addon, generators):
    settings = _settings()
    errors = _mod(addon, "core.errors")
    generate = _mod(addon, "core.pipeline.generate").generate
    diffusion, flow = generators["diffusion"], generators["flow"]
    low, high = _range(settings, "style_strength")
    for value in (low, high):
        generate(flow, _audio(), style_strength=value)
    with pytest.raises(errors.GestureError, match="style strength"):
        generate(flow, _audio(), style_strength=high + 0.01)  # the slider stops where the flow does
    low, high = _range(settings, "speech_adherence")
    for value in (low, high):  # both ends of the slider run (guidance on the bundled diffusion)
        assert len(generate(diffusion, _audio(0.1), steps=1, speech_adherence=value)) == 1
    for option in ("pause_calm", "emphasis"):   # the speech rhythm's sliders, both generators
        low, high = _range(settings, option)
        for generator in (diffusion, flow):
            fast = {"steps": 1} if "steps" in generator.sampling_options else {}
            for value in (low, high):
                assert len(generate(generator, _audio(0.5), **fast, **{option: value})) == 1
            with pytest.raises(errors.GestureError, match=option.replace("_", " ")):
                generate(generator, _audio(0.5), **{option: high + 0.01})
    low, high = _range(settings, "takes")
    for generator in (diffusion, flow):
        fast = {"steps": 1} if "steps" in generator.sampling_options else {}
        assert len(generate(generator, _audio(0.1), takes=int(high), **fast)) == high
        with pytest.raises(errors.GestureError, match="takes"):
            generate(generator, _audio(), takes=int(low) - 1)
    low, high = _range(settings, "steps")  # the checkpoint's default is the Auto toggle's
    assert low == 1 and settings.properties["steps_auto"].default
    generate(diffusion, _audio(0.1), steps=1)
    schedule = _mod(addon, "core.models.samplers").sampler_timesteps
    assert len(schedule(int(high), int(high))) == high  # the longest schedule (DDPM's) is all steps
    with pytest.raises(errors.GestureError, match="steps"):
        schedule(int(high), 0)
    low, high = _range(settings, "temperature")  # the checkpoint's default is the Auto toggle's
    assert low == 0.0 and settings.properties["temperature_auto"].default
    for value in (low, high):
        generate(flow, _audio(), temperature=value)
    with pytest.raises(errors.GestureError, match="temperature"):
        generate(flow, _audio(), temperature=-0.01)  # where the slider stops
    low, high = _range(settings, "energy")   # the energy over time, on both generators
    for generator in (diffusion, flow):
        fast = {"steps": 1} if "steps" in generator.sampling_options else {}
        for value in (low, high):
            generate(generator, _audio(0.5), energy=value, **fast)
        with pytest.raises(errors.GestureError, match="energy"):
            generate(generator, _audio(0.5), energy=high + 0.01, **fast)
    low, high = _range(settings, "seed")
    for generator in (diffusion, flow):
        generate(generator, _audio(), seed=int(low))
        generate(generator, _audio(), seed=int(high))


def test_key_settings_are_what_the_key_writer_accepts(addon):
    settings = _settings()
    curves = _mod(addon, "gesture_addon.curves")
    t = np.linspace(0, 2 * np.pi, 100)
    values = np.stack([np.cos(t / 4), np.sin(t / 4), np.zeros(100), np.zeros(100)], 1)
    low, high = _range(settings, "tolerance")
    counts = [len(curves.reduce_keys(values, "QUATERNION", tolerance).indices) for tolerance in (low, high)]
    assert counts[0] > counts[1] >= 2
    keyframes = _mod(addon, "gesture_addon.keyframes")
    low, high = _range(settings, "blend_in")
    assert low == 0.0
    assert keyframes.blend_frames(keyframes.WriteOptions(blend_in=high, blend_out=high), 24.0, 48) == (24.0, 24.0)
