"""A classifier two-sample test: can a classifier tell generated motion from motion capture?

Motion is cut into WINDOW_S windows at FPS (the generators' rate; capture is resampled to it, so
no rate difference can give anything away). Each window gets plain features of the joints every
real take has (the generators' 9; whole-body output gives the same joints): the pose and the
speed, acceleration and jerk of each joint in the hips' frame, the hips' own motion, and the
spectrum of each wrist's speed. A logistic regression and gradient-boosted trees are trained to
separate the two sets, cross-validated over GROUP_S groups of each recording (windows of one group,
and of all takes on the same speech, never fall on both sides of a split); the AUC of their
out-of-fold scores is the test (0.5: indistinguishable). Single features' AUCs say what gives the
motion away. scikit-learn is imported only here."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..motion import rotations as rot
from ..motion.skeleton import fk

FPS = 20.0
WINDOW_S = 2.0
GROUP_S = 20.0
FOLDS = 5
JOINTS = ("Spine2", "Spine3", "RightArm", "RightForeArm", "RightHand", "LeftArm", "LeftForeArm", "LeftHand")
WRISTS = ("RightHand", "LeftHand")
BANDS = ((0.5, 1.5), (1.5, 3.0), (3.0, 6.0), (6.0, 10.0))   # Hz, shares of the wrist-speed spectrum
MODELS = ("trees", "logistic")


def feature_names() -> list:
    names = []
    for joint in JOINTS:
        names += [f"{joint} {axis} mean" for axis in "xyz"] + [f"{joint} {axis} spread" for axis in "xyz"]
        names += [f"{joint} speed mean", f"{joint} speed spread", f"{joint} speed p90",
                  f"{joint} acceleration mean", f"{joint} acceleration p90",
                  f"{joint} jerk mean", f"{joint} jerk p90"]
    names += ["Hips height mean", "Hips height spread", "Hips horizontal speed mean", "Hips horizontal speed p90",
              "Hips turn speed mean", "Hips turn speed p90"]
    for wrist in WRISTS:
        names += [f"{wrist} speed {low:g}-{high:g} Hz share" for low, high in BANDS]
    return names


@dataclass
class Tracks:
    """What the features are made of, per frame at FPS."""
    joints: np.ndarray    # (T, len(JOINTS), 3) m, in the hips' frame
    hips: np.ndarray      # (T, 3) m, world
    turn: np.ndarray      # (T,) rad/s of the hips' rotation (frame t: from t-1)


def tracks_of(motion) -> Tracks:
    """A Motion with the JOINTS (any skeleton with ZEGGS names), resampled to FPS."""
    if abs(motion.fps - FPS) > 1e-9:
        motion = motion.resample(FPS)
    positions, rotations = fk(motion)
    names = motion.skeleton.names
    hips, q = positions[:, 0], rotations[:, 0]
    inverse = rot.quat_inv(q)
    joints = np.stack([rot.quat_apply(inverse, positions[:, names.index(j)] - hips) for j in JOINTS], axis=1)
    turn = np.zeros(len(q))
    if len(q) > 1:
        turn[1:] = rot.angle_between_quats(q[1:], q[:-1]) * FPS
        turn[0] = turn[1]
    return Tracks(joints, hips, turn)


def _magnitudes(x, order):
    """|d^order x / dt^order| (T - order, J) of positions (T, J, 3) at FPS."""
    return np.linalg.norm(np.diff(x, n=order, axis=0), axis=-1) * FPS ** order


def band_shares(speed: np.ndarray) -> np.ndarray:
    """Shares of a speed series' spectral power (mean removed, Hann window) in each of BANDS."""
    centred = speed - speed.mean()
    power = np.abs(np.fft.rfft(centred * np.hanning(len(centred)))) ** 2
    freqs = np.fft.rfftfreq(len(centred), 1.0 / FPS)
    total = power[freqs >= BANDS[0][0]].sum()
    shares = []
    for k, (low, high) in enumerate(BANDS):
        below = freqs <= high if k == len(BANDS) - 1 else freqs < high   # the last band keeps Nyquist
        shares.append(power[(freqs >= low) & below].sum())
    return np.array(shares) / max(total, 1e-18)


