"""Paired speech + motion datasets, the train/validation split and training windows.

Layouts `load_dataset(root)` understands:
- the shared development data (a folder with `zeggs_upper9/` and/or `zeggs/`, see DATA.md);
- a folder of BVH + audio pairs with the same file stem anywhere below it, which covers
  ZEGGS (`*.bvh` + `*.wav`), Trinity/GENEA-2020 (`Motion/*.bvh` + `Audio/*.wav`) and BEAT
  (`<speaker>/*.bvh` + `*.wav`). The BVH must contain the nine ZEGGS-named joints (Hips, Spine2,
  Spine3, Right/Left Arm, ForeArm, Hand; a `prefix:` namespace is ignored).

Split (documented in docs/DATA.md): `group` = take name without "_mirror", so a take and its
mirror always share a side. Default "tail": the last `val_fraction` of every group's timeline is
validation and the rest training (every take, style and recording contributes to both, the two
parts never overlap in time; mirrored takes share their original's timeline). "take": whole
groups listed in `val_groups` are validation.
"""
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import DatasetError, GestureError
from ..speech.features import FeatureConfig, compute_features, features_for_file
from ..motion.motion import Motion
from ..models.representation import PoseEncoding
from ..motion.zeggs import (
    UPPER9_NAMES,
    is_zeggs_skeleton,
    load_upper9,
    read_zeggs_bvh,
    zeggs_bvh_to_upper9,
    zeggs_upper9_skeleton,
)

AUDIO_SUFFIXES = (".wav", ".flac", ".ogg", ".mp3")
DEFAULT_VAL_GROUPS = ("067_Speech_2",)


@dataclass
class Clip:
    name: str
    motion: Motion             # on the model skeleton, at the dataset fps
    features: np.ndarray       # (T * k, D) float32
    audio_path: str
    group: str
    start_frame: int = 0       # where this clip starts in its audio file, in motion frames
    mirrored: bool = False

    @property
    def num_frames(self) -> int:
        return self.motion.num_frames

    def load_audio(self) -> np.ndarray:
        """This clip's speech: 16 kHz float32 from start_frame on, exactly num_frames long
        (n_frames(len(result), fps) == num_frames; zero-padded if the file ends early)."""
        from ..speech.audio import SAMPLE_RATE, load_audio

        fps = self.motion.fps
        audio = load_audio(self.audio_path)
        start = int(round(self.start_frame / fps * SAMPLE_RATE))
        length = int(round(self.num_frames / fps * SAMPLE_RATE))
        piece = audio[start:start + length]
        return np.pad(piece, (0, length - len(piece))) if len(piece) < length else piece


@dataclass
class Dataset:
    train: list
    val: list
    skeleton: object
    fps: float
    features: FeatureConfig
    split: str
    notes: list = field(default_factory=list)

    def fit_encoding(self, root: str = "velocity") -> PoseEncoding:
        """Pose statistics from the training clips only; root: "offset" or "velocity" (PoseEncoding)."""
        return PoseEncoding(self.skeleton, self.fps, root=root).fit([c.motion for c in self.train])

    def summary(self) -> str:
        lines = [f"{len(self.train)} train / {len(self.val)} val clips at {self.fps:g} fps, split {self.split!r}"]
        for side, clips in (("train", self.train), ("val", self.val)):
            seconds = sum(c.num_frames for c in clips) / self.fps
            lines.append(f"  {side}: {seconds / 60:.2f} min")
            for c in clips:
                lines.append(f"    {c.name:<40} group {c.group:<16} {c.num_frames:>6} frames"
                             f"{' (mirror)' if c.mirrored else ''}")
        return "\n".join(lines + self.notes)


def group_name(take: str) -> str:
    """Take name -> split group: ZEGGS '001_Neutral_0_mirror_x_1_0' and its original -> '001_Neutral_0'."""
    name = take.replace("_mirror", "")
    if name.endswith("_x_1_0"):
        name = name[: -len("_x_1_0")]
    return name


def _as_dataset_error(error: GestureError, what) -> DatasetError:
    """Any user-causable error while loading becomes a DatasetError that names the file."""
    if isinstance(error, DatasetError):
        return error
    message = str(error)
    return DatasetError(message if str(what) in message else f"{what}: {message}")


