"""Reading the speech of a sound strip: trims, offsets, fps_base, packed sounds, alignment."""
import importlib
import os
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import addon_helpers as h  # noqa: E402


def _sound(addon):
    return importlib.import_module(f"{addon.__name__}.gesture_addon.sound")


def _click_frame(values):
    return int(np.argmax(np.abs(values - np.median(values))))


def test_visible_range_and_samples_follow_trims_and_fps_base(scene, addon, tmp_path):
    h.needs_audaspace()
    scene.render.fps, scene.render.fps_base = 30, 1.001
    wav = h.write_wav(tmp_path / "s.wav", seconds=4.0, events=[2.0])
    strip = h.add_sound_strip(scene, wav, frame_start=10)
    strip.frame_offset_start = 12
    strip.frame_offset_end = 6
    speech = _sound(addon).SoundStripAudio.from_strip(scene, strip)
    fps = 30 / 1.001
    assert (speech.frame_start, speech.frame_end) == (strip.frame_final_start, strip.frame_final_end) == (22, 10 + round(4 * fps) - 6)
    assert len(speech.audio) == round(speech.frame_count / fps * 16000)
    # the click at 2.0 s of the file sits at 2.0 - 12 / fps seconds into the visible audio
    k = int(np.argmax(speech.audio))
    assert abs(k / 16000 - (2.0 - 12 / fps)) < 1e-3


def test_sound_offset_shifts_the_audio(scene, addon, tmp_path):
    h.needs_audaspace()
    wav = h.write_wav(tmp_path / "s.wav", seconds=3.0, events=[1.5])
    strip = h.add_sound_strip(scene, wav, frame_start=1)
    if not hasattr(strip, "sound_offset"):
        pytest.skip("this Blender has no sound_offset")
    strip.sound_offset = 0.5
    speech = _sound(addon).SoundStripAudio.from_strip(scene, strip)
    assert abs(np.argmax(speech.audio) / 16000 - 1.0) < 1e-3


def test_packed_sound_is_read_from_memory(scene, addon, tmp_path):
    h.needs_audaspace()
    wav = h.write_wav(tmp_path / "s.wav", seconds=2.0, events=[0.75])
    strip = h.add_sound_strip(scene, wav, frame_start=1)
    strip.sound.pack()
    os.remove(wav)
    before = set(os.listdir(tmp_path))
    speech = _sound(addon).SoundStripAudio.from_strip(scene, strip)
    assert speech.source == "packed sound"
    assert abs(np.argmax(speech.audio) / 16000 - 0.75) < 1e-3
    assert set(os.listdir(tmp_path)) == before and not os.path.exists(wav)  # never unpacked


def test_relative_path_is_resolved_against_the_blend(scene, addon, tmp_path):
    h.needs_audaspace()
    wav = h.write_wav(tmp_path / "s.wav", seconds=1.0)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "scene.blend"))
    strip = h.add_sound_strip(bpy.context.scene, wav, frame_start=1)
    strip.sound.filepath = "//s.wav"
    speech = _sound(addon).SoundStripAudio.from_strip(bpy.context.scene, strip)
    assert speech.source == str(wav)


def test_audio_event_lands_on_the_right_frame(scene, addon, monkeypatch, tmp_path):
    """A loud click at 2.0 s of the file: the voice-driven forearm peaks on the scene frame where
    the click plays, with trims, a late strip start and 25 fps (model 20 fps)."""
    h.needs_audaspace()
    h.use_double(monkeypatch, addon)
    # a click in noise is no speech: the speech rhythm would calm the forearm there
    scene.gesture.pause_calm = scene.gesture.emphasis = 0.0
    scene.render.fps, scene.render.fps_base = 25, 1.0
    rig = h.import_bvh(h.shared_path("zeggs", "067_Speech_2_x_1_0.bvh"), frame_start=1,
                       update_scene_fps=False, update_scene_duration=False)
    scene.render.fps, scene.render.fps_base = 25, 1.0
    wav = h.write_wav(tmp_path / "s.wav", seconds=4.0, events=[2.0])
    strip = h.add_sound_strip(scene, wav, frame_start=40)
    strip.frame_offset_start = 10
    assert bpy.ops.anim.gesture_generate(armature=rig.name) == {"FINISHED"}
    compat = importlib.import_module(f"{addon.__name__}.gesture_addon.compat")
    curves = [c for c in compat.action_fcurves(h.generated_action(rig))
              if c.data_path == 'pose.bones["RightForeArm"].rotation_euler']
    assert curves
    best = None
    for curve in curves:
        first, last = curve.range()
        frames, values = np.arange(int(first), int(last) + 1), h.played(curve, first, last)
        k = _click_frame(values)
        swing = np.abs(values[k] - np.median(values))
        if best is None or swing > best[0]:
            best = (swing, frames[k])
    expected = 40 + 2.0 * 25  # the click plays at scene frame frame_start + 2.0 s * fps
    assert abs(best[1] - expected) <= 1.5
