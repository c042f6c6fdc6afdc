"""Speech input: any soundfile-readable file or bytes -> mono float32 at 16 kHz.

Files are read and resampled in blocks, so memory stays bounded by the output (a 30-minute file
needs about 115 MB for its 16 kHz float32 result, not several copies at the source rate).
"""
import io
from math import gcd
from pathlib import Path

import numpy as np

from ..errors import AudioError

SAMPLE_RATE = 16000
MAX_SECONDS = 3 * 3600  # longer input is almost certainly a mistake; refuse it clearly
_BLOCK_SECONDS = 30


def n_frames(num_samples: int, fps: float) -> int:
    """The single definition of the output length: round(num_samples / 16000 * fps)."""
    return int(round(num_samples / SAMPLE_RATE * fps))


def _describe(source):
    return "the audio data" if isinstance(source, (bytes, bytearray, memoryview)) else str(source)


def _resampler(rate):
    """Block-wise polyphase resampling equal to one resample_poly call on the whole signal."""
    divisor = gcd(SAMPLE_RATE, rate)
    up, down = SAMPLE_RATE // divisor, rate // divisor
    if up == down:   # 16 kHz passes through without importing scipy.signal, which is slow to import
        return up, down, 0, None
    from scipy.signal import resample_poly

    # input context each side: longer than resample_poly's default filter half-length
    # (10 * max(up, down) taps at the upsampled rate = 10 * max(up, down) / up input samples)
    context = down * int(np.ceil((10 * max(up, down) / up + 16) / down))
    return up, down, context, resample_poly


def load_audio(source, max_seconds: float = MAX_SECONDS) -> np.ndarray:
    """Path (wav/flac/ogg/mp3 and anything libsndfile reads) or bytes -> float32 mono 16 kHz.
    Raises AudioError for unreadable, empty, non-finite or overlong input. Silence is valid."""
    name = _describe(source)
    with _open(source, name) as handle:
        _check_size(handle, name, max_seconds)
        try:
            audio = _read_resampled(handle, name)
        except AudioError:
            raise
        except Exception as error:
            raise AudioError(f"cannot decode {name} ({error}); the file is damaged or truncated.") from error
    if audio.size == 0:
        raise AudioError(f"{name} contains no audio samples. Choose a file with speech in it.")
    return np.ascontiguousarray(audio, dtype=np.float32)


def _open(source, name):
    import soundfile as sf

    if isinstance(source, (bytes, bytearray, memoryview)):
        handle_source = io.BytesIO(bytes(source))
    else:
        path = Path(source)
        if not path.is_file():
            raise AudioError(f"audio file not found: {path}. Choose an existing WAV/FLAC/OGG/MP3 file.")
        handle_source = str(path)
    try:
        return sf.SoundFile(handle_source)
    except Exception as error:  # soundfile raises LibsndfileError/RuntimeError/TypeError
        raise AudioError(f"cannot read {name} as audio ({error}). Use a WAV, FLAC, OGG or MP3 file.") from error


def _check_size(handle, name, max_seconds):
    rate, total = handle.samplerate, handle.frames
    if rate <= 0:
        raise AudioError(f"{name}: invalid sample rate {rate}")
    if total == 0:
        raise AudioError(f"{name} contains no audio samples. Choose a file with speech in it.")
    if total > 0 and total / rate > max_seconds:
        raise AudioError(f"{name} is {total / rate / 60:.1f} minutes long; the limit is "
                         f"{max_seconds / 60:.0f} minutes. Cut it into shorter pieces.")


class _Output:
    """The 16 kHz result, written into one array preallocated from the header's frame count (no
    list + concatenate copy at the end); a list of pieces when the count is unknown or wrong."""

    def __init__(self, expected: int | None):
        self.result = np.empty(expected, dtype=np.float32) if expected else None
        self.written = 0
        self.pieces = []

    def add(self, values):
        if self.result is not None and self.written + len(values) <= len(self.result):
            self.result[self.written:self.written + len(values)] = values
        else:
            if self.result is not None:
                self.pieces.append(self.result[:self.written])
                self.result = None
            self.pieces.append(values)
        self.written += len(values)

    def audio(self) -> np.ndarray:
        if self.result is not None:
            return self.result[:self.written]
        return np.concatenate(self.pieces) if self.pieces else np.zeros(0, dtype=np.float32)