def _pair(name, motion: Motion, audio_path, fps, config, group, mirrored=False, cache=None):
    try:
        features = features_for_file(audio_path, fps, config, cache=cache)
    except GestureError as error:
        raise _as_dataset_error(error, audio_path) from error
    frames = len(features) // config.subframes
    motion = motion.resample(fps)
    # The audio defines the length (n_frames); motion and audio of a pair agree to within a
    # frame after resampling, anything more means a wrong pairing.
    if abs(motion.num_frames - frames) > 1:
        raise DatasetError(f"{name}: motion is {motion.num_frames / fps:.2f} s but its audio {audio_path} is "
                           f"{frames / fps:.2f} s; motion and speech of a pair must have the same length")
    motion = motion.with_length(frames)
    return Clip(name, motion, features, str(audio_path), group, 0, mirrored)


def _find_audio(folder: Path, stem: str):
    for suffix in AUDIO_SUFFIXES:
        candidate = folder / f"{stem}{suffix}"
        if candidate.is_file():
            return candidate
    return None


def _shared_clips(root: Path, fps, config, cache):
    clips = []
    upper = root / "zeggs_upper9"
    if upper.is_dir():
        arrays = sorted(upper.glob("*.npy"))
        if not arrays:
            raise DatasetError(f"{upper} has no .npy files")
        for path in arrays:
            audio = _find_audio(upper, path.stem)
            if audio is None:
                raise DatasetError(f"{path}: no audio file {path.stem}.wav beside it; every take needs its speech")
            try:
                motion = load_upper9(path)
            except GestureError as error:
                raise _as_dataset_error(error, path) from error
            clips.append(_pair(path.stem, motion, audio, fps, config, group_name(path.stem),
                               mirrored="_mirror" in path.stem, cache=cache))
    zeggs = root / "zeggs"
    if zeggs.is_dir():
        for path in sorted(zeggs.glob("*.bvh")):
            audio = _find_audio(zeggs, path.stem)
            if audio is None:
                raise DatasetError(f"{path}: no audio file {path.stem}.wav beside it; every take needs its speech")
            try:
                motion = zeggs_bvh_to_upper9(read_zeggs_bvh(path))
            except GestureError as error:
                raise _as_dataset_error(error, path) from error
            clip = _pair(path.stem, motion, audio, fps, config, group_name(path.stem), cache=cache)
            clips.append(clip)
            # mirror augmentation (the dataset ships no mirror of this take): reflect and swap
            # sides, keep the model skeleton's bone lengths (models see rotations + root only)
            clips.append(Clip(path.stem + "_mirror_aug", clip.motion.mirrored(keep_skeleton=True),
                              clip.features, clip.audio_path, clip.group, 0, True))
    return clips


def _strip_namespace(name: str) -> str:
    return name.rsplit(":", 1)[-1]


def _user_clips(root: Path, fps, config, cache):
    bvhs = sorted(p for p in root.rglob("*.bvh") if p.is_file())
    if not bvhs:
        raise DatasetError(f"{root}: no BVH files found. A dataset folder holds BVH + WAV pairs with the same "
                           "name (ZEGGS, Trinity/GENEA-2020 Motion/ + Audio/, BEAT), or zeggs_upper9/ .npy + WAV.")
    audio_by_stem = {}
    for path in sorted(root.rglob("*")):
        if path.suffix.lower() in AUDIO_SUFFIXES and path.is_file():
            if path.stem in audio_by_stem:
                raise DatasetError(f"two audio files are named {path.stem}: {audio_by_stem[path.stem]} and {path}; "
                                   "the pairing by name is ambiguous")
            audio_by_stem[path.stem] = path
    missing = [str(p) for p in bvhs if p.stem not in audio_by_stem]
    if missing:
        raise DatasetError(f"{len(missing)} BVH file(s) have no audio file of the same name, e.g. {missing[0]}. "
                           "Add the speech (WAV/FLAC/OGG/MP3) or move the BVH out of the dataset folder.")
    clips = []
    for path in bvhs:
        try:
            motion = nine_joint_motion(path)
        except GestureError as error:
            raise _as_dataset_error(error, path) from error
        clips.append(_pair(path.stem, motion, audio_by_stem[path.stem], fps, config, group_name(path.stem),
                           mirrored="_mirror" in path.stem, cache=cache))
    return clips


