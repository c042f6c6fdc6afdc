"""Speech features aligned exactly to motion frames.

Motion frame t covers audio time [t/fps, (t+1)/fps); with k = config.subframes, feature row
t*k + s covers [(t + s/k)/fps, (t + (s+1)/k)/fps) and its analysis window is centred on the middle
of that interval. The number of rows is always n_frames(len(audio), fps) * k, for any length.

Default ("logmel", shipped): log-mel spectrum + log energy (+ optional pitch) + spectral flux (onset strength),
numpy/scipy only. Optional ("wavlm", seed 1): a Hugging Face WavLMModel from a local folder.
"""
import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from .audio import SAMPLE_RATE, SignalView, load_audio, n_frames
from .cache import SpeechCache
from ..errors import AudioError
from .prosody import PROSODY_COLUMNS, normalise_per_utterance, prosody_columns, speech_rows

FEATURE_VERSION = 1  # bump when the computation changes: invalidates caches
_BLOCK_ROWS = 1024   # analysis windows per block (bounded memory for long input)


class FeatureError(AudioError):
    """Feature extraction cannot run (e.g. the WavLM folder is missing)."""


@dataclass
class FeatureConfig:
    kind: str = "logmel"            # "logmel" | "wavlm"
    subframes: int = 2              # feature rows per motion frame (k)
    n_mels: int = 64
    win_length: int = 800           # samples (50 ms): a little longer than a sub-frame at 20 fps, k=2
    n_fft: int = 1024
    fmin: float = 60.0
    fmax: float = 7600.0
    energy: bool = True
    flux: bool = True
    pitch: bool = False             # + voicing strength and voiced log F0 (60-400 Hz, autocorrelation)
    loudness_normalise: bool = True  # gain so that speech RMS is -20 dBFS: recordings differ by >12 dB
    # speaker- and room-independent additions (core.speech.prosody; off in checkpoints trained before them)
    vad: bool = False               # + Silero speech probability
    prosody: bool = False           # + relative energy, per-utterance F0 z, voicing, onset strength, rate
    utterance_normalise: bool = False  # log-mel, energy and flux: mean/variance over the utterance's speech
    wavlm_path: str | None = None   # local folder with config.json + weights (save_pretrained layout)
    wavlm_layer: int | str | list = -1  # hidden-state index, "mean", or weights for a layer-weighted sum
    wavlm_chunk_seconds: float = 20.0

    def __post_init__(self):
        if self.kind not in ("logmel", "wavlm"):
            raise FeatureError(f"unknown feature kind {self.kind!r}: use 'logmel' or 'wavlm'")
        if int(self.subframes) < 1:
            raise FeatureError("subframes must be at least 1")
        self.subframes = int(self.subframes)

    @property
    def dim(self) -> int:
        if self.kind == "wavlm":
            return _wavlm_model(self.wavlm_path).config.hidden_size
        return self.base_dim + int(self.vad) + len(PROSODY_COLUMNS) * int(self.prosody)

    @property
    def base_dim(self) -> int:
        """Columns of the spectral part (log-mel, energy, autocorrelation pitch, flux)."""
        return self.n_mels + int(self.energy) + 2 * int(self.pitch) + int(self.flux)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "FeatureConfig":
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


def frame_centres(num_rows: int, fps: float, subframes: int) -> np.ndarray:
    """Centre time (seconds) of every feature row."""
    return (np.arange(num_rows) + 0.5) / (fps * subframes)


def _mel_filterbank(config: FeatureConfig, n_fft: int) -> np.ndarray:
    """(n_fft//2+1, n_mels) triangular filters on the HTK mel scale."""
    def hz_to_mel(f):
        return 2595.0 * np.log10(1.0 + f / 700.0)

    def mel_to_hz(m):
        return 700.0 * (10.0 ** (m / 2595.0) - 1.0)

    fmax = min(config.fmax, SAMPLE_RATE / 2)
    edges = mel_to_hz(np.linspace(hz_to_mel(config.fmin), hz_to_mel(fmax), config.n_mels + 2))
    bins = np.fft.rfftfreq(n_fft, 1.0 / SAMPLE_RATE)
    lower, centre, upper = edges[:-2, None], edges[1:-1, None], edges[2:, None]
    rising = (bins[None] - lower) / (centre - lower)
    falling = (upper - bins[None]) / (upper - centre)
    bank = np.maximum(0.0, np.minimum(rising, falling))
    bank *= (2.0 / (upper - lower))  # equal area (Slaney normalisation): bands comparable in level
    return bank.T.astype(np.float32)


