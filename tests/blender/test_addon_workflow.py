"""The animator's workflow around Generate: result options through the operator, take switching,
linked rigs, Edit Mode, and scene changes while a UI generation runs (nothing written, a clear
report, no traceback)."""
import importlib
import sys
from pathlib import Path
from types import SimpleNamespace
from unittest.mock import MagicMock

import bpy
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import addon_helpers as h  # noqa: E402


def _mod(addon, name):
    return importlib.import_module(f"{addon.__name__}.{name}")


@pytest.fixture
def speech_rig(scene, addon, monkeypatch, tmp_path):
    h.needs_audaspace()
    h.use_double(monkeypatch, addon)
    scene.render.fps, scene.render.fps_base = 24, 1.0
    rig = h.rigify_metarig()
    h.add_sound_strip(scene, h.write_wav(tmp_path / "speech.wav", seconds=2.0), frame_start=20)
    return rig


def _forearm(rig, frame):
    bpy.context.scene.frame_set(frame)
    return np.array(rig.pose.bones["forearm.R"].matrix)


def test_operator_options_choose_placement_keys_and_blend(speech_rig, addon):
    keyframes = _mod(addon, "gesture_addon.keyframes")
    rig, scene = speech_rig, bpy.context.scene
    rest = _forearm(rig, 20)
    assert bpy.ops.anim.gesture_generate(armature=rig.name, takes=2, edge_pose="RIG") == {"FINISHED"}
    assert rig.animation_data.action is None  # default: layered on NLA tracks
    assert [t.active for t in keyframes.result_takes(rig, "speech")] == [True, False]
    assert np.allclose(_forearm(rig, 20), rest, atol=1e-5)  # blend-in: the strip's first frame is the rig's own
    reduced = sum(len(c.keyframe_points) for c in h.generated_curves(rig))
    assert bpy.ops.anim.gesture_generate(armature=rig.name, keys="EVERY_FRAME", blend_in=0.0) == {"FINISHED"}
    every = sum(len(c.keyframe_points) for c in h.generated_curves(rig))
    assert reduced < every and not np.allclose(_forearm(rig, 20), rest, atol=1e-3)
    assert bpy.ops.anim.gesture_generate(armature=rig.name, placement="REPLACE", keep_previous=True) == {"FINISHED"}
    assert rig.animation_data.action is not None and rig.animation_data.action.name == "speech seed 0"
    assert any(a.get(keyframes.TAG_KEPT) for a in bpy.data.actions)
    scene.gesture.placement, scene.gesture.keep_previous = "LAYER", False  # the panel's settings apply when unset
    assert bpy.ops.anim.gesture_generate(armature=rig.name) == {"FINISHED"}
    assert rig.animation_data.action is None


def test_take_switching_operator_and_result_panel(speech_rig, addon):
    ui = _mod(addon, "ui.panel")
    rig = speech_rig
    bpy.context.scene.gesture.armature = rig
    assert bpy.ops.anim.gesture_generate(armature=rig.name, takes=3, seed=4) == {"FINISHED"}
    layout = MagicMock()
    ui.VIEW3D_PT_gesture_result.draw(SimpleNamespace(layout=layout), bpy.context)
    calls = [str(c) for c in layout.mock_calls]
    assert sum("anim.gesture_activate_take" in c for c in calls) == 3
    assert any("text='seed 5'" in c and "depress=False" in c for c in calls)
    before = _forearm(rig, 50)
    assert bpy.ops.anim.gesture_activate_take(armature=rig.name, strip="speech", take="seed 5") == {"FINISHED"}
    assert h.generated_action(rig).name == "speech seed 5"
    assert not np.allclose(_forearm(rig, 50), before, atol=1e-4)
    with pytest.raises(RuntimeError, match="no take 'seed 9'"):
        bpy.ops.anim.gesture_activate_take(armature=rig.name, strip="speech", take="seed 9")


def test_edit_mode_is_refused_with_a_clear_message(speech_rig, addon):
    rig = speech_rig
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    before = h.scene_state(bpy.context.scene)
    with pytest.raises(RuntimeError, match="Edit Mode.*Pose or Object Mode"):
        bpy.ops.anim.gesture_generate(armature=rig.name)
    bpy.ops.object.mode_set(mode="POSE")
    assert h.scene_state(bpy.context.scene) == before
    assert bpy.ops.anim.gesture_generate(armature=rig.name) == {"FINISHED"}  # Pose Mode works


