"""Speaker- and room-independent speech descriptors, normalised per utterance.

What a gesture follows is *how* something is said, relative to the speaker's own voice: whether
they speak (voice activity), how loud this syllable is compared with their usual level, whether
the pitch is high or low for them, where syllables start and how fast they come. Absolute levels,
pitch and timbre mostly tell who is speaking and in which room, which is what a model trained on
one actor must not key on. Every descriptor here is therefore relative to the utterance itself.

Columns (one row per feature row of core.speech.features, times = row centres):
- `vad`: Silero speech probability (core.speech.vad);
- prosody: relative log energy ((dB - utterance speech level) / 10, floored at -6), F0 in
  semitones z-scored over the utterance's voiced frames (0 where unvoiced; Praat's
  autocorrelation pitch via praat-parselmouth), voicing strength, onset strength relative to
  the utterance's mean over speech, and a speaking-rate proxy (energy peaks per second,
  smoothed over 1 s, / 4).
"""
from __future__ import annotations

import time

import numpy as np
from scipy.ndimage import gaussian_filter1d

from .audio import SAMPLE_RATE, SignalView
from ..errors import AudioError

PROSODY_COLUMNS = ("relative energy", "F0 z (semitones)", "voicing", "onset strength", "speaking rate")
PITCH_FLOOR, PITCH_CEILING = 60.0, 500.0   # Hz: covers low male to high female voices
PERIODS_PER_WINDOW = 3.0                    # Praat's autocorrelation window in pitch-floor periods (not 'very accurate')
ENERGY_FLOOR = -6.0                         # relative energy floor: 60 dB below the speech level
SYLLABLE_PROMINENCE_DB = 3.0                # an energy peak this far above its surroundings is a syllable
RATE_SMOOTH_S = 1.0
RATE_SCALE = 4.0                            # syllables per second of ordinary speech
SPEECH_LEVEL_RANGE_DB = 40.0                # without VAD: rows within 40 dB of the loudest are speech
PITCH_BLOCK_SECONDS = 60.0                  # longer speech is pitch-tracked in blocks (bounded memory)
PITCH_CONTEXT_SECONDS = 5.0                 # overlap each side: Praat's path search settles within it


def speech_rows(vad_probability: np.ndarray | None, energy_db: np.ndarray) -> np.ndarray:
    """Which rows are speech: VAD probability > 0.5, or (no VAD) energy within 40 dB of the peak."""
    if vad_probability is not None:
        mask = vad_probability > 0.5
        if mask.sum() >= 2:
            return mask
    return energy_db >= energy_db.max() - SPEECH_LEVEL_RANGE_DB


def normalise_per_utterance(columns: np.ndarray, speech: np.ndarray) -> np.ndarray:
    """Zero mean, unit variance per column over the utterance's speech rows."""
    reference = columns[speech] if speech.sum() >= 2 else columns
    mean = reference.mean(axis=0, keepdims=True)
    std = reference.std(axis=0, keepdims=True)
    return ((columns - mean) / np.maximum(std, 1e-3)).astype(np.float32)