def _loudness_gain(signal: SignalView) -> float:
    """Gain bringing the RMS of the non-silent 50 ms frames to -20 dBFS (1.0 for silence)."""
    frame = 800
    usable = len(signal) // frame * frame
    if usable == 0:
        return 1.0
    # blocks of 4096 frames: bounded memory
    rms = np.concatenate([np.sqrt(np.mean(block.reshape(-1, frame).astype(np.float64) ** 2, axis=1))
                          for block in signal.blocks(4096 * frame, usable)])
    active = rms[rms > 10 ** (-50 / 20)]
    if active.size == 0:
        return 1.0
    level = np.sqrt(np.mean(active ** 2))
    return float(np.clip(0.1 / level, 10 ** (-40 / 20), 10 ** (40 / 20)))


def _logmel_features(signal: SignalView, fps: float, config: FeatureConfig, timings=None) -> np.ndarray:
    started = time.perf_counter()
    rows = n_frames(len(signal), fps) * config.subframes
    dim = config.dim
    if rows == 0:
        return np.zeros((0, dim), dtype=np.float32)
    if config.loudness_normalise:
        signal = signal.scaled(_loudness_gain(signal))
    # the window always covers its whole row interval, so no audio falls between rows
    win = max(int(config.win_length), int(np.ceil(SAMPLE_RATE / (fps * config.subframes))))
    n_fft = max(int(config.n_fft), 1 << int(np.ceil(np.log2(win))))
    starts = np.round(frame_centres(rows, fps, config.subframes) * SAMPLE_RATE - win / 2).astype(np.int64)
    window = np.hanning(win + 2)[1:-1].astype(np.float32)
    bank = _mel_filterbank(config, n_fft)
    out = np.zeros((rows, dim), dtype=np.float32)
    power = np.zeros(rows, dtype=np.float64)
    offsets = np.arange(win)
    for begin in range(0, rows, _BLOCK_ROWS):
        block_starts = starts[begin:begin + _BLOCK_ROWS]
        # this block's stretch of audio, zero where it runs past either end
        low = int(block_starts[0])
        piece = signal.read(low, int(block_starts[-1]) + win)
        frames = piece[(block_starts - low)[:, None] + offsets[None]]
        spectrum = np.abs(np.fft.rfft(frames * window, n=n_fft, axis=1)) ** 2
        mel = np.log(spectrum.astype(np.float32) @ bank + 1e-6)
        out[begin:begin + len(block_starts), :config.n_mels] = mel
        frame_power = np.mean(frames ** 2, axis=1)
        power[begin:begin + len(block_starts)] = frame_power
        column = config.n_mels
        if config.energy:
            out[begin:begin + len(block_starts), column] = np.log(frame_power + 1e-8)
            column += 1
        if config.pitch:
            voicing, log_f0 = _pitch(frames * window, window)
            out[begin:begin + len(block_starts), column] = voicing
            out[begin:begin + len(block_starts), column + 1] = log_f0
    mel = out[:, :config.n_mels]
    flux = np.zeros(rows, dtype=np.float32)
    for begin in range(1, rows, _BLOCK_ROWS):   # blocks: no (rows, n_mels) temporaries
        stop = min(begin + _BLOCK_ROWS, rows)
        flux[begin:stop] = np.maximum(mel[begin:stop] - mel[begin - 1:stop - 1], 0.0).mean(axis=1)
    if config.flux:
        out[:, config.base_dim - 1] = flux
    _lap(timings, "log-mel, energy, flux", started)
    if config.vad or config.prosody or config.utterance_normalise:
        _utterance_columns(out, signal, power, flux, fps, config, timings)
    return out