def test_linked_rig_needs_a_library_override_and_then_keeps_its_keys(scene, addon, monkeypatch, tmp_path):
    h.needs_audaspace()
    h.use_double(monkeypatch, addon)
    rig = h.rigify_metarig()
    rig.name = "Hero"
    library = tmp_path / "hero.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(library))
    bpy.ops.wm.read_homefile(use_empty=True)
    with bpy.data.libraries.load(str(library), link=True) as (source, target):
        target.objects = ["Hero"]
    linked = target.objects[0]
    bpy.context.scene.collection.objects.link(linked)
    bpy.context.view_layer.objects.active = linked
    h.add_sound_strip(bpy.context.scene, h.write_wav(tmp_path / "s.wav", seconds=1.5), frame_start=1)
    with pytest.raises(RuntimeError, match="linked from .*library override"):
        bpy.ops.anim.gesture_generate(armature="Hero")
    ui = _mod(addon, "ui.panel")
    layout = MagicMock()
    ui.VIEW3D_PT_gesture_main.draw(SimpleNamespace(layout=layout), bpy.context)
    assert any("anim.gesture_make_override" in str(c) for c in layout.mock_calls)
    assert bpy.ops.anim.gesture_make_override(armature="Hero") == {"FINISHED"}
    override = next(o for o in bpy.data.objects if o.name == "Hero" and o.library is None)
    assert override.override_library is not None
    assert bpy.ops.anim.gesture_generate(armature=override.name) == {"FINISHED"}
    bpy.context.scene.frame_set(20)
    moved = np.array(override.pose.bones["forearm.R"].matrix)
    saved = tmp_path / "shot.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(saved))
    bpy.ops.wm.open_mainfile(filepath=str(saved))
    reopened = next(o for o in bpy.data.objects if o.name == "Hero" and o.library is None)
    bpy.context.scene.frame_set(1)
    bpy.context.scene.frame_set(20)
    assert h.generated_action(reopened) is not None
    assert np.allclose(np.array(reopened.pose.bones["forearm.R"].matrix), moved, atol=1e-5)


def _prepared(addon, rig):
    generate = _mod(addon, "gesture_addon.generate")
    runner = _mod(addon, "gesture_addon.runner")
    prepared = generate.prepare(bpy.context, generate.Request(armature=rig.name))
    return generate, prepared, runner.run(prepared.job)


@pytest.mark.parametrize("change, message", [
    ("delete rig", "deleted .*during the generation"),
    ("delete strip", "strip 'speech' was deleted"),
    ("move strip", "moved or trimmed"),
    ("trim strip", "moved or trimmed"),
    ("rotation mode", "bones of 'metarig' changed"),
    ("edit mode", "Edit Mode"),
    ("open file", "another file opened"),
])
def test_scene_changes_during_a_generation_write_nothing(speech_rig, addon, change, message):
    """What the modal operator meets when the user works during a UI generation."""
    rig, scene = speech_rig, bpy.context.scene
    generate, prepared, results = _prepared(addon, rig)
    strip = _mod(addon, "gesture_addon.sound").find_strip(scene, "speech")
    if change == "delete rig":
        bpy.data.objects.remove(rig)
    elif change == "delete strip":
        _mod(addon, "gesture_addon.compat").top_strips(scene).remove(strip)
    elif change == "move strip":
        strip.frame_start += 10
    elif change == "trim strip":
        strip.frame_offset_end = 5
    elif change == "rotation mode":
        rig.pose.bones["forearm.L"].rotation_mode = "XYZ"
    elif change == "edit mode":
        bpy.context.view_layer.objects.active = rig
        bpy.ops.object.mode_set(mode="EDIT")
    elif change == "open file":
        bpy.ops.wm.read_homefile(use_empty=True)
        scene = bpy.context.scene
    before = h.scene_state(scene)
    errors = _mod(addon, "core.errors")
    with pytest.raises(errors.GestureError, match=message):
        generate.finish(prepared, results)
    assert h.scene_state(scene) == before
    assert not any(a.get("gesture_strip") for a in bpy.data.actions)


def test_every_failure_of_the_modal_path_becomes_a_report(addon):
    operator = _mod(addon, "operators.generate").ANIM_OT_gesture_generate
    fake = SimpleNamespace(report=MagicMock(), _finish=MagicMock(side_effect=ReferenceError("StructRNA removed")))
    assert operator._conclude(fake, None, ["results"]) == {"CANCELLED"}
    level, text = fake.report.call_args.args
    assert level == {"ERROR"} and "StructRNA removed" in text
    fake.report.reset_mock()
    assert operator._conclude(fake, KeyError("bone"), None) == {"CANCELLED"}
    assert "generation failed" in fake.report.call_args.args[1]
