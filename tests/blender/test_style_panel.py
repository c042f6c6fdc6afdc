"""The Style Reference panel: a reference Action's measured statistics next to the last take's and
the current settings' target, drawn without waiting and without errors for bad references.
Headless there is no region: draw() runs on a recording layout (see test_panel.py)."""
import importlib
import re
import sys
from pathlib import Path
from types import SimpleNamespace
from unittest.mock import MagicMock

import bpy
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import addon_helpers as h  # noqa: E402

REFERENCE = ("bandai2", "dataset-2_wave-left-hand_youthful_001.bvh")   # waves the left hand up high


def _modules(addon):
    get = lambda name: importlib.import_module(f"{addon.__name__}.{name}")  # noqa: E731
    return get("ui.panel"), get("gesture_addon.style_preview")


def _labels(panel_class):
    layout = MagicMock()
    panel_class.draw(SimpleNamespace(layout=layout), bpy.context)
    return [c.kwargs["text"] for c in layout.mock_calls if c[0].endswith("label") and "text" in c.kwargs]


def _grid(labels, columns):
    """{row label: [numbers]} of the drawn statistics grid (after its header row)."""
    start = labels.index(columns[0]) + len(columns)
    rows = {}
    for i in range(start, len(labels) - len(columns), len(columns) + 1):
        if "(" not in labels[i]:
            break
        rows[labels[i]] = [float(v) for v in labels[i + 1:i + 1 + len(columns)]]
    return rows


def _import_reference(scene):
    reference = h.import_bvh(h.shared_path(*REFERENCE), frame_start=1, use_fps_scale=False,
                             update_scene_fps=True, update_scene_duration=True)
    return reference, reference.animation_data.action


def _display_rows(addon, stats, arm):
    preview = importlib.import_module(f"{addon.__name__}.gesture_addon.style_preview")
    return {f"{label} ({unit})": value for label, value, unit in preview.display_rows(stats, arm)}


def test_the_panel_shows_the_references_statistics_as_core_measures_the_file(scene, addon):
    ui, preview = _modules(addon)
    preview.references.clear()
    _, action = _import_reference(scene)
    target = h.rigify_metarig()
    scene.gesture.armature = target
    scene.gesture.style_action = action
    assert any("measuring" in t for t in _labels(ui.VIEW3D_PT_gesture_style))   # draw() does not wait
    preview.references.measure_now(scene, action, target)
    labels = _labels(ui.VIEW3D_PT_gesture_style)
    shown = _grid(labels, ["Reference"])
    # core, straight from the BVH file (not through Blender): the same numbers
    from core.motion.bvh import read_bvh
    from core.pipeline.style import STATISTICS_FPS, reference_statistics
    from core.motion.zeggs import zeggs_upper9_skeleton

    expected = reference_statistics(read_bvh(h.shared_path(*REFERENCE)), zeggs_upper9_skeleton(), STATISTICS_FPS)
    arm = preview.arm_length(target)
    assert 0.4 < arm < 0.8     # the meta-rig's arm, metres
    rows = _display_rows(addon, expected, arm)
    assert shown.keys() == rows.keys()
    for label, value in rows.items():
        assert shown[label][0] == pytest.approx(value, abs=1.01 if "%" in label else 0.011), label
    assert shown["Right/left (% right hand)"][0] < 25      # the left hand waves
    assert any("Generate to see" in t for t in labels)


def test_the_timer_and_the_thread_fill_the_cache_that_draw_reads(scene, addon):
    ui, preview = _modules(addon)
    preview.references.clear()
    _, action = _import_reference(scene)
    scene.gesture.style_action = action
    first = preview.references.lookup(scene, action)
    assert first.state == "measuring"
    preview.references._read_queued()      # what the timer does on the main thread
    preview.references.join(60)
    found = preview.references.lookup(scene, action)
    assert found.ready and found.statistics["left_height"] > found.statistics["right_height"]
    # editing a key of the reference measures it again
    curve = next(c for c in preview.compat.action_fcurves(action) if c.data_path.endswith("rotation_euler"))
    curve.keyframe_points[0].co[1] += 0.5
    assert preview.references.lookup(scene, action).state == "measuring"