def _lap(timings, stage, started):
    """Add the time since `started` to timings[stage] (benchmark instrumentation); -> now."""
    now = time.perf_counter()
    if timings is not None:
        timings[stage] = timings.get(stage, 0.0) + now - started
    return now


def _utterance_columns(out, signal: SignalView, power, flux, fps, config, timings=None):
    """Fill the per-utterance parts of `out` (see core.speech.prosody) in place; `signal` is the speech
    as the log-mel features saw it (padded, gain applied)."""
    started = time.perf_counter()
    rows = out.shape[0]
    times = frame_centres(rows, fps, config.subframes)
    energy_db = 10.0 * np.log10(power + 1e-10)
    probability = None
    if config.vad:
        from .vad import speech_activity
        probability = speech_activity(signal, times)[0]
        started = _lap(timings, "voice activity (Silero)", started)
    speech = speech_rows(probability, energy_db)
    if config.utterance_normalise:
        spectral = list(range(config.n_mels)) + ([config.n_mels] if config.energy else []) \
            + ([config.base_dim - 1] if config.flux else [])
        for first in range(0, len(spectral), 8):  # 8 columns at a time: no (rows, 66) temporaries
            columns = spectral[first:first + 8]
            out[:, columns] = normalise_per_utterance(out[:, columns], speech)
        started = _lap(timings, "per-utterance normalisation", started)
    column = config.base_dim
    if config.vad:
        out[:, column] = probability
        column += 1
    if config.prosody:
        out[:, column:column + len(PROSODY_COLUMNS)] = prosody_columns(
            signal, times, energy_db, flux, speech, fps * config.subframes, timings)


PITCH_RANGE_HZ = (60.0, 400.0)
VOICING_THRESHOLD = 0.45


