"""Objective gesture metrics on plain numpy arrays (no models, no data loading).

Conventions: joint positions are `(T, J, 3)` arrays in metres at `fps` frames per second;
times are in seconds; audio is mono float32 at 16 kHz. Every constant is a named default
argument so that the report can state it.

Definitions follow the field's reference code (see docs/ARCHITECTURE.md and the evaluation
notes): Fréchet distance as in GENEA's FGD evaluator / pytorch-fid, beat alignment as in
Bailando / BEAT, jerk and acceleration as in GENEA's numerical evaluations, diversity as in
Yoon et al. (TED) and L1div as in EMAGE.
"""
from __future__ import annotations

import warnings

import numpy as np
from scipy import linalg
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks

from ..speech.audio import SAMPLE_RATE

# ---------------------------------------------------------------------------------------------
# Fréchet distance
# ---------------------------------------------------------------------------------------------


def gaussian_stats(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance (np.cov, rowvar=False, N-1 normalisation) of `(N, D)` samples."""
    samples = np.asarray(samples, dtype=np.float64)
    if samples.ndim != 2 or samples.shape[0] < 2:
        raise ValueError(f"need (N >= 2, D) samples for a covariance, got shape {samples.shape}")
    return samples.mean(axis=0), np.atleast_2d(np.cov(samples, rowvar=False))


def frechet_distance_from_stats(mu1, sigma1, mu2, sigma2, eps: float = 1e-6) -> float:
    """||mu1 - mu2||^2 + Tr(S1 + S2 - 2 (S1 S2)^{1/2}).

    Safeguards (as in pytorch-fid / GENEA): if the matrix square root is not finite, add
    eps * I to both covariances and retry; a small imaginary part from round-off is dropped
    (a large one raises ValueError). The result is clipped at 0 (it is a squared distance;
    round-off can make it slightly negative for identical sets).
    """
    mu1, mu2 = np.atleast_1d(mu1).astype(np.float64), np.atleast_1d(mu2).astype(np.float64)
    sigma1, sigma2 = np.atleast_2d(sigma1).astype(np.float64), np.atleast_2d(sigma2).astype(np.float64)
    if mu1.shape != mu2.shape or sigma1.shape != sigma2.shape:
        raise ValueError(f"feature sizes differ: {mu1.shape} vs {mu2.shape}")
    diff = mu1 - mu2
    with warnings.catch_warnings():  # singular products are expected (handled below)
        warnings.simplefilter("ignore", linalg.LinAlgWarning)
        covmean = linalg.sqrtm(sigma1 @ sigma2)
        if not np.isfinite(covmean).all():
            offset = np.eye(sigma1.shape[0]) * eps
            covmean = linalg.sqrtm((sigma1 + offset) @ (sigma2 + offset))
    if np.iscomplexobj(covmean):
        if not np.allclose(np.diagonal(covmean).imag, 0, atol=1e-3):
            raise ValueError(f"Fréchet distance: imaginary component {np.max(np.abs(covmean.imag)):.3g}")
        covmean = covmean.real
    value = diff @ diff + np.trace(sigma1) + np.trace(sigma2) - 2.0 * np.trace(covmean)
    return float(max(value, 0.0))


def frechet_distance(samples_a: np.ndarray, samples_b: np.ndarray, eps: float = 1e-6) -> float:
    """Fréchet distance between Gaussians fitted to two `(N, D)` sample sets."""
    return frechet_distance_from_stats(*gaussian_stats(samples_a), *gaussian_stats(samples_b), eps=eps)


# ---------------------------------------------------------------------------------------------
# Kinematics
# ---------------------------------------------------------------------------------------------


def _check_positions(positions) -> np.ndarray:
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[-1] != 3:
        raise ValueError(f"positions must be (T, J, 3), got {positions.shape}")
    return positions


def joint_speed(positions: np.ndarray, fps: float) -> np.ndarray:
    """`(T-1, J)` speed of every joint in m/s (finite differences)."""
    positions = _check_positions(positions)
    return np.linalg.norm(np.diff(positions, axis=0), axis=-1) * fps


def derivative_magnitude(positions: np.ndarray, fps: float, order: int) -> float:
    """Mean over frames and joints of ||d^n p / dt^n|| (GENEA numerical evaluations).

    order=2: acceleration (m/s^2), order=3: jerk (m/s^3). Uses `np.diff(n=order)` scaled
    by fps**order. Returns nan for a sequence shorter than order + 1 frames.
    """
    positions = _check_positions(positions)
    if positions.shape[0] <= order:
        return float("nan")
    d = np.diff(positions, n=order, axis=0) * fps**order
    return float(np.linalg.norm(d, axis=-1).mean())


def jerk(positions: np.ndarray, fps: float) -> float:
    return derivative_magnitude(positions, fps, 3)


def acceleration(positions: np.ndarray, fps: float) -> float:
    return derivative_magnitude(positions, fps, 2)


def speed_histogram(positions_list, fps: float, bin_width: float = 0.05, max_speed: float = 3.0) -> np.ndarray:
    """Normalised histogram of per-joint speeds (m/s) pooled over sequences; the last bin
    collects everything above max_speed (GENEA `calc_histogram` style, in m/s)."""
    speeds = np.concatenate([joint_speed(p, fps).ravel() for p in positions_list])
    edges = np.arange(0.0, max_speed + bin_width, bin_width)
    counts, _ = np.histogram(np.minimum(speeds, max_speed - 1e-9), bins=edges)
    total = counts.sum()
    return counts / total if total else counts.astype(np.float64)


def hellinger_distance(p: np.ndarray, q: np.ndarray) -> float:
    """Hellinger distance between two discrete distributions, in [0, 1]."""
    p, q = np.asarray(p, np.float64), np.asarray(q, np.float64)
    bc = np.sum(np.sqrt(p * q))
    return float(np.sqrt(max(0.0, 1.0 - bc)))


# ---------------------------------------------------------------------------------------------
# Beats
# ---------------------------------------------------------------------------------------------

# Motion beats: mean joint speed smoothed with a Gaussian of this width (Bailando smooths
# with 5 frames at 60 fps = 0.083 s), then strict local minima.
MOTION_BEAT_SMOOTH_S = 0.1
# Onset detector (spectral flux)
ONSET_N_FFT = 512          # 32 ms Hann window at 16 kHz
ONSET_HOP = 160            # 10 ms
ONSET_FMIN, ONSET_FMAX = 80.0, 4000.0   # speech band used for the flux
ONSET_MIN_GAP_S = 0.1      # at most one onset per 100 ms
ONSET_SILENCE_DB = 35.0    # frames quieter than (loudest frame - 35 dB) give no onsets
ONSET_THRESHOLD = 0.5      # peak must exceed local mean + 0.5 * std of the flux (over 1 s)


def motion_beats(positions: np.ndarray, fps: float, smooth_s: float = MOTION_BEAT_SMOOTH_S) -> np.ndarray:
    """Times (s) of motion beats: local minima of the Gaussian-smoothed mean joint speed
    (Bailando's argrelextrema(np.less), except that a flat minimum of several equal samples
    counts once, at its centre). Speed sample i lies between frames i and i+1, i.e. at time
    (i + 0.5) / fps. A motion without minima (e.g. a frozen pose) has no beats."""
    speed = joint_speed(positions, fps).mean(axis=1)
    if speed.size < 3:
        return np.zeros(0)
    if smooth_s > 0:
        speed = gaussian_filter1d(speed, sigma=smooth_s * fps, mode="nearest")
    _, props = find_peaks(-speed, plateau_size=(None, None))
    centres = (props["left_edges"] + props["right_edges"]) / 2.0
    return (centres + 0.5) / fps


def onset_strength(audio16k: np.ndarray, sr: int = SAMPLE_RATE, n_fft: int = ONSET_N_FFT,
                   hop: int = ONSET_HOP, fmin: float = ONSET_FMIN, fmax: float = ONSET_FMAX):
    """Spectral flux envelope: sum over speech-band bins of the positive increase of the
    log-compressed magnitude spectrum. Returns (flux (F,), frame_db (F,), frame_times (F,))."""
    audio = np.asarray(audio16k, dtype=np.float64).ravel()
    if audio.size < n_fft:
        audio = np.pad(audio, (0, n_fft - audio.size))
    padded = np.pad(audio, (n_fft // 2, n_fft // 2))
    n = 1 + (padded.size - n_fft) // hop
    idx = np.arange(n_fft)[None, :] + hop * np.arange(n)[:, None]
    frames = padded[idx] * np.hanning(n_fft)[None, :]
    mag = np.abs(np.fft.rfft(frames, axis=1))
    freqs = np.fft.rfftfreq(n_fft, 1.0 / sr)
    band = (freqs >= fmin) & (freqs <= fmax)
    logmag = np.log1p(100.0 * mag[:, band])
    flux = np.zeros(n)
    flux[1:] = np.maximum(np.diff(logmag, axis=0), 0.0).sum(axis=1)
    energy = (frames**2).mean(axis=1)
    frame_db = 10.0 * np.log10(energy + 1e-12)
    times = np.arange(n) * hop / sr
    return flux, frame_db, times


def speech_onsets(audio16k: np.ndarray, sr: int = SAMPLE_RATE, min_gap_s: float = ONSET_MIN_GAP_S,
                  silence_db: float = ONSET_SILENCE_DB, threshold: float = ONSET_THRESHOLD) -> np.ndarray:
    """Times (s) of speech onsets from a spectral-flux detector (no librosa).

    Peaks of the flux that (a) exceed the local mean + threshold * local std over a 1 s
    window, (b) are at least min_gap_s apart and (c) fall in frames no more than silence_db
    below the loudest frame. Silence gives no onsets."""
    flux, frame_db, times = onset_strength(audio16k, sr)
    if flux.max() <= 0:
        return np.zeros(0)
    hop_s = ONSET_HOP / sr
    win = max(3, int(round(1.0 / hop_s)))
    kernel = np.ones(win) / win
    local_mean = np.convolve(flux, kernel, mode="same")
    local_sq = np.convolve(flux**2, kernel, mode="same")
    local_std = np.sqrt(np.maximum(local_sq - local_mean**2, 0.0))
    distance = max(1, int(round(min_gap_s / hop_s)))
    peaks, _ = find_peaks(flux, distance=distance)
    loud = frame_db[peaks] >= frame_db.max() - silence_db
    strong = flux[peaks] > local_mean[peaks] + threshold * local_std[peaks]
    return times[peaks[loud & strong]]


def beat_alignment(onsets: np.ndarray, beats: np.ndarray, sigma_s: float = 0.1) -> float:
    """(1/|A|) sum_a exp(-min_m (a - m)^2 / (2 sigma^2)), A = speech onsets, M = motion beats.

    sigma in seconds. No onsets: nan (undefined); onsets but no beats: 0."""
    onsets = np.asarray(onsets, dtype=np.float64).ravel()
    beats = np.asarray(beats, dtype=np.float64).ravel()
    if onsets.size == 0:
        return float("nan")
    if beats.size == 0:
        return 0.0
    d2 = np.min((onsets[:, None] - beats[None, :]) ** 2, axis=1)
    return float(np.mean(np.exp(-d2 / (2.0 * sigma_s**2))))


# ---------------------------------------------------------------------------------------------
# Diversity
# ---------------------------------------------------------------------------------------------


def diversity(features: np.ndarray, seed: int = 0, repeats: int = 10) -> float:
    """TED-style diversity: mean L1 distance between feature vectors and a random permutation
    of them (pairs with themselves excluded), averaged over `repeats` permutations."""
    features = np.asarray(features, dtype=np.float64)
    n = features.shape[0]
    if n < 2:
        return float("nan")
    rng = np.random.default_rng(seed)
    values = []
    for _ in range(repeats):
        perm = rng.permutation(n)
        keep = perm != np.arange(n)
        if not keep.any():
            continue
        values.append(np.abs(features[keep] - features[perm[keep]]).sum(axis=1).mean())
    return float(np.mean(values))


def multimodality(features_per_sample) -> float:
    """Mean L1 distance between the features of different samples (seeds) for the same speech.

    `features_per_sample`: a list of S >= 2 arrays `(N, D)`, row n of each array describing the
    same speech window. Returns the mean over all sample pairs and windows."""
    arrays = [np.asarray(f, dtype=np.float64) for f in features_per_sample]
    if len(arrays) < 2:
        return float("nan")
    values = []
    for i in range(len(arrays)):
        for j in range(i + 1, len(arrays)):
            values.append(np.abs(arrays[i] - arrays[j]).sum(axis=1).mean())
    return float(np.mean(values))


def l1_div(positions: np.ndarray) -> float:
    """EMAGE-style L1div: mean absolute distance (per coordinate) of the frames from the
    sequence's mean pose, in metres."""
    positions = _check_positions(positions)
    return float(np.abs(positions - positions.mean(axis=0, keepdims=True)).mean())
