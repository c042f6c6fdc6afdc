"""Speech rhythm on the motion: the hands calm down in pauses and move more on loud speech.

Trained on one actor whose pauses are long, both generators calm down in long pauses but keep
gesturing through the short phrase pauses of other speakers, and follow their loudness only
weakly (docs/VOICES_RHYTHM.md). Both cues are measured
speaker-independently: pauses by the Silero VAD (core.speech.vad), loudness relative to the utterance's
own speech level. Each frame's pose vector is split into a slow component (a wide Gaussian over
time) and the gesture around it; the gesture is scaled by a per-frame gain:

    gain = (1 - pause_calm * in_pause) * clip(exp(emphasis * relative_loudness), 0.2, 1.6)

(the loudness factor normalised to a mean of 1 over the speech), so a gesture settles during a pause
(its preparation for the next phrase starting ANTICIPATION_S before speech resumes) and strokes
grow on stressed, loud syllables. The slow component holds too: in a pause it is read on a clock
that runs at 1 - HOLD * pause_calm (for up to HOLD_S, then relaxing), and the time the clock lost
is made up as the pause ends, so the posture holds and then moves to where the next phrase begins
(without the hold the slow drift kept the hands moving in other speakers' short pauses).
Works on normalised pose vectors, the same for both generators. pause_calm = emphasis = 0 is the
plain output, unchanged.
"""
from dataclasses import dataclass

import numpy as np

from ..speech.audio import SAMPLE_RATE

ANTICIPATION_S = 0.15  # gesture preparation leads speech (McNeill): the hold ends this early
RAMP_S = 0.06          # sigma of the pause weight's ramps: smooth, no velocity step
SLOW_S = 0.5           # sigma of the slow component the gestures ride on
LOUDNESS_S = 0.2       # sigma of the loudness envelope: a stressed syllable; faster gain changes add jerk
LOUDNESS_WINDOW_S = 0.05
# quiet speech may calm a gesture to a fifth: real speakers nearly hold still on quiet asides
# (the floor's choice: docs/VOICES_RHYTHM.md)
GAIN_RANGE = (0.2, 1.6)
HOLD = 0.9             # a held posture keeps a tenth of its drift: a hold, not a freeze
HOLD_S = 1.5           # then the posture relaxes (time constant RELAX_S): in her long pauses the
RELAX_S = 1.0          # actor's hands are still half of the time, not all of it
PREPARATION_S = 0.25   # sigma of the move out of a hold, centred where the pause weight falls
DEFAULT_PAUSE_CALM = 1.0
DEFAULT_EMPHASIS = 1.0


@dataclass
class SpeechRhythm:
    pause: np.ndarray      # (T,) 0..1: how far each motion frame lies inside a pause
    loudness: np.ndarray   # (T,) dB / 10 relative to the utterance's median speech level

    def gain(self, pause_calm: float, emphasis: float) -> np.ndarray:
        calm = 1.0 - float(pause_calm) * self.pause
        loud = np.clip(np.exp(float(emphasis) * self.loudness), *GAIN_RANGE)
        speaking = self.pause < 0.5
        if speaking.any():   # emphasis redistributes the motion over the speech, keeping its mean
            loud = loud / loud[speaking].mean()
        return calm * loud

    def clock(self, pause_calm: float, fps: float) -> np.ndarray | None:
        """(T,) frame times at which the slow component is read (hold_clock), None when it holds nowhere."""
        amount = HOLD * float(pause_calm)
        return hold_clock(self.pause, fps, amount) if amount > 0 and np.any(self.pause > 0) else None

    def map(self, pause_calm: float, emphasis: float, fps: float) -> "RhythmMap":
        return RhythmMap(self.gain(pause_calm, emphasis), self.clock(pause_calm, fps))


@dataclass
class RhythmMap:
    """What the rhythm does to a pose sequence (apply_rhythm): the gestures around the slow
    component scaled by `gain`, the slow component read at the frame times `clock` (None: as it is)."""
    gain: np.ndarray            # (T,)
    clock: np.ndarray | None    # (T,)