def nine_joint_motion(path, fps: float | None = None) -> Motion:
    """A motion file -> Motion on the nine ZEGGS joints (at `fps` if given), as the datasets use it:
    a ZEGGS upper9 .npy array, or a BVH containing the nine ZEGGS-named joints (namespaces ignored;
    ZEGGS BVHs with re-expressed arm frames are corrected). For style references and user data;
    other skeletons need core.rig.retarget. Raises MotionFileError naming the file."""
    from ..motion.bvh import read_bvh
    from ..errors import MotionFileError

    path = Path(path)
    if path.suffix.lower() == ".npy":
        motion = load_upper9(path)
    else:
        if is_zeggs_skeleton(read_bvh_names(path)):
            motion = zeggs_bvh_to_upper9(read_zeggs_bvh(path))  # ZEGGS layout
        else:
            motion = read_bvh(path)
            motion.skeleton.names = [_strip_namespace(n) for n in motion.skeleton.names]
            absent = [n for n in UPPER9_NAMES if n not in motion.skeleton.names]
            if absent:
                raise MotionFileError(f"{path}: the skeleton lacks the joints {', '.join(absent)} that the model "
                                      "needs (ZEGGS names: " + ", ".join(UPPER9_NAMES) + "); use a retargeted "
                                      "reference for other skeletons")
            motion = motion.subset(UPPER9_NAMES)
    return motion if fps is None else motion.resample(fps)


def read_bvh_names(path) -> list:
    """Joint names from a BVH header without reading the motion."""
    names = []
    with open(path, encoding="utf-8", errors="replace") as handle:
        for line in handle:
            words = line.split()
            if words and words[0] in ("ROOT", "JOINT") and len(words) > 1:
                names.append(" ".join(words[1:]))
            if words and words[0] == "MOTION":
                break
    return names


def _split_tail(clips, fraction):
    """Cut every group at the same time: members of a group share one timeline."""
    train, val = [], []
    longest = {}
    for c in clips:
        longest[c.group] = max(longest.get(c.group, 0), c.num_frames)
    for c in clips:
        cut = int(round(longest[c.group] * (1.0 - fraction)))
        k = c.features.shape[0] // c.num_frames if c.num_frames else 1
        if cut > 0:
            train.append(_segment(c, 0, min(cut, c.num_frames), k, "train"))
        if cut < c.num_frames:
            val.append(_segment(c, cut, c.num_frames, k, "val"))
    return train, val


def _segment(clip: Clip, start, stop, k, part):
    if start == 0 and stop == clip.num_frames:
        return clip
    return Clip(f"{clip.name}[{part}]", clip.motion.slice(start, stop), clip.features[start * k:stop * k],
                clip.audio_path, clip.group, clip.start_frame + start, clip.mirrored)


def load_dataset(root, fps: float = 20.0, features: FeatureConfig | None = None, split: str = "tail",
                 val_fraction: float = 0.2, val_groups=DEFAULT_VAL_GROUPS, cache=None,
                 exclude_groups=()) -> Dataset:
    """Load all paired data below `root` on the 9-joint model skeleton, resampled to `fps`, but
    the takes (groups, mirrors included) in `exclude_groups`."""
    features = features or FeatureConfig()
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"dataset folder not found: {root}")
    if (root / "zeggs_upper9").is_dir() or (root / "zeggs").is_dir():
        clips = _shared_clips(root, fps, features, cache)
        skeleton = zeggs_upper9_skeleton()
    else:
        clips = _user_clips(root, fps, features, cache)
        # one skeleton per dataset: the mean local offsets of its first clip
        skeleton = clips[0].motion.skeleton
        clips = [Clip(c.name, Motion(skeleton, c.motion.rotations, c.motion.root_positions, c.motion.fps,
                                     c.motion.translations), c.features, c.audio_path, c.group,
                      c.start_frame, c.mirrored) for c in clips]
    if not clips:
        raise DatasetError(f"{root}: no paired speech and motion found")
    unknown = set(exclude_groups) - {c.group for c in clips}
    if unknown:
        raise DatasetError(f"no take named {', '.join(sorted(unknown))} to leave out; takes here: "
                           f"{', '.join(sorted({c.group for c in clips}))}")
    clips = [c for c in clips if c.group not in set(exclude_groups)]
    if not clips:
        raise DatasetError(f"{root}: leaving out {', '.join(exclude_groups)} leaves no takes")
    for c in clips:
        if c.motion.skeleton.names != skeleton.names:
            raise DatasetError(f"{c.name}: not on the model skeleton")
    if split == "tail":
        if not 0.0 < val_fraction < 1.0:
            raise DatasetError("val_fraction must be between 0 and 1")
        train, val = _split_tail(clips, val_fraction)
        description = f"tail {val_fraction:g}"
    elif split == "take":
        val_groups = set(val_groups)
        train = [c for c in clips if c.group not in val_groups]
        val = [c for c in clips if c.group in val_groups]
        if not train or not val:
            raise DatasetError(f"split 'take' with validation groups {sorted(val_groups)} leaves an empty side; "
                               f"groups here: {sorted({c.group for c in clips})}")
        description = "take " + ",".join(sorted(val_groups))
    else:
        raise DatasetError(f"unknown split {split!r}: use 'tail' or 'take'")
    return Dataset(train, val, skeleton, float(fps), features, description)


