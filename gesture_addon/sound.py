"""Reading the speech of a sound strip: the exact scene frames where its audio is visible and the
audio samples for them (decoded with soundfile through core.speech.audio, packed sounds from memory)."""
import os
from dataclasses import dataclass

import bpy
import numpy as np

from . import compat
from ..core.speech.audio import SAMPLE_RATE, load_audio, visible_audio
from ..core.errors import AudioError, GestureError


def can_decode() -> bool:
    """soundfile and scipy importable here (the bpy module, or a Blender with them installed)."""
    from .runner import available

    return available("soundfile") and available("scipy")


def scene_fps(scene) -> float:
    return scene.render.fps / scene.render.fps_base


def default_strip(scene):
    """The first unmuted sound strip (lowest channel, then earliest), or None."""
    strips = [s for s in compat.sound_strips(scene) if not s.mute]
    strips.sort(key=lambda s: (s.frame_final_start, s.channel))
    return strips[0] if strips else None


def find_strip(scene, name: str):
    for strip in compat.all_strips(scene):
        if strip.name == name:
            return strip
    return None


@dataclass
class SoundStripAudio:
    """The visible part of a sound strip: keys go on frames frame_start .. frame_end - 1."""
    strip_name: str
    frame_start: int        # first visible scene frame (frame_final_start)
    frame_end: int          # one past the last visible frame (frame_final_end)
    fps: float              # scene fps including fps_base
    audio: np.ndarray | None  # float32 mono 16 kHz covering exactly [frame_start, frame_end)
    source: str             # what was read (path or "packed sound")
    encoded: bytes | None = None  # without soundfile here: the file's bytes, decoded by the worker
    first: int = 0          # first 16 kHz sample of the visible audio in the whole sound

    @property
    def frame_count(self) -> int:
        return self.frame_end - self.frame_start

    @classmethod
    def from_strip(cls, scene, strip) -> "SoundStripAudio":
        if strip is None:
            raise GestureError("no sound strip: add the speech as a sound strip in the Video Sequencer "
                               "(Add > Sound) or choose one in the Gesture panel.")
        if strip.type != "SOUND":
            raise GestureError(f"strip {strip.name!r} is not a sound strip; choose a sound strip.")
        if strip.mute:
            raise GestureError(f"sound strip {strip.name!r} is muted; unmute it or choose another strip.")
        sound = strip.sound
        if sound is None:
            raise GestureError(f"sound strip {strip.name!r} has no sound data; re-add the audio file.")
        fps = scene_fps(scene)
        start, end = int(strip.frame_final_start), int(strip.frame_final_end)
        if end <= start:
            raise GestureError(f"sound strip {strip.name!r} shows no frames; extend it on the timeline.")
        # sound time of scene frame f = (f - frame_start) / fps + sound_offset
        t0 = (start - strip.frame_start) / fps + compat.sound_offset(strip)
        first = int(round(t0 * SAMPLE_RATE))
        count = int(round((end - start) / fps * SAMPLE_RATE))
        if not can_decode():
            return cls(strip.name, start, end, fps, None, _describe(sound), sound_bytes(sound), first)
        audio = visible_audio(decode_sound(sound), first, count)
        return cls(strip.name, start, end, fps, audio, _describe(sound), None, first)

    @property
    def sample_count(self) -> int:
        return int(round(self.frame_count / self.fps * SAMPLE_RATE))


def sound_path(sound) -> str:
    return os.path.normpath(bpy.path.abspath(sound.filepath, library=sound.library))


def _describe(sound) -> str:
    return "packed sound" if sound.packed_file is not None else sound_path(sound)


def sound_bytes(sound) -> bytes:
    """The encoded sound file (packed data, or the file's bytes) for decoding elsewhere."""
    if sound.packed_file is not None:
        return bytes(sound.packed_file.data)
    path = sound_path(sound)
    if not os.path.isfile(path):
        raise GestureError(f"the sound file of {sound.name!r} is missing: {path}. Relink it "
                           "(File > External Data > Find Missing Files) or pack it into the .blend.")
    with open(path, "rb") as handle:
        return handle.read()


def decode_sound(sound) -> np.ndarray:
    """The whole sound as float32 mono 16 kHz; packed sounds are decoded from their bytes."""
    try:
        if sound.packed_file is not None:
            return load_audio(bytes(sound.packed_file.data))
        path = sound_path(sound)
        if not os.path.isfile(path):
            raise GestureError(f"the sound file of {sound.name!r} is missing: {path}. Relink it "
                               "(File > External Data > Find Missing Files) or pack it into the .blend.")
        return load_audio(path)
    except AudioError as error:
        raise GestureError(f"cannot read the speech of {sound.name!r}: {error}") from error