def hold_clock(pause: np.ndarray, fps: float, amount: float) -> np.ndarray:
    """(T,) increasing frame times: the clock runs at 1 - amount * pause for the first HOLD_S of
    a pause, then relaxes toward 1; the time it lost in a pause is made up on the pause's falling
    edge (smoothed over PREPARATION_S), before the next pause begins, so it reads frame t again
    once speech is under way. After a clip's last pause there is no next phrase: the clock stays
    behind."""
    from scipy.ndimage import find_objects, gaussian_filter1d, label

    frames = len(pause)
    pause = np.where(pause > 1e-3, pause, 0.0)   # the ramps' far tails: no pause, no lost time
    regions = [r for (r,) in find_objects(label(pause > 0)[0])]   # slices, in time order
    held = pause.copy()
    for region in regions:
        since = np.arange(region.stop - region.start) / fps
        held[region] *= np.exp(-np.maximum(since - HOLD_S, 0.0) / RELAX_S)
    rate = 1.0 - amount * held
    if frames > 1:
        falling = np.maximum(-np.gradient(gaussian_filter1d(pause, PREPARATION_S * fps, mode="nearest")), 0.0)
    for k, region in enumerate(regions):
        if region.stop == frames:
            continue
        begin = (region.start + region.stop - 1) // 2
        end = min(regions[k + 1].start if k + 1 < len(regions) else frames,
                  region.stop + int(3 * PREPARATION_S * fps))
        edge = falling[begin:end]
        if edge.sum() > 0:
            rate[begin:end] += amount * held[region].sum() * edge / edge.sum()
    return np.clip(np.concatenate([[0.0], np.cumsum(rate[:-1])]), 0.0, max(frames - 1, 0))


def read_at(series: np.ndarray, clock: np.ndarray) -> np.ndarray:
    """series (..., T, C) linearly interpolated over time at the frame times clock (N,): (..., N, C)."""
    lower = np.minimum(np.floor(clock).astype(np.int64), series.shape[-2] - 1)
    upper = np.minimum(lower + 1, series.shape[-2] - 1)
    weight = (clock - lower)[:, None]
    return np.take(series, lower, axis=-2) * (1.0 - weight) + np.take(series, upper, axis=-2) * weight


def pause_weights(speech: np.ndarray, fps: float) -> np.ndarray:
    """(T,) from a per-frame speech mask: 1 inside pauses (core.speech.vad.pauses), smooth ramps."""
    from scipy.ndimage import gaussian_filter1d

    from ..speech.vad import pauses

    frames = len(speech)
    pause = np.zeros(frames)
    lead = int(round(ANTICIPATION_S * fps))
    for start, stop in pauses(speech, fps):
        # the last pause of a clip has no next phrase to prepare
        pause[start:stop if stop == frames else max(start, stop - lead)] = 1.0
    return np.clip(gaussian_filter1d(pause, RAMP_S * fps, mode="nearest"), 0.0, 1.0) if frames else pause


def _smoothed_loudness(relative: np.ndarray, fps: float) -> np.ndarray:
    from scipy.ndimage import gaussian_filter1d
    return gaussian_filter1d(relative, LOUDNESS_S * fps, mode="nearest") if len(relative) else relative


def _window_energy(audio16k: np.ndarray, times: np.ndarray, block: int = 1024) -> np.ndarray:
    """Mean square of the LOUDNESS_WINDOW_S window around each time (silence outside the speech),
    block by block: no float64 copy of hours of speech (a block of 1024 frames at 20 fps is 51 s
    of speech, four float64 arrays of 6.5 MB)."""
    half = int(round(LOUDNESS_WINDOW_S * SAMPLE_RATE / 2))
    audio = np.asarray(audio16k).reshape(-1)
    centres = np.round(np.asarray(times) * SAMPLE_RATE).astype(np.int64)
    out = np.zeros(len(centres))
    for begin in range(0, len(centres), block):
        c = centres[begin:begin + block]
        start, stop = int(c[0]) - half, int(c[-1]) + half
        segment = np.zeros(stop - start)
        lo, hi = max(start, 0), min(stop, len(audio))
        if hi > lo:
            segment[lo - start:hi - start] = audio[lo:hi]
        cumulative = np.concatenate([[0.0], np.cumsum(segment ** 2)])
        first = c - half - start          # each window's first sample within the segment
        out[begin:begin + len(c)] = (cumulative[first + 2 * half] - cumulative[first]) / (2 * half)
    return out


