"""Speech transformations: the degraded copies of the voices evaluation and training augmentation.

Pitch shift and time stretch: Rubber Band through `pedalboard`; formant shift: Praat's
"Change gender" through `praat-parselmouth` (formants scaled, pitch kept); EQ, reverb and gain:
pedalboard; noise: Gaussian noise at a signal-to-noise ratio measured against the speech level.
All take and return mono float32 at 16 kHz, the same length (except time_stretch).
"""
from __future__ import annotations

import numpy as np

from .audio import SAMPLE_RATE
from ..errors import AudioError

PACKAGES = "pedalboard==0.9.26 and praat-parselmouth==0.4.7"


class AugmentError(AudioError):
    """A speech transformation cannot run (package missing)."""


def _pedalboard():
    try:
        import pedalboard
    except ImportError as error:
        raise AugmentError(f"speech augmentation needs {PACKAGES} (pip install them)") from error
    return pedalboard


def _same_length(audio, out):
    out = np.asarray(out, dtype=np.float32).reshape(-1)[:len(audio)]
    return np.pad(out, (0, len(audio) - len(out))) if len(out) < len(audio) else out


def speech_rms(audio: np.ndarray) -> float:
    """RMS of the 50 ms frames within 40 dB of the loudest one (the speech, not the pauses)."""
    frame = SAMPLE_RATE // 20
    usable = len(audio) // frame * frame
    if usable == 0:
        return float(np.sqrt(np.mean(np.square(audio, dtype=np.float64)))) if len(audio) else 0.0
    rms = np.sqrt(np.mean(np.square(audio[:usable].reshape(-1, frame), dtype=np.float64), axis=1))
    active = rms[rms >= rms.max() * 10 ** (-40 / 20)]
    return float(np.sqrt(np.mean(active ** 2))) if active.size else 0.0


def pitch_shift(audio, semitones: float) -> np.ndarray:
    shifter = _pedalboard().PitchShift(semitones=float(semitones))
    return _same_length(audio, shifter(np.asarray(audio, np.float32), SAMPLE_RATE))


def formant_shift(audio, ratio: float) -> np.ndarray:
    """Formants scaled by `ratio` (>1: smaller vocal tract), pitch and duration kept."""
    try:
        import parselmouth
        from parselmouth.praat import call
    except ImportError as error:
        raise AugmentError(f"formant shifting needs {PACKAGES} (pip install them)") from error
    if not np.any(audio):
        return np.asarray(audio, np.float32).copy()
    sound = parselmouth.Sound(np.asarray(audio, np.float64), SAMPLE_RATE)
    # Praat: Change gender (pitch floor, ceiling, formant shift ratio, new median 0 = keep, range, duration)
    changed = call(sound, "Change gender", 75, 600, float(ratio), 0, 1, 1)
    return _same_length(audio, changed.values[0])


def add_noise(audio, snr_db: float, rng: np.random.Generator) -> np.ndarray:
    level = speech_rms(audio) / (10 ** (snr_db / 20))
    return (np.asarray(audio, np.float32) + rng.normal(0.0, level, len(audio)).astype(np.float32))


def reverb(audio, room_size: float = 0.7, wet_level: float = 0.35) -> np.ndarray:
    effect = _pedalboard().Reverb(room_size=float(room_size), wet_level=float(wet_level), dry_level=0.8)
    return _same_length(audio, effect(np.asarray(audio, np.float32), SAMPLE_RATE))


def equalise(audio, low_db: float, mid_db: float, high_db: float, mid_hz: float = 1500.0) -> np.ndarray:
    """Shelving EQ below 300 Hz and above 3 kHz and a peak at mid_hz: a different microphone/room."""
    pb = _pedalboard()
    chain = pb.Pedalboard([pb.LowShelfFilter(cutoff_frequency_hz=300, gain_db=float(low_db)),
                           pb.PeakFilter(cutoff_frequency_hz=float(mid_hz), gain_db=float(mid_db), q=1.0),
                           pb.HighShelfFilter(cutoff_frequency_hz=3000, gain_db=float(high_db))])
    return _same_length(audio, chain(np.asarray(audio, np.float32), SAMPLE_RATE))


def gain(audio, db: float) -> np.ndarray:
    """Level change; what exceeds full scale clips, as it would in a recording."""
    return np.clip(np.asarray(audio, np.float32) * np.float32(10 ** (db / 20)), -1.0, 1.0)


def time_stretch(audio, factor: float) -> np.ndarray:
    """Speech `factor` times as long (pitch kept): len(out) = round(len(audio) * factor)."""
    out = _pedalboard().time_stretch(np.asarray(audio, np.float32), SAMPLE_RATE,
                                     stretch_factor=1.0 / float(factor))
    length = int(round(len(audio) * factor))
    out = np.asarray(out, np.float32).reshape(-1)[:length]
    return np.pad(out, (0, length - len(out))) if len(out) < length else out


# The degraded copies of the validation speech in the voices evaluation (fixed, deterministic).
DEGRADATIONS = {
    "pitch +4 st": lambda a: pitch_shift(a, 4.0),
    "pitch -4 st": lambda a: pitch_shift(a, -4.0),
    "formants x1.18": lambda a: formant_shift(a, 1.18),
    "formants x0.85": lambda a: formant_shift(a, 0.85),
    "noise 10 dB SNR": lambda a: add_noise(a, 10.0, np.random.default_rng(10)),
    "noise 30 dB SNR": lambda a: add_noise(a, 30.0, np.random.default_rng(30)),
    "reverb": lambda a: reverb(a),
    "gain -12 dB": lambda a: gain(a, -12.0),
    "gain +6 dB": lambda a: gain(a, 6.0),
}


def random_augmentation(audio, rng: np.random.Generator) -> tuple[np.ndarray, str]:
    """One random chain for training: pitch (+-4 st), formants (x0.85-1.2), EQ (+-6 dB), reverb
    (half the time), noise (10-40 dB SNR, half the time), gain (-12..+6 dB). Returns (audio, what)."""
    steps = []
    out = np.asarray(audio, np.float32)
    semitones = float(rng.uniform(-4, 4))
    out = pitch_shift(out, semitones)
    steps.append(f"pitch {semitones:+.1f} st")
    ratio = float(np.exp(rng.uniform(np.log(0.85), np.log(1.2))))
    out = formant_shift(out, ratio)
    steps.append(f"formants x{ratio:.2f}")
    bands = rng.uniform(-6, 6, 3)
    out = equalise(out, *bands, mid_hz=float(rng.uniform(800, 3000)))
    steps.append("EQ " + "/".join(f"{b:+.0f}" for b in bands) + " dB")
    if rng.random() < 0.5:
        room = float(rng.uniform(0.3, 0.9))
        out = reverb(out, room_size=room, wet_level=float(rng.uniform(0.15, 0.45)))
        steps.append(f"reverb {room:.2f}")
    if rng.random() < 0.5:
        snr = float(rng.uniform(10, 40))
        out = add_noise(out, snr, rng)
        steps.append(f"noise {snr:.0f} dB")
    db = float(rng.uniform(-12, 6))
    out = gain(out, db)
    steps.append(f"gain {db:+.0f} dB")
    return out.astype(np.float32), ", ".join(steps)
