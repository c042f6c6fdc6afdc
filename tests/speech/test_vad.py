"""core.speech.vad.pauses: the one pause detector (non-speech runs of at least PAUSE_MIN_S)."""
import numpy as np
import pytest

from core.speech.vad import PAUSE_MIN_S, pauses


def mask(*runs):
    """A speech mask from (is_speech, samples) runs."""
    return np.concatenate([np.full(n, bool(s)) for s, n in runs]) if runs else np.zeros(0, bool)


def test_the_minimum_pause_is_0_3_seconds():
    assert PAUSE_MIN_S == 0.3


@pytest.mark.parametrize("rate", [20.0, 30.0, 100.0])
def test_a_pause_shorter_than_the_minimum_is_not_one_and_a_longer_one_is(rate):
    short, long = round(0.25 * rate), round(0.35 * rate)
    assert pauses(mask((1, 10), (0, short), (1, 10)), rate) == []
    assert pauses(mask((1, 10), (0, long), (1, 10)), rate) == [(10, 10 + long)]


def test_a_pause_of_exactly_the_minimum_counts():
    assert pauses(mask((1, 4), (0, 30), (1, 4)), 100.0) == [(4, 34)]
    assert pauses(mask((1, 4), (0, 29), (1, 4)), 100.0) == []
    assert pauses(mask((1, 2), (0, 6), (1, 2)), 20.0) == [(2, 8)]    # 6 frames at 20 fps


def test_silence_at_the_edges_is_a_pause_when_long_enough():
    assert pauses(mask((0, 8), (1, 20), (0, 7)), 20.0) == [(0, 8), (28, 35)]
    assert pauses(mask((0, 5), (1, 20), (0, 5)), 20.0) == []        # 0.25 s at each end


def test_every_long_run_is_found_in_order_as_half_open_index_ranges():
    speech = mask((1, 3), (0, 10), (1, 1), (0, 2), (1, 5), (0, 7))
    found = pauses(speech, 20.0)
    assert found == [(3, 13), (21, 28)]
    assert all(type(a) is int and type(b) is int for a, b in found)
    for start, stop in found:
        assert not speech[start:stop].any()
        assert start == 0 or speech[start - 1]
        assert stop == len(speech) or speech[stop]


def test_empty_all_speech_and_all_silence():
    assert pauses(np.zeros(0, bool), 20.0) == []
    assert pauses(np.ones(100, bool), 20.0) == []
    assert pauses(np.zeros(100, bool), 20.0) == [(0, 100)]
    assert pauses(np.zeros(5, bool), 20.0) == []                    # shorter than a pause


def test_a_mask_of_numbers_or_a_list_reads_as_booleans():
    as_list = [1] * 3 + [0] * 8 + [1] * 3
    assert pauses(as_list, 20.0) == pauses(np.array(as_list, np.float32), 20.0) == [(3, 11)]