def augmented_clips(clips, config: FeatureConfig, copies: int, stretch: float = 0.1, seed: int = 0,
                    log=None) -> list:
    """`copies` transformed versions of every clip for training: the speech through
    core.speech.augment.random_augmentation (pitch, formants, EQ, reverb, noise, gain) and speech and motion
    time-stretched together by a factor in [1 - stretch, 1 + stretch]; features recomputed."""
    from ..speech.audio import SAMPLE_RATE
    from ..speech.augment import random_augmentation, time_stretch

    rng = np.random.default_rng(seed)
    out = []
    for clip in clips:
        audio = clip.load_audio()
        fps = clip.motion.fps
        for copy in range(copies):
            factor = float(rng.uniform(1 - stretch, 1 + stretch)) if stretch > 0 else 1.0
            speech, what = random_augmentation(audio, rng)
            motion = clip.motion
            if factor != 1.0:
                speech = time_stretch(speech, factor)
                motion = Motion(motion.skeleton, motion.rotations, motion.root_positions, fps / factor,
                                motion.translations).resample(fps)
            out.append(_with_speech(clip, f"{clip.name}[aug{copy}]", speech, motion, config))
            if log:
                log(f"  {out[-1].name}: x{factor:.3f} time, {what}, {len(speech) / SAMPLE_RATE:.1f} s")
    return out