def pitch_track(audio16k, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F0 in Hz, 0 where unvoiced; voicing strength in [0, 1]) at `times` (evenly spaced), from
    Praat's autocorrelation method with one analysis frame per row (its cost grows with the rate).
    audio16k: a 1-D array or a core.speech.audio.SignalView. Speech longer than PITCH_BLOCK_SECONDS is
    tracked in blocks with PITCH_CONTEXT_SECONDS of overlap each side (Praat holds a float64 copy
    of what it tracks: 1.4 GB for the 3-hour limit at once); shorter speech in one piece. The signal
    is padded so that Praat's frames lie a quarter step from the rows (each row takes its nearest
    frame) at the same times whatever the speech's length."""
    try:
        import parselmouth
    except ImportError as error:
        raise AudioError("prosody features need praat-parselmouth==0.4.7 (pip install it)") from error
    signal = audio16k if isinstance(audio16k, SignalView) else SignalView(np.asarray(audio16k, np.float32).ravel())
    times = np.asarray(times, dtype=np.float64)
    f0, strength = np.zeros(len(times)), np.zeros(len(times))
    step = float(times[1] - times[0]) if len(times) > 1 else 0.01
    first_row = float(times[0]) if len(times) else 0.0
    signal = SignalView(signal.audio, signal.before, signal.after + _grid_padding(len(signal), step, first_row),
                        signal.gain)
    for first, stop, low, high in _pitch_blocks(len(signal), step):
        lower = first / SAMPLE_RATE if first else -np.inf
        upper = stop / SAMPLE_RATE if stop < len(signal) else np.inf
        rows = np.nonzero((times >= lower) & (times < upper))[0]
        piece = signal.read(low, high)
        if rows.size == 0 or len(piece) < int(3 / PITCH_FLOOR * SAMPLE_RATE) or not np.any(piece):
            continue
        sound = parselmouth.Sound(piece.astype(np.float64), SAMPLE_RATE, start_time=low / SAMPLE_RATE)
        pitch = sound.to_pitch_ac(time_step=step, pitch_floor=PITCH_FLOOR, pitch_ceiling=PITCH_CEILING)
        frames = pitch.selected_array
        centres = pitch.xs()
        index = np.clip(np.round((times[rows] - centres[0]) / step).astype(np.int64), 0, len(centres) - 1)
        f0[rows] = frames["frequency"][index]
        strength[rows] = np.clip(frames["strength"][index], 0.0, 1.0)
    return f0, strength


def _grid_padding(length: int, step: float, first_row: float) -> int:
    """Zero samples to append so that Praat's frames, which it centres in the signal, lie a quarter
    step from the rows whatever the length: the same speech with a few samples of silence more
    (a strip rounded up to whole frames) then gets the same pitch on every row but the last ones."""
    window = PERIODS_PER_WINDOW / PITCH_FLOOR
    # Praat's first frame is at (duration - (frames - 1) * step) / 2 = (window + r) / 2 when the
    # duration is window + whole steps + r, r in [0, step): pick r for a quarter-step offset
    first = first_row + 0.25 * step + 0.5 * step * np.ceil((0.5 * window - first_row - 0.25 * step) / (0.5 * step))
    duration = window + (2 * first - window) % step
    whole_steps = max(0.0, np.ceil((length / SAMPLE_RATE - duration) / step))
    return max(0, int(np.ceil((duration + whole_steps * step) * SAMPLE_RATE)) - length)


def _pitch_blocks(length: int, step: float):
    """(first, stop, low, high) in samples: the rows timed in [first, stop) are read from Praat's
    analysis of samples [low, high). Each [low, high) starts on a whole number of time steps and
    is a whole number of steps shorter than the signal, so Praat's frames (centred in what it
    analyses) fall on the same times as in an analysis of the whole signal."""
    if length <= PITCH_BLOCK_SECONDS * SAMPLE_RATE:
        yield 0, length, 0, length
        return
    hop = step * SAMPLE_RATE
    block, context = max(1, round(PITCH_BLOCK_SECONDS / step)), round(PITCH_CONTEXT_SECONDS / step)
    for first_step in range(0, int(np.ceil(length / hop)), block):
        first, stop = round(first_step * hop), min(length, round((first_step + block) * hop))
        spare = max(0, int((length - stop) / hop) - context)   # whole steps left out at the end
        yield first, stop, round(max(0, first_step - context) * hop), length - round(spare * hop)


def _higher_ground(x, peak: int, height: float, direction: int) -> int:
    """The nearest index from `peak` in `direction` (-1, 1) where x exceeds height (-1 or len(x) if
    none), searched in doubling spans so that long speech costs about the distances found."""
    span = 64
    while True:
        if direction < 0:
            low = max(0, peak - span)
            above = np.flatnonzero(x[low:peak] > height)
            if len(above):
                return low + above[-1]
            if low == 0:
                return -1
        else:
            high = min(len(x), peak + 1 + span)
            above = np.flatnonzero(x[peak + 1:high] > height)
            if len(above):
                return peak + 1 + above[0]
            if high == len(x):
                return len(x)
        span *= 2