def window_features(tracks: Tracks, start: int, length: int) -> np.ndarray:
    """The feature vector (feature_names()) of frames [start, start + length)."""
    x = tracks.joints[start:start + length]
    out = []
    speed, acceleration, jerk = (_magnitudes(x, n) for n in (1, 2, 3))
    for j in range(len(JOINTS)):
        out += list(x[:, j].mean(axis=0)) + list(x[:, j].std(axis=0))
        out += [speed[:, j].mean(), speed[:, j].std(), np.percentile(speed[:, j], 90),
                acceleration[:, j].mean(), np.percentile(acceleration[:, j], 90),
                jerk[:, j].mean(), np.percentile(jerk[:, j], 90)]
    hips = tracks.hips[start:start + length]
    horizontal = np.linalg.norm(np.diff(hips[:, [0, 2]], axis=0), axis=-1) * FPS
    turn = tracks.turn[start + 1:start + length]
    out += [hips[:, 1].mean(), hips[:, 1].std(), horizontal.mean(), np.percentile(horizontal, 90),
            turn.mean(), np.percentile(turn, 90)]
    for w in (JOINTS.index(name) for name in WRISTS):
        out += list(band_shares(speed[:, w]))
    return np.asarray(out, dtype=np.float64)


def windows_of(motion, group: str) -> tuple:
    """(features (N, F), group labels (N,)): the whole WINDOW_S windows of a motion, back to
    back; a window's group is `group` and the GROUP_S block it starts in."""
    tracks = tracks_of(motion)
    length = int(round(WINDOW_S * FPS))
    starts = range(0, len(tracks.joints) - length + 1, length)
    features = [window_features(tracks, s, length) for s in starts]
    groups = [f"{group}#{int(s / FPS // GROUP_S)}" for s in starts]
    return (np.array(features).reshape(-1, len(feature_names())), np.array(groups, dtype=object))


@dataclass
class WindowSet:
    """Windows of one side of a test: features (N, F) and their CV groups (N,)."""
    features: np.ndarray
    groups: np.ndarray

    @classmethod
    def of(cls, pieces) -> "WindowSet":
        """From windows_of() results."""
        pieces = list(pieces)
        return cls(np.concatenate([p[0] for p in pieces]), np.concatenate([p[1] for p in pieces]))

    def __len__(self):
        return len(self.features)


def _model(name: str, seed: int = 0):
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    if name == "trees":
        return HistGradientBoostingClassifier(max_iter=150, learning_rate=0.1, max_leaf_nodes=15,
                                              min_samples_leaf=10, random_state=seed)
    if name == "logistic":
        return make_pipeline(StandardScaler(), LogisticRegression(C=1.0, max_iter=5000))
    raise ValueError(f"unknown classifier {name!r} (use one of {', '.join(MODELS)})")


def _design(a: WindowSet, b: WindowSet):
    x = np.concatenate([a.features, b.features])
    y = np.concatenate([np.zeros(len(a), int), np.ones(len(b), int)])
    # the two sides never share a group, even where their names agree
    groups = np.concatenate([["a:" + g for g in a.groups], ["b:" + g for g in b.groups]])
    return x, y, groups


def classifier_auc(a: WindowSet, b: WindowSet, model: str, folds: int = FOLDS, seed: int = 0,
                   threads: int = 1) -> float:
    """AUC of the out-of-fold scores of `model` separating a from b, grouped cross-validation
    (StratifiedGroupKFold: every group's windows in one fold). threads: OpenMP/BLAS threads of
    the fits (the trees' threads wait for each other on a shared CPU: one is the fast choice)."""
    from sklearn.metrics import roc_auc_score
    from sklearn.model_selection import StratifiedGroupKFold
    from threadpoolctl import threadpool_limits

    x, y, groups = _design(a, b)
    folds = min(folds, len(set(a.groups)), len(set(b.groups)))
    if folds < 2:
        raise ValueError("each side needs windows of at least two groups for a grouped cross-validation")
    scores = np.zeros(len(y))
    with threadpool_limits(limits=int(threads)):
        for train, test in StratifiedGroupKFold(folds, shuffle=True, random_state=seed).split(x, y, groups):
            fitted = _model(model, seed).fit(x[train], y[train])
            scores[test] = fitted.predict_proba(x[test])[:, 1]
    return float(roc_auc_score(y, scores))


def feature_aucs(a: WindowSet, b: WindowSet) -> np.ndarray:
    """(F,) each feature's own AUC, direction-free (max(AUC, 1 - AUC)): how well it alone separates."""
    from scipy.stats import rankdata

    x, y, _ = _design(a, b)
    ranks = rankdata(x, axis=0)
    positives = y == 1
    count_a, count_b = int((~positives).sum()), int(positives.sum())
    auc = (ranks[positives].sum(axis=0) - count_b * (count_b + 1) / 2) / (count_a * count_b)
    return np.maximum(auc, 1.0 - auc)