def _with_speech(clip: Clip, name, speech, motion: Motion, config: FeatureConfig) -> Clip:
    """A transformed copy of `clip`: the features of `speech`, and `motion` cut or held to them."""
    try:
        features = compute_features(speech, motion.fps, config)
    except GestureError as error:
        raise _as_dataset_error(error, clip.audio_path) from error
    return Clip(name, motion.with_length(len(features) // config.subframes), features, clip.audio_path,
                clip.group, clip.start_frame, clip.mirrored)


def pause_shortened_clips(clips, config: FeatureConfig, keep: float = 0.2, blend: float = 0.33,
                          log=None) -> list:
    """Every clip again with its pauses (core.speech.vad.pauses) cut to at most `keep` seconds,
    speech and motion together; features recomputed. The actor pauses between phrases far more than read or fluent speech
    does, so without these a model meets long unbroken speech only on new voices. Each cut lies
    inside a pause, where the body is near still, at the pair of frames whose poses are closest,
    and the motion is joined by spreading the remaining jump over `blend` seconds each side."""
    from ..speech.audio import SAMPLE_RATE
    from ..speech.vad import pauses

    if not config.vad:
        raise DatasetError("shortening the pauses needs the voice activity feature (--vad)")
    out = []
    for clip in clips:
        fps = clip.motion.fps
        k = clip.features.shape[0] // clip.num_frames
        speech = (clip.features[:clip.num_frames * k, config.base_dim] > 0.5).reshape(-1, k).any(axis=1)
        keep_frames = max(1, int(round(keep * fps)))
        kept = np.ones(clip.num_frames, bool)
        cuts = 0
        for first, stop in pauses(speech, fps):
            if stop - first <= keep_frames:
                continue
            a, b = _closest_cut(clip.motion, first, stop, keep_frames)
            kept[a:b] = False
            cuts += 1
        if cuts == 0:
            continue
        audio = clip.load_audio()
        bounds = np.round(np.arange(clip.num_frames + 1) / fps * SAMPLE_RATE).astype(int)
        samples = np.repeat(kept, np.diff(bounds))
        motion = _joined(clip.motion, kept, max(1, int(round(blend * fps))))
        out.append(_with_speech(clip, f"{clip.name}[short pauses]", audio[samples[:len(audio)]], motion, config))
        if log:
            log(f"  {out[-1].name}: {cuts} pauses cut, {clip.motion.duration:.1f} -> {motion.duration:.1f} s")
    return out


def _closest_cut(motion: Motion, first, stop, keep_frames):
    """(a, b): drop frames a..b-1 of the pause first..stop-1, keeping keep_frames of it in all,
    where the poses either side of the cut are closest."""
    best, choice = np.inf, (first + keep_frames // 2, stop - (keep_frames - keep_frames // 2))
    for before in range(keep_frames + 1):
        a, b = first + before, stop - (keep_frames - before)
        if b - a < 1 or a < 1 or b >= motion.num_frames:
            continue
        # a decimetre of root travel weighs as much as a radian of the joints' rotations
        jump = np.abs(motion.rotations[b] - motion.rotations[a - 1]).sum() \
            + 10.0 * np.abs(motion.root_positions[b] - motion.root_positions[a - 1]).sum()
        if jump < best:
            best, choice = jump, (a, b)
    return choice


def _joined(motion: Motion, kept, blend):
    """The kept frames of `motion`, each seam's jump spread over `blend` frames each side of it:
    frame i moves by a share of the jump that falls smoothly from half at the seam to none."""
    from scipy.spatial.transform import Rotation
    from ..motion import rotations as rot

    index = np.nonzero(kept)[0]
    seams = np.nonzero(np.diff(index) > 1)[0] + 1
    rotations = motion.rotations[index].copy()
    roots = motion.root_positions[index].copy()
    bounds = np.concatenate([[0], seams, [len(index)]])
    for n, seam in enumerate(seams):
        width = max(1, min(blend, (seam - bounds[n]) // 2, (bounds[n + 2] - seam) // 2))
        rows = np.arange(seam - width, seam + width)
        t = rows - seam + 0.5
        x = np.clip(np.abs(t) / width, 0.0, 1.0)
        share = -0.5 * np.sign(t) * (1.0 - x * x * (3.0 - 2.0 * x))
        jump = (Rotation.from_rotvec(rotations[seam]) * Rotation.from_rotvec(rotations[seam - 1]).inv()).as_rotvec()
        moved = Rotation.from_rotvec((share[:, None, None] * jump).reshape(-1, 3)) \
            * Rotation.from_rotvec(rotations[rows].reshape(-1, 3))
        rotations[rows] = moved.as_rotvec().reshape(len(rows), -1, 3)
        roots[rows] += share[:, None] * (roots[seam] - roots[seam - 1])
    translations = None if motion.translations is None else motion.translations[index]
    return Motion(motion.skeleton, rot.expmap_continuity(rotations, axis=0), roots, motion.fps, translations)


def windows(clips, length: int, stride: int, encoding: PoseEncoding) -> dict:
    """Training windows: pose (N, L, C) normalised, speech (N, L * k, D), and where each came from
    (clip index, start frame). Clips shorter than `length` give no window."""
    if length < 1 or stride < 1:
        raise DatasetError("window length and stride must be positive")
    poses, speech, origin = [], [], []
    for index, clip in enumerate(clips):
        encoded = encoding.encode(clip.motion)
        frames = encoded.shape[0]
        k = clip.features.shape[0] // frames
        if clip.features.shape[0] != frames * k:
            raise DatasetError(f"{clip.name}: {clip.features.shape[0]} feature rows for {frames} motion frames")
        for start in range(0, frames - length + 1, stride):
            poses.append(encoded[start:start + length])
            speech.append(clip.features[start * k:(start + length) * k])
            origin.append((index, start))
    if not poses:
        longest = max((c.num_frames for c in clips), default=0)
        raise DatasetError(f"no training window of {length} frames fits: the longest clip has {longest} frames")
    return {"pose": np.stack(poses).astype(np.float32), "speech": np.stack(speech).astype(np.float32),
            "clip": np.array([o[0] for o in origin]), "start": np.array([o[1] for o in origin])}