def find_peaks(x, prominence: float, distance: int) -> np.ndarray:
    """The peaks scipy.signal.find_peaks(x, prominence=, distance=) returns, the same indices: importing
    scipy.signal (it imports scipy.stats) takes longer than the rest of the speech features."""
    x = np.asarray(x, dtype=np.float64)
    step = np.diff(x)
    moving = np.flatnonzero(step)
    # a rise, a plateau (maybe empty), then a fall: the plateau's middle, rounded down
    top = np.flatnonzero((step[moving[:-1]] > 0) & (step[moving[1:]] < 0))
    peaks = (moving[top] + 1 + moving[top + 1]) // 2
    # the highest peaks first, each removing the lower ones closer than `distance`
    keep = np.ones(len(peaks), dtype=bool)
    for j in np.argsort(x[peaks])[::-1]:
        if keep[j]:
            k = j - 1
            while k >= 0 and peaks[j] - peaks[k] < distance:
                keep[k], k = False, k - 1
            k = j + 1
            while k < len(peaks) and peaks[k] - peaks[j] < distance:
                keep[k], k = False, k + 1
    peaks = peaks[keep]
    # prominence: the height above the higher of the lowest points on each side before higher ground
    prominent = np.zeros(len(peaks), dtype=bool)
    for n, peak in enumerate(peaks):
        height = x[peak]
        first, last = _higher_ground(x, peak, height, -1) + 1, _higher_ground(x, peak, height, 1)
        prominent[n] = height - max(x[first:peak + 1].min(), x[peak:last].min()) >= prominence
    return peaks[prominent]


def prosody_columns(audio16k, times: np.ndarray, energy_db: np.ndarray, flux: np.ndarray,
                    speech: np.ndarray, row_rate: float, timings: dict | None = None) -> np.ndarray:
    """(rows, 5) float32, see the module docstring. energy_db and flux are per row; `timings`
    receives the seconds of the pitch tracker and of the rest."""
    started = time.perf_counter()
    rows = len(times)
    out = np.zeros((rows, len(PROSODY_COLUMNS)), dtype=np.float32)
    if rows == 0:
        return out
    level = np.median(energy_db[speech]) if speech.any() else energy_db.max()
    relative = (energy_db - level) / 10.0
    out[:, 0] = np.maximum(relative, ENERGY_FLOOR)

    pitch_started = time.perf_counter()
    f0, strength = pitch_track(audio16k, times)
    pitch_seconds = time.perf_counter() - pitch_started
    voiced = f0 > 0
    if voiced.sum() >= 2:
        semitones = 12.0 * np.log2(f0[voiced])
        out[voiced, 1] = (semitones - semitones.mean()) / max(semitones.std(), 0.5)
    out[:, 2] = strength

    typical = flux[speech].mean() if speech.any() and flux[speech].mean() > 0 else max(flux.mean(), 1e-6)
    out[:, 3] = np.minimum(flux / typical, 10.0)

    smoothed = gaussian_filter1d(energy_db, sigma=max(0.05 * row_rate, 0.5))
    peaks = find_peaks(smoothed, SYLLABLE_PROMINENCE_DB, max(1, int(0.1 * row_rate)))
    peaks = peaks[speech[peaks]]
    impulses = np.zeros(rows)
    impulses[peaks] = row_rate  # a peak per row -> per second after smoothing
    out[:, 4] = gaussian_filter1d(impulses, sigma=RATE_SMOOTH_S * row_rate, mode="constant") / RATE_SCALE
    if timings is not None:
        timings["pitch (Praat)"] = timings.get("pitch (Praat)", 0.0) + pitch_seconds
        rest = time.perf_counter() - started - pitch_seconds
        timings["energy, onsets, rate"] = timings.get("energy, onsets, rate", 0.0) + rest
    return out