def _mono_blocks(handle, name, block):
    """(mono float32 block, is_last) over the file; NaN/inf samples are an AudioError."""
    finished = False
    while not finished:
        chunk = handle.read(block, dtype="float32", always_2d=True)
        finished = len(chunk) < block
        mono = chunk.mean(axis=1) if chunk.shape[1] > 1 else chunk[:, 0]
        if not np.isfinite(mono).all():
            raise AudioError(f"{name} contains NaN or infinite samples; the file is damaged.")
        yield mono, finished


def _read_resampled(handle, name) -> np.ndarray:
    """Streaming overlap-save: each block is resampled with `context` real samples on both sides
    (zeros at the file ends, like a whole-signal call) and the margins are cut off, so the result
    equals one resample_poly call on the whole signal. 16 kHz input passes through untouched."""
    rate, total = handle.samplerate, handle.frames
    up, down, context, resample_poly = _resampler(rate)
    block = max(down, (_BLOCK_SECONDS * rate // down) * down)  # a multiple of `down`
    output = _Output(-(-total * up // down) if total > 0 else None)
    previous_tail = np.zeros(0, dtype=np.float32)
    pending = np.zeros(0, dtype=np.float32)
    for mono, finished in _mono_blocks(handle, name, block):
        pending = np.concatenate([pending, mono])
        if up == down:
            output.add(pending)
            pending = np.zeros(0, dtype=np.float32)
            continue
        # emit all whole multiples of `down` that have full right context (or all at the end)
        ready = len(pending) if finished else max(0, len(pending) - context)
        ready = ready if finished else (ready // down) * down
        if ready == 0:
            continue
        right = pending[ready:ready + context]
        window = np.concatenate([previous_tail, pending[:ready], right])
        out = resample_poly(window.astype(np.float64), up, down)
        start = len(previous_tail) * up // down
        length = -(-ready * up // down) if finished else ready * up // down
        output.add(out[start:start + length].astype(np.float32))
        previous_tail = np.concatenate([previous_tail, pending[:ready]])[-context:]
        pending = pending[ready:]
    return output.audio()


def visible_audio(full: np.ndarray, first: int, count: int) -> np.ndarray:
    """Samples [first, first + count) of `full`, zero outside it (a strip may reach past its sound)."""
    audio = np.zeros(count, dtype=np.float32)
    lo, hi = max(first, 0), min(first + count, len(full))
    if hi > lo:
        audio[lo - first:hi - first] = full[lo:hi]
    return audio


def over_frames(audio: np.ndarray, fps: float) -> np.ndarray:
    """The speech over the n_frames(len(audio), fps) whole frames a timeline shows of it (a sound
    strip of it is that long): trimmed or padded with silence. The command line at a scene's rate
    and the add-on then hand the pipeline the same samples, and so get the same take."""
    count = int(round(n_frames(len(audio), fps) / fps * SAMPLE_RATE))
    return audio if count == len(audio) else visible_audio(audio, 0, count)


class SignalView:
    """`audio` with `before` and `after` samples of silence around it, times `gain`, read piece by
    piece: features of padded or gain-normalised speech without a padded or scaled copy of it
    (0.7 GB per copy at the 3-hour limit). Reads equal slices of the materialised signal bit for
    bit."""

    def __init__(self, audio: np.ndarray, before: int = 0, after: int = 0, gain: float = 1.0):
        self.audio = audio
        self.before, self.after = int(before), int(after)
        self.gain = np.float32(gain)

    def __len__(self) -> int:
        return self.before + len(self.audio) + self.after

    def scaled(self, gain: float) -> "SignalView":
        return SignalView(self.audio, self.before, self.after, gain)

    def read(self, low: int, high: int) -> np.ndarray:
        """Samples [low, high) as float32, zero outside the signal."""
        piece = visible_audio(self.audio, int(low) - self.before, int(high) - int(low))
        if self.gain != 1:
            piece *= self.gain
        return piece

    def blocks(self, size: int, end: int | None = None):
        """Consecutive pieces of `size` samples (the last one shorter) up to `end` (default: all)."""
        end = len(self) if end is None else end
        for start in range(0, end, size):
            yield self.read(start, min(start + size, end))