def _bad_reference(kind):
    """An Action on a rig: without curves, 5 frames long, keyed but still, or on bones that match
    no model joint."""
    if kind == "no bones of the model":
        bpy.ops.object.armature_add()
        obj, bone_name = bpy.context.active_object, "Bone"
        obj.data.bones[0].name = bone_name
    else:
        obj, bone_name = h.rigify_metarig(), "upper_arm.L"
    action = bpy.data.actions.new(f"{kind} reference")
    obj.animation_data_create()
    obj.animation_data.action = action
    if kind != "no curves":
        bone = obj.pose.bones[bone_name]
        bone.rotation_mode = "XYZ"
        for frame in (1, 6 if kind == "too short" else 60):
            bone.rotation_euler = (0.3, 0.0, 0.0)
            bone.keyframe_insert("rotation_euler", frame=frame)
    return action


@pytest.mark.parametrize("kind, says", [("no curves", "no animation curves"),
                                        ("too short", "at least"),
                                        ("still", "barely moves"),
                                        ("no bones of the model", "match no model joint")])
def test_bad_references_get_a_calm_note_not_an_error(scene, addon, kind, says):
    ui, preview = _modules(addon)
    preview.references.clear()
    scene.render.fps, scene.render.fps_base = 30, 1.0
    action = _bad_reference(kind)
    scene.gesture.style_action = action
    result = preview.references.measure_now(scene, action, bpy.context.active_object)
    assert result.state == ("ready" if kind == "still" else "problem"), result
    labels = " ".join(_labels(ui.VIEW3D_PT_gesture_style))
    assert says in labels, labels
    if kind == "still":
        assert result.statistics["speed"] < 1e-6 and result.calm


def test_after_generate_the_last_take_and_the_target_are_shown(scene, addon, monkeypatch, tmp_path):
    h.needs_audaspace()
    ui, preview = _modules(addon)
    preview.references.clear()
    h.use_double(monkeypatch, addon)
    pipeline = importlib.import_module(f"{addon.__name__}.core.pipeline.generate")
    calls = []
    generate = pipeline.generate
    def recorded(generator, speech, **options):   # the speech kept: the pipeline empties a handed-over list
        speech = pipeline.handed_over(speech)
        calls.append(((generator, speech), options, generate(generator, speech, **options)))
        return calls[-1][2]

    monkeypatch.setattr(pipeline, "generate", recorded)
    _, action = _import_reference(scene)
    target = h.rigify_metarig()
    h.add_sound_strip(scene, h.write_wav(tmp_path / "speech.wav", seconds=3.0))
    scene.gesture.armature = target
    scene.gesture.style_action = action
    scene.gesture.style_strength = 0.6
    assert bpy.ops.anim.gesture_generate(armature=target.name, seed=4) == {"FINISHED"}
    (generator, audio), options, styled = calls[-1]
    # the same take without the style: the panel's other settings (the speech rhythm) as Generate passed them
    unstyled = {k: v for k, v in options.items() if k not in ("style", "style_strength", "style_report", "progress",
                                                              "should_cancel")}
    plain = generate(generator, audio, **unstyled)[0]
    styled = styled[0]
    scene.gesture.style_strength = 0.3             # the target follows the slider, the take does not
    preview.references.measure_now(scene, action, target)
    labels = _labels(ui.VIEW3D_PT_gesture_style)
    columns = ["Reference", "No style", "Last take", "Target"]
    assert all(c in labels for c in columns)
    shown = _grid(labels, columns)
    from core.pipeline.style import expected_statistics, style_statistics

    arm = preview.arm_length(target)
    reference = preview.references.lookup(scene, action, target).statistics
    for column, stats in ((1, style_statistics(plain)), (2, style_statistics(styled)),
                          (3, expected_statistics(style_statistics(plain), reference, 0.3))):
        for label, value in _display_rows(addon, stats, arm).items():
            assert shown[label][column] == pytest.approx(value, abs=1.01 if "%" in label else 0.011), (column, label)
    text = " ".join(labels)
    assert re.search(r"style '.+' at 0\.60", text), text
    assert "strength 0.30" in text
