"""core.speech.audio.visible_audio: the samples a sound strip shows, zero where it reaches past its sound."""
import numpy as np

from core.speech.audio import visible_audio


def test_inside_the_sound_it_is_the_slice():
    full = np.arange(10, dtype=np.float32)
    np.testing.assert_array_equal(visible_audio(full, 2, 5), full[2:7])


def test_past_either_end_it_is_zero():
    full = np.arange(1, 6, dtype=np.float32)
    out = visible_audio(full, -2, 9)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, [0, 0, 1, 2, 3, 4, 5, 0, 0])
    np.testing.assert_array_equal(visible_audio(full, 7, 3), np.zeros(3))
