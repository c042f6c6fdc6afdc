"""Scoring for `python -m core evaluate`: validation segments, every objective metric of a set of
motions against the references (Scorer), and the two baselines (mean pose, per-frame noise)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..speech.audio import SAMPLE_RATE, load_audio, n_frames
from ..motion.motion import Motion
from . import metrics as M
from .common import positions_of
from .fgd import MAIN_WINDOW, raw_pose_fgd

EVAL_STRIDE = 10  # frames between scored windows (0.5 s): denser than training's n/2 for stabler covariances
SIGMAS = (0.1, 0.3)  # beat-alignment tolerance in seconds (0.3 s = BEAT/EMAGE; 0.1 s stricter)


@dataclass
class Segment:
    name: str
    audio: np.ndarray      # float32 16 kHz, exactly the segment's time span
    positions: np.ndarray  # (T, J, 3) real motion
    motion: object         # the real Motion
    onsets: np.ndarray     # speech onsets (s)
    fps: float

    @property
    def duration(self) -> float:
        return len(self.positions) / self.fps


@dataclass
class Result:
    system: str
    samples: int
    metrics: dict = field(default_factory=dict)  # name -> (mean, std) over samples
    mm: float = float("nan")
    seconds_per_second: float = float("nan")     # generation time per second of speech
    note: str = ""
    group: str = ""
    param: float | None = None


def clip_audio(clip, fps: float) -> np.ndarray:
    audio = load_audio(clip.audio_path)
    start = int(getattr(clip, "start_frame", 0) or 0) / fps  # where the clip starts in its audio file
    audio = audio[int(round(start * SAMPLE_RATE)):]
    frames = clip.motion.num_frames
    needed = int(round(frames / fps * SAMPLE_RATE))
    audio = audio[:needed]
    if n_frames(len(audio), fps) != frames:
        if len(audio) < needed:
            audio = np.pad(audio, (0, needed - len(audio)))
    return audio.astype(np.float32)


def build_segments(clips, seconds: float | None) -> list[Segment]:
    segments = []
    for clip in clips:
        fps = float(clip.motion.fps)
        motion = clip.motion
        if seconds:
            motion = motion.slice(0, min(motion.num_frames, int(round(seconds * fps))))
        audio = clip_audio(clip, fps)[: int(round(motion.num_frames / fps * SAMPLE_RATE))]
        segments.append(Segment(clip.name, audio, positions_of(motion), motion, M.speech_onsets(audio), fps))
    return segments


def crop(segments: list[Segment], seconds: float) -> list[Segment]:
    out = []
    for s in segments:
        frames = min(len(s.positions), int(round(seconds * s.fps)))
        out.append(Segment(s.name, s.audio[: int(round(frames / s.fps * SAMPLE_RATE))], s.positions[:frames],
                           s.motion.slice(0, frames), s.onsets[s.onsets < frames / s.fps], s.fps))
    return out


class Scorer:
    """Scores sets of motions (one positions array per segment) against the references."""

    def __init__(self, extractors, train_positions, segments: list[Segment]):
        self.extractors = extractors
        self.train_positions = train_positions
        self.ref_features = {w: e.features(train_positions, EVAL_STRIDE) for w, e in extractors.items()}
        self.ref_stats = {w: M.gaussian_stats(f) for w, f in self.ref_features.items()}
        self.facing = next(iter(extractors.values())).config.facing_joints
        self.set_segments(segments)

    def set_segments(self, segments):
        self.segments = segments
        main = self._main()
        val_feats = self.extractors[main].features([seg.positions for seg in segments], EVAL_STRIDE)
        self.val_stats = M.gaussian_stats(val_feats) if len(val_feats) >= 2 else None
        real = [s.positions for s in segments]
        self.real_hist = M.speed_histogram(real, segments[0].fps)
        fps = segments[0].fps
        self.real_jerk = _weighted([M.jerk(p, fps) for p in real], real)
        self.real_acc = _weighted([M.acceleration(p, fps) for p in real], real)

    def main_features(self, positions_list):
        return self.extractors[self._main()].features(positions_list, EVAL_STRIDE)

    def _main(self):
        return MAIN_WINDOW if MAIN_WINDOW in self.extractors else sorted(self.extractors)[0]

    def score_one(self, positions_list, onsets_list=None, seed: int = 0) -> dict:
        fps = self.segments[0].fps
        onsets_list = onsets_list or [s.onsets for s in self.segments]
        out = {}
        for w, e in self.extractors.items():
            feats = e.features(positions_list, EVAL_STRIDE)
            if len(feats) < 2:
                out[f"fgd{w}"] = float("nan")
                continue
            out[f"fgd{w}"] = M.frechet_distance_from_stats(*M.gaussian_stats(feats), *self.ref_stats[w])
            if w == self._main():
                out["div"] = M.diversity(feats, seed=seed)
                if self.val_stats is not None:
                    out["fgd_val"] = M.frechet_distance_from_stats(*M.gaussian_stats(feats), *self.val_stats)
        out["fgd_raw"] = raw_pose_fgd(self.train_positions, positions_list, self.facing)
        for sigma in SIGMAS:
            total, count = 0.0, 0
            for onsets, p in zip(onsets_list, positions_list):
                if len(onsets):
                    total += M.beat_alignment(onsets, M.motion_beats(p, fps), sigma_s=sigma) * len(onsets)
                    count += len(onsets)
            out[f"ba{sigma}"] = total / count if count else float("nan")
        out["beats_per_s"] = sum(len(M.motion_beats(p, fps)) for p in positions_list) / sum(
            len(p) / fps for p in positions_list)
        out["jerk"] = _weighted([M.jerk(p, fps) for p in positions_list], positions_list) / self.real_jerk
        out["acc"] = _weighted([M.acceleration(p, fps) for p in positions_list], positions_list) / self.real_acc
        out["hellinger"] = M.hellinger_distance(M.speed_histogram(positions_list, fps), self.real_hist)
        out["l1div"] = _weighted([M.l1_div(p) for p in positions_list], positions_list)
        return out

    def score(self, system: str, samples: list[list[np.ndarray]], onsets: list | None = None,
              seconds_per_second=float("nan"), note="", group="", param=None, multimodal=True) -> Result:
        per = [self.score_one(s, None if onsets is None else onsets[k], seed=k) for k, s in enumerate(samples)]
        metrics = {key: (float(np.nanmean([p[key] for p in per])),
                         float(np.nanstd([p[key] for p in per])) if len(per) > 1 else float("nan"))
                   for key in per[0]}
        mm = float("nan")
        if multimodal and len(samples) > 1:
            mm = M.multimodality([self.main_features(s) for s in samples])
        return Result(system, len(samples), metrics, mm, seconds_per_second, note, group, param)


def _weighted(values, positions_list) -> float:
    weights = np.array([len(p) for p in positions_list], dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(values)
    return float((values[ok] * weights[ok]).sum() / weights[ok].sum()) if ok.any() else float("nan")


# ------------------------------------------------------------------------------------ baselines


def mean_pose_motion(train_clips, template, frames: int):
    rots = np.concatenate([c.motion.rotations for c in train_clips]).mean(axis=0)
    root = np.concatenate([c.motion.root_positions for c in train_clips]).mean(axis=0)
    root[[0, 2]] = 0.0
    return Motion(template.skeleton, np.repeat(rots[None], frames, 0), np.repeat(root[None], frames, 0),
                  template.fps)


def noise_motion(train_clips, template, frames: int, rng):
    rots = np.concatenate([c.motion.rotations for c in train_clips])
    roots = np.concatenate([c.motion.root_positions for c in train_clips])
    mean, std = rots.mean(axis=0), rots.std(axis=0)
    r = mean[None] + std[None] * rng.normal(size=(frames,) + mean.shape)
    root = np.repeat(roots.mean(axis=0)[None], frames, 0)
    root[:, [0, 2]] = 0.0
    root[:, 1] += roots[:, 1].std() * rng.normal(size=frames)
    return Motion(template.skeleton, r, root, template.fps)


def shifted_onsets(segment: Segment, fraction: float) -> np.ndarray:
    """The segment's own speech onsets moved circularly in time by fraction * duration."""
    d = segment.duration
    return np.sort((segment.onsets + fraction * d) % d)