def rhythm_from_audio(audio16k: np.ndarray, fps: float, frames: int) -> SpeechRhythm:
    from ..speech.prosody import ENERGY_FLOOR
    from ..speech.vad import speech_activity

    times = (np.arange(frames) + 0.5) / fps
    _, speech = speech_activity(audio16k, times)
    db = 10 * np.log10(_window_energy(audio16k, times) + 1e-10)
    level = np.median(db[speech]) if speech.any() else (db.max() if frames else 0.0)
    relative = np.maximum((db - level) / 10.0, ENERGY_FLOOR)
    return SpeechRhythm(pause_weights(speech, fps), _smoothed_loudness(relative, fps))


def rhythm_from_features(features: np.ndarray, feature_config, fps: float, frames: int) -> SpeechRhythm | None:
    """The same from a feature matrix (rows = frames * subframes) that has the VAD and prosody
    columns (core.speech.features): no second VAD pass. None when the features lack them."""
    from ..speech.vad import speech_mask

    if not (feature_config.kind == "logmel" and feature_config.vad and feature_config.prosody):
        return None
    k = feature_config.subframes
    if len(features) < frames * k:
        return None
    column = feature_config.base_dim   # the VAD's probability, then prosody's "relative energy"
    probability, relative = (np.asarray(features[:frames * k, c], dtype=np.float64) for c in (column, column + 1))
    speech = speech_mask(probability).reshape(frames, k).any(axis=1)
    relative = relative.reshape(frames, k).mean(axis=1)
    return SpeechRhythm(pause_weights(speech, fps), _smoothed_loudness(relative, fps))


def apply_rhythm(poses: np.ndarray, gain: np.ndarray, fps: float, clock: np.ndarray | None = None) -> np.ndarray:
    """poses (..., T, C): the slow component (read at the frame times clock, when given) plus the
    gestures around it scaled by gain, (T,) or per channel (T, C)."""
    from scipy.ndimage import gaussian_filter1d

    slow = gaussian_filter1d(poses, SLOW_S * fps, axis=-2, mode="nearest")
    out = slow + (gain[:, None] if gain.ndim == 1 else gain) * (poses - slow)
    if clock is not None:   # only the held frames: no more copies of hours of poses
        held = np.flatnonzero(np.abs(clock - np.arange(len(clock))) > 1e-9)
        out[..., held, :] += read_at(slow, clock[held]) - slow[..., held, :]
    return out


def rhythm_map(generator, audio16k, frames: int, pause_calm=None, emphasis=None, features=None):
    """The speech rhythm's map for `generator`'s output from the speech's pauses and loudness, or
    None when both settings are 0. None settings: the checkpoint config's defaults, else this
    module's. The generator's unnormalised `features` (with VAD and prosody columns) save a second
    VAD pass."""
    config = generator.config
    calm = config.get("default_pause_calm", DEFAULT_PAUSE_CALM) if pause_calm is None else pause_calm
    gain = config.get("default_emphasis", DEFAULT_EMPHASIS) if emphasis is None else emphasis
    if float(calm) == 0 and float(gain) == 0:
        return None
    speech = None if features is None else rhythm_from_features(features, generator.feature_config,
                                                                generator.fps, frames)
    speech = speech or rhythm_from_audio(audio16k, generator.fps, frames)
    return speech.map(calm, gain, generator.fps)