def _pitch(windowed: np.ndarray, window: np.ndarray):
    """Normalised autocorrelation pitch per row: (voicing strength in [0, 1], log F0 in Hz where
    voicing > VOICING_THRESHOLD else 0). The window's own autocorrelation is divided out so the
    taper does not favour short lags."""
    win = windowed.shape[1]
    n = 1 << int(np.ceil(np.log2(2 * win)))  # no circular wrap-around
    power = np.abs(np.fft.rfft(windowed, n=n, axis=1)) ** 2
    autocorr = np.fft.irfft(power, n=n, axis=1)[:, :win]
    window_autocorr = np.fft.irfft(np.abs(np.fft.rfft(window, n=n)) ** 2, n=n)[:win]
    low = int(SAMPLE_RATE / PITCH_RANGE_HZ[1])
    high = min(int(SAMPLE_RATE / PITCH_RANGE_HZ[0]), win // 2)
    energy = autocorr[:, :1]
    normalised = autocorr[:, low:high + 1] / np.maximum(energy, 1e-10) * (window_autocorr[0] /
                                                                          window_autocorr[low:high + 1])
    # the shortest lag whose local peak is within 10 % of the best: multiples of the period
    # correlate as well and would give octave errors
    peak = np.zeros_like(normalised, dtype=bool)
    peak[:, 1:-1] = (normalised[:, 1:-1] >= normalised[:, :-2]) & (normalised[:, 1:-1] >= normalised[:, 2:])
    good = peak & (normalised >= 0.9 * normalised.max(axis=1, keepdims=True))
    best = np.where(good.any(axis=1), np.argmax(good, axis=1), np.argmax(normalised, axis=1))
    strength = np.clip(normalised[np.arange(len(best)), best], 0.0, 1.0)
    # parabolic interpolation of the peak for sub-sample lags
    left = normalised[np.arange(len(best)), np.maximum(best - 1, 0)]
    right = normalised[np.arange(len(best)), np.minimum(best + 1, normalised.shape[1] - 1)]
    centre = normalised[np.arange(len(best)), best]
    denominator = left - 2 * centre + right
    shift = np.where(np.abs(denominator) > 1e-12, 0.5 * (left - right) / np.where(
        np.abs(denominator) > 1e-12, denominator, 1.0), 0.0)
    lag = low + best + np.clip(shift, -0.5, 0.5)
    silent = energy[:, 0] < 1e-8
    strength = np.where(silent, 0.0, strength)
    log_f0 = np.where(strength > VOICING_THRESHOLD, np.log(SAMPLE_RATE / lag), 0.0)
    return strength.astype(np.float32), log_f0.astype(np.float32)


_WAVLM_CACHE = {}


def _wavlm_model(path):
    if not path:
        raise FeatureError("WavLM features need a local model folder (wavlm_path); weights cannot be "
                           "downloaded here. Download e.g. microsoft/wavlm-base-plus elsewhere and point "
                           "to the folder with its config.json.")
    path = Path(path).expanduser()
    if not (path / "config.json").is_file():
        raise FeatureError(f"WavLM model folder {path} not found or has no config.json. Give the folder "
                           "written by save_pretrained() (config.json + model weights).")
    key = str(path.resolve())
    if key not in _WAVLM_CACHE:
        try:
            from transformers import WavLMModel
        except ImportError as error:
            raise FeatureError("WavLM features need the optional package 'transformers' "
                               "(pip install transformers); the default log-mel features do not.") from error
        try:
            model = WavLMModel.from_pretrained(str(path))
        except Exception as error:  # transformers raises OSError/ValueError/... for bad folders
            raise FeatureError(f"cannot load WavLM from {path}: {error}") from error
        model.eval()
        _WAVLM_CACHE[key] = model
    return _WAVLM_CACHE[key]


def _wavlm_features(audio: np.ndarray, fps: float, config: FeatureConfig) -> np.ndarray:
    model = _wavlm_model(config.wavlm_path)  # first: a missing folder is reported before importing torch
    import torch

    rows = n_frames(len(audio), fps) * config.subframes
    dim = model.config.hidden_size
    out = np.zeros((rows, dim), dtype=np.float32)
    if rows == 0:
        return out
    # WavLM's conv front end: receptive field 400 samples, stride 320 -> frame i centred at 320 i + 200
    stride, field = 320, 400
    targets = frame_centres(rows, fps, config.subframes) * SAMPLE_RATE  # in samples
    chunk = int(config.wavlm_chunk_seconds * SAMPLE_RATE)
    context = SAMPLE_RATE  # 1 s each side so chunk borders do not change the features much
    signal = audio.astype(np.float32)
    # per-utterance normalisation, as Wav2Vec2FeatureExtractor(do_normalize=True) does
    signal = (signal - signal.mean()) / np.sqrt(signal.var() + 1e-7)
    with torch.no_grad():
        for begin in range(0, len(signal), chunk):
            end = min(len(signal), begin + chunk)
            selected = np.nonzero((targets >= begin) & (targets < end))[0]
            if begin + chunk >= len(signal):
                selected = np.nonzero(targets >= begin)[0]
            if selected.size == 0:
                continue
            left = max(0, begin - context)
            piece = signal[left:min(len(signal), end + context)]
            if len(piece) < field:
                piece = np.pad(piece, (0, field - len(piece)))
            result = model(torch.from_numpy(piece)[None], output_hidden_states=True)
            states = result.hidden_states
            if config.wavlm_layer == "mean":
                hidden = torch.stack(states).mean(0)[0]
            elif isinstance(config.wavlm_layer, (list, tuple)):
                weights = torch.tensor([float(w) for w in config.wavlm_layer])
                if len(weights) != len(states) or weights.sum() == 0:
                    raise FeatureError(f"wavlm_layer weights need {len(states)} values (embedding + each "
                                       f"layer) with a non-zero sum, got {list(config.wavlm_layer)}")
                hidden = torch.einsum("l,lbtd->btd", weights / weights.sum(), torch.stack(states))[0]
            else:
                hidden = states[int(config.wavlm_layer)][0]
            hidden = hidden.numpy()
            centres = left + np.arange(hidden.shape[0]) * stride + field / 2
            for d in range(dim):
                out[selected, d] = np.interp(targets[selected], centres, hidden[:, d])
    return out


def compute_features(audio16k: np.ndarray, fps: float, config: FeatureConfig | None = None,
                     timings: dict | None = None, pad: tuple[int, int] = (0, 0)) -> np.ndarray:
    """(n_frames(len(audio16k) + sum(pad), fps) * config.subframes, config.dim) float32: the
    features of the speech with pad[0] samples of silence before it and pad[1] after (as if
    concatenated, without the copy). `timings` (a dict) receives the seconds spent per stage
    (log-mel features only; then they are computed, never taken from FEATURES)."""
    config = config or FeatureConfig()
    audio16k = np.asarray(audio16k, dtype=np.float32)
    if audio16k.ndim != 1:
        raise AudioError(f"audio must be mono 1-D at 16 kHz, got shape {audio16k.shape}; use load_audio()")
    if not all(np.isfinite(audio16k[i:i + (1 << 20)]).all() for i in range(0, len(audio16k), 1 << 20)):
        raise AudioError("audio contains NaN or infinite samples")
    signal = SignalView(audio16k, *pad)
    if config.kind == "wavlm":
        return _wavlm_features(signal.read(0, len(signal)) if any(pad) else audio16k, fps, config)
    if timings is not None:   # a measurement of the work itself
        return _logmel_features(signal, fps, config, timings)
    settings = {"version": FEATURE_VERSION, "fps": float(fps), "config": config.to_dict(), "pad": [int(p) for p in pad]}
    return FEATURES.get(audio16k, settings, lambda: _logmel_features(signal, fps, config))


# the features of the last speech computed (core.speech.cache): a new seed, style or energy on the
# same speech reuses them
FEATURES = SpeechCache()


# --- cache ---------------------------------------------------------------------------------------

def cache_dir(override=None) -> Path:
    """Feature cache folder: the argument, $GESTURE_ADDON_CACHE, or ~/.cache/gesture_addon."""
    base = override or os.environ.get("GESTURE_ADDON_CACHE") or Path.home() / ".cache" / "gesture_addon"
    return Path(base) / "features"


def file_digest(path) -> bytes:
    """sha256 of a file, read in blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.digest()


def feature_cache_key(content_digest: bytes, fps: float, config: FeatureConfig) -> str:
    settings = config.to_dict()
    if config.kind == "wavlm" and config.wavlm_path:
        # the model folder's weights are part of the key (by size and mtime: hashing GBs is slow)
        folder = Path(config.wavlm_path).expanduser()
        settings["wavlm_files"] = sorted((p.name, p.stat().st_size, int(p.stat().st_mtime))
                                         for p in folder.glob("*") if p.is_file())
    description = json.dumps({"v": FEATURE_VERSION, "fps": float(fps), "config": settings}, sort_keys=True)
    digest = hashlib.sha256()
    digest.update(content_digest)
    digest.update(description.encode())
    return digest.hexdigest()


def features_for_file(path, fps: float, config: FeatureConfig | None = None, cache=None) -> np.ndarray:
    """compute_features(load_audio(path)) with an on-disk cache keyed by file content + settings."""
    config = config or FeatureConfig()
    path = Path(path)
    if not path.is_file():
        raise AudioError(f"audio file not found: {path}. Choose an existing WAV/FLAC/OGG/MP3 file.")
    try:
        content_digest = file_digest(path)
    except OSError as error:
        raise AudioError(f"cannot read audio file {path}: {error.strerror or error}") from error
    target = cache_dir(cache) / (feature_cache_key(content_digest, fps, config) + ".npy")
    if target.is_file():
        try:
            return np.load(target, allow_pickle=False)
        except (OSError, ValueError):
            pass  # damaged cache entry: recompute and overwrite
    features = compute_features(load_audio(path), fps, config)
    from ..atomic import atomic_path
    try:
        with atomic_path(target) as temporary:
            np.save(temporary, features)
    except OSError:
        pass  # a read-only cache must not stop feature extraction
    return features
