"""Results computed from a speech array, kept in memory for the same samples and settings.

Generate again with a new seed, style or energy, or regenerate a range, and the speech is the
same: its features (core.speech.features) and the rhythm's voice activity (core.speech.vad) are
taken from here instead of being computed again. Keyed by a digest of the samples themselves, so
a strip's audio read afresh from the scene hits, and any change of the audio or of the settings
misses. The last few results are kept, up to a memory bound; copies are handed out, so a caller
that changes its array in place never changes the cache.
"""
from __future__ import annotations

import hashlib
import json
import threading
from collections import OrderedDict

import numpy as np

ENTRIES = 8
MAX_BYTES = 64 << 20   # an hour and a half of features: longer speech (hundreds of MB) is not kept


def digest(audio: np.ndarray, settings) -> bytes:
    """What identifies a result: the samples (dtype, length, bytes) and the JSON of `settings`."""
    audio = np.ascontiguousarray(audio)
    key = hashlib.blake2b(digest_size=20)
    key.update(json.dumps(settings, sort_keys=True, default=str).encode())
    key.update(f"{audio.dtype.str}{audio.shape}".encode())
    key.update(memoryview(audio.reshape(-1)).cast("B"))
    return key.digest()


def _copy(value):
    return tuple(_copy(v) for v in value) if isinstance(value, tuple) else np.array(value, copy=True)


def _size(value) -> int:
    return sum(_size(v) for v in value) if isinstance(value, tuple) else int(np.asarray(value).nbytes)


class SpeechCache:
    """compute() results by digest(audio, settings); arrays or tuples of arrays. Thread-safe (the
    add-on's preloading and Generate may run at once); `computed` and `reused` count the calls."""

    def __init__(self, entries: int = ENTRIES, max_bytes: int = MAX_BYTES):
        self.entries, self.max_bytes = int(entries), int(max_bytes)
        self._values = OrderedDict()
        self._lock = threading.Lock()
        self.computed = 0
        self.reused = 0

    def get(self, audio: np.ndarray, settings, compute):
        key = digest(audio, settings)
        with self._lock:
            if key in self._values:
                self._values.move_to_end(key)
                self.reused += 1
                return _copy(self._values[key])
        value = compute()
        self.computed += 1
        if _size(value) <= self.max_bytes:
            with self._lock:
                self._values[key] = _copy(value)
                while len(self._values) > self.entries or \
                        sum(_size(v) for v in self._values.values()) > self.max_bytes:
                    self._values.popitem(last=False)
        return value

    def clear(self):
        with self._lock:
            self._values.clear()
