"""Voice activity from Silero VAD v5/v6 (the `silero-vad` PyPI package), run in plain torch.

The package ships its network as TorchScript/ONNX and, since v6, as `silero_vad_16k.safetensors`
(the weights of its `tinygrad_model.py`). This module rebuilds that small network in torch and
loads those safetensors from the installed package: no code is executed on loading, nothing is
downloaded, and importing the package (whose `model.py` calls `torch.set_num_threads(1)` as a
side effect) is avoided. Unlike the package's chunk loop, the convolutional front end runs on all
512-sample chunks in one batch and only the LSTM runs over time: faster, with the same outputs
(tests/speech/test_voices.py compares with the package's TorchScript model).
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from .audio import SAMPLE_RATE, SignalView
from .cache import SpeechCache
from ..errors import AudioError

CHUNK = 512          # samples per VAD decision at 16 kHz (32 ms)
CONTEXT = 64         # samples of the previous chunk the model sees
BLOCK = 1024         # chunks per batch (33 s of audio)
SPEECH_THRESHOLD = 0.5   # Silero's defaults: enter speech above 0.5, leave below 0.35
EXIT_THRESHOLD = 0.35
PACKAGE = "silero-vad==6.2.3"


class VADError(AudioError):
    """The voice-activity detector cannot run (package missing)."""


def weights_path() -> Path:
    spec = importlib.util.find_spec("silero_vad")  # locates the package without importing it
    if spec is None or not spec.submodule_search_locations:
        raise VADError(f"the voice-activity detector needs the package {PACKAGE} "
                       f"(pip install {PACKAGE}); its weights ship inside the package")
    path = Path(list(spec.submodule_search_locations)[0]) / "data" / "silero_vad_16k.safetensors"
    if not path.is_file():
        raise VADError(f"{path} not found: install {PACKAGE} (v6 ships the safetensors weights)")
    return path


_MODEL = None


def _model():
    global _MODEL
    if _MODEL is None:
        import torch
        from safetensors.torch import load_file
        from torch import nn

        class SileroVAD(nn.Module):
            """Silero VAD 16 kHz: learned STFT (256/128) -> 4 Conv1d -> LSTM(128) -> sigmoid."""

            def __init__(self):
                super().__init__()
                self.stft_conv = nn.Conv1d(1, 258, kernel_size=256, stride=128, bias=False)
                self.conv1 = nn.Conv1d(129, 128, 3, padding=1)
                self.conv2 = nn.Conv1d(128, 64, 3, stride=2, padding=1)
                self.conv3 = nn.Conv1d(64, 64, 3, stride=2, padding=1)
                self.conv4 = nn.Conv1d(64, 128, 3, padding=1)
                self.lstm = nn.LSTM(128, 128, batch_first=True)
                self.final_conv = nn.Conv1d(128, 1, 1)

            def forward(self, chunks, state=None):  # (N, CONTEXT + CHUNK) -> (N,) probability, state
                x = nn.functional.pad(chunks, (0, 64), mode="reflect").unsqueeze(1)
                x = self.stft_conv(x)
                x = (x[:, :129] ** 2 + x[:, 129:] ** 2).sqrt()
                for conv in (self.conv1, self.conv2, self.conv3, self.conv4):
                    x = conv(x).relu()
                hidden, state = self.lstm(x.squeeze(-1)[None], state)  # the chunks in time order
                out = self.final_conv(hidden[0].relu().unsqueeze(-1)).sigmoid()
                return out[:, 0, 0], state

        state = load_file(str(weights_path()))
        renamed = {}
        for key, value in state.items():
            if key.startswith("lstm_cell."):  # LSTMCell and one-layer LSTM share the gate layout
                key = "lstm." + key.split(".", 1)[1] + "_l0"
            renamed[key] = value
        model = SileroVAD()
        model.load_state_dict(renamed)
        model.eval()
        _MODEL = model
    return _MODEL


def speech_probability(audio16k) -> tuple[np.ndarray, np.ndarray]:
    """(probabilities (N,), chunk centre times in s (N,)): one Silero decision per 32 ms chunk.
    audio16k: a 1-D array or a core.speech.audio.SignalView (read block by block, never copied whole)."""
    if not isinstance(audio16k, SignalView):   # the rhythm's pass over the plain speech: kept (PROBABILITIES)
        audio = np.asarray(audio16k, dtype=np.float32).ravel()
        return PROBABILITIES.get(audio, {"chunk": CHUNK, "context": CONTEXT},
                                 lambda: _probability(SignalView(audio)))
    return _probability(audio16k)


# the rhythm's voice activity of the last speech (core.speech.cache)
PROBABILITIES = SpeechCache()


def _probability(signal: SignalView) -> tuple[np.ndarray, np.ndarray]:
    import torch

    n = int(np.ceil(len(signal) / CHUNK))
    if n == 0:
        return np.zeros(0, np.float32), np.zeros(0)
    model, probs, state = _model(), np.zeros(n, np.float32), None
    window = np.arange(CONTEXT + CHUNK)[None]
    with torch.no_grad():
        for begin in range(0, n, BLOCK):  # blocks bound the memory; the LSTM state runs on
            chunks = np.arange(begin, min(n, begin + BLOCK))
            # each chunk with the CONTEXT samples before it (silence before the first)
            piece = signal.read(begin * CHUNK - CONTEXT, (chunks[-1] + 1) * CHUNK)
            block, state = model(torch.from_numpy(piece[(chunks - begin)[:, None] * CHUNK + window]), state)
            probs[chunks] = block.numpy()
    return probs, (np.arange(n) + 0.5) * CHUNK / SAMPLE_RATE


def speech_mask(probabilities: np.ndarray) -> np.ndarray:
    """Speech/non-speech per chunk with Silero's hysteresis (enter > 0.5, leave < 0.35)."""
    mask = np.zeros(len(probabilities), dtype=bool)
    speaking = False
    for i, p in enumerate(probabilities):
        speaking = p > SPEECH_THRESHOLD if not speaking else p >= EXIT_THRESHOLD
        mask[i] = speaking
    return mask


def speech_activity(audio16k, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(speech probability, speech mask) sampled at `times` (s): nearest VAD chunk."""
    probs, centres = speech_probability(audio16k)
    if len(probs) == 0:
        return np.zeros(len(times), np.float32), np.zeros(len(times), bool)
    index = np.clip(np.floor(np.asarray(times) * SAMPLE_RATE / CHUNK).astype(np.int64), 0, len(probs) - 1)
    return probs[index], speech_mask(probs)[index]


# shorter silences are stop closures and breaths inside a phrase, not pauses
PAUSE_MIN_S = 0.3


def pauses(speech: np.ndarray, rate: float) -> list:
    """[(start, stop)] index ranges of the non-speech runs of at least PAUSE_MIN_S in a speech
    mask sampled at `rate` per second: the one pause detector of the rhythm and the evaluation."""
    speech = np.asarray(speech, dtype=bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[1], speech.astype(np.int8), [1]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2]) if (b - a) / rate >= PAUSE_MIN_S]
