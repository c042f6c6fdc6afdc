"""The sidebar panels' draw code. Headless there is no region to draw into: draw() runs on a
recording layout and the tests read what it asked for."""
import importlib
import sys
from pathlib import Path
from types import SimpleNamespace
from unittest.mock import MagicMock

import bpy

sys.path.insert(0, str(Path(__file__).resolve().parent))
import addon_helpers as h  # noqa: E402


def _draw(panel, context=None):
    layout = MagicMock()
    panel.draw(SimpleNamespace(layout=layout), context or bpy.context)
    return [str(c) for c in layout.mock_calls]


def _asked(calls, text):
    return any(text in c for c in calls)


def test_main_panel_offers_generate_or_shows_progress(scene, addon):
    import json

    ui = importlib.import_module(f"{addon.__name__}.ui.panel")
    defaults = {kind: json.loads((h.REPO / "checkpoints" / kind / "model.config.json").read_text())
                for kind in ("diffusion", "flow")}   # the bundled checkpoints' own sampling defaults
    h.rigify_metarig()
    for generator in ("DIFFUSION", "FLOW"):
        scene.gesture.generator = generator
        for running in (False, True):
            scene.gesture.running = running
            calls = _draw(ui.VIEW3D_PT_gesture_main)
            assert _asked(calls, "'anim.gesture_generate'") == (not running)
            assert _asked(calls, "Esc to cancel") == running
            # Auto: the checkpoint's own value, no magic number (Steps 0, Temperature -1)
            assert _asked(calls, "'steps_auto'") == (generator == "DIFFUSION")
            assert _asked(calls, f"Steps: {defaults['diffusion']['default_steps']:d} (checkpoint)") == (generator == "DIFFUSION")
            assert _asked(calls, "'speech_adherence'") == (generator == "DIFFUSION")
            assert _asked(calls, "'temperature_auto'") == (generator == "FLOW")
            assert _asked(calls, f"Temperature: {defaults['flow']['default_temperature']:.2f} (checkpoint)") == (
                generator == "FLOW")
            assert _asked(calls, "'pause_calm'") and _asked(calls, "'emphasis'")   # both generators
            assert _asked(calls, "prop_decorator(bpy.data.scenes['Scene'].gesture, 'energy')")   # keyable
            assert _asked(calls, "'follow_keys'")
    scene.gesture.running = False
    scene.gesture.steps_auto = scene.gesture.temperature_auto = False
    for generator, name in (("DIFFUSION", "'steps'"), ("FLOW", "'temperature'")):
        scene.gesture.generator = generator
        assert _asked(_draw(ui.VIEW3D_PT_gesture_main), name)   # the value itself once Auto is off


def test_main_panel_shows_an_unusable_runtime_from_the_cache(scene, addon, monkeypatch):
    ui = importlib.import_module(f"{addon.__name__}.ui.panel")
    runner = importlib.import_module(f"{addon.__name__}.gesture_addon.runner")
    broken = runner.RuntimeStatus("none", False, "no torch runtime found")
    monkeypatch.setattr(runner.runtime, "cached", lambda python_path="": broken)
    assert _asked(_draw(ui.VIEW3D_PT_gesture_main), "no torch runtime found")


def test_style_panel_offers_the_reference_for_both_generators(scene, addon):
    ui = importlib.import_module(f"{addon.__name__}.ui.panel")
    for generator in ("DIFFUSION", "FLOW"):
        scene.gesture.generator = generator
        calls = _draw(ui.VIEW3D_PT_gesture_style)
        assert _asked(calls, "'style_action'") and _asked(calls, "'style_strength'")
        assert not _asked(calls, "needs the Flow generator")


def test_mapping_panel_lists_the_saved_mapping(scene, addon):
    ui = importlib.import_module(f"{addon.__name__}.ui.panel")
    assert _asked(_draw(ui.VIEW3D_PT_gesture_mapping), "Select an armature")
    rig = h.rigify_metarig()
    calls = _draw(ui.VIEW3D_PT_gesture_mapping)
    assert _asked(calls, "Automatic") and not _asked(calls, "template_list")
    bpy.ops.anim.gesture_detect_mapping(armature=rig.name)
    assert _asked(_draw(ui.VIEW3D_PT_gesture_mapping), "template_list")
    layout = MagicMock()
    item = rig.gesture_rig.mapping[0]
    ui.GESTURE_UL_bone_mapping.draw_item(None, bpy.context, layout, rig.gesture_rig, item, 0, None, "", 0)
    layout.row.return_value.prop_search.assert_called_once_with(item, "bone", rig.data, "bones", text="")


def test_main_panel_offers_legs_head_hands_and_says_when_no_legs_are_mapped(scene, addon):
    ui = importlib.import_module(f"{addon.__name__}.ui.panel")
    rig = h.rigify_metarig()
    calls = _draw(ui.VIEW3D_PT_gesture_main)
    assert _asked(calls, "'legs'") and _asked(calls, "'head'") and _asked(calls, "'hands'")
    assert not _asked(calls, "No leg bones mapped")
    bpy.ops.object.mode_set(mode="EDIT")      # the same rig without its legs
    for name in [b.name for b in rig.data.edit_bones if b.name.startswith(("thigh", "shin", "foot", "toe", "heel"))]:
        rig.data.edit_bones.remove(rig.data.edit_bones[name])
    bpy.ops.object.mode_set(mode="OBJECT")
    assert _asked(_draw(ui.VIEW3D_PT_gesture_main), "No leg bones mapped: legs untouched")


def test_every_setting_has_a_tooltip_and_greyed_legs_say_why(scene, addon):
    ui = importlib.import_module(f"{addon.__name__}.ui.panel")
    settings = bpy.types.Scene.bl_rna.properties["gesture"].fixed_type
    shown = [name for name in settings.properties.keys()
             if name not in ("rna_type", "running", "progress", "status")]
    assert [name for name in shown if not settings.properties[name].description] == []
    h.rigify_metarig()
    scene.gesture.body_parts = "UPPER"
    assert _asked(_draw(ui.VIEW3D_PT_gesture_main), "Upper Body leaves both as they are")
    scene.gesture.body_parts = "ALL"
    assert not _asked(_draw(ui.VIEW3D_PT_gesture_main), "Upper Body leaves both as they are")
