"""`python -m core info PATH`: summarise a BVH file, a motion array (.npy), an audio file or a dataset folder."""
from pathlib import Path

import numpy as np

from .. import validation as check
from ..errors import GestureError, MotionFileError

# frames per forward-kinematics block: the summary of a long file needs no (T, J, 3) array
_FK_BLOCK = 8192


def add_arguments(parser):
    parser.add_argument("path", help="a .bvh file, a ZEGGS upper9 .npy array, an audio file or a dataset folder")
    parser.add_argument("--fps", type=check.cli_float(check.MIN_FPS, check.MAX_FPS), default=None,
                        help="frame rate for BVH files whose Frame Time is not a capture rate")
    parser.add_argument("--scale", type=check.cli_float(0.0, 1e6, minimum_inclusive=False), default=None,
                        help="metres per BVH unit, > 0 (default: guessed from the skeleton size)")
    parser.add_argument("--joints", action="store_true", help="list every joint with its offset")


def _ranges(label, values, unit=""):
    values = np.asarray(values)
    return f"  {label:<22} min {values.min():9.4f}  max {values.max():9.4f}  mean {values.mean():9.4f} {unit}"


def _height_ranges(motion):
    from ..motion.skeleton import fk

    low, high, total = np.inf, -np.inf, 0.0
    for begin in range(0, motion.num_frames, _FK_BLOCK):
        heights = fk(motion.slice(begin, begin + _FK_BLOCK))[0][..., 1]
        low, high = min(low, heights.min()), max(high, heights.max())
        total += float(heights.sum(dtype=np.float64))
    mean = total / (motion.num_frames * motion.skeleton.num_joints)
    return f"  {'height of joints (m)':<22} min {low:9.4f}  max {high:9.4f}  mean {mean:9.4f} "


def _motion_summary(motion, title, extra=(), list_joints=False):
    skeleton = motion.skeleton
    lines = [title,
             f"  joints     {skeleton.num_joints}: {', '.join(skeleton.names[:12])}"
             f"{', ...' if skeleton.num_joints > 12 else ''}",
             f"  frames     {motion.num_frames} at {motion.fps:g} fps = {motion.duration:.3f} s",
             *extra,
             _ranges("root x (m)", motion.root_positions[:, 0]),
             _ranges("root y (m)", motion.root_positions[:, 1]),
             _ranges("root z (m)", motion.root_positions[:, 2]),
             _height_ranges(motion),
             _ranges("rotation angle (deg)", np.degrees(np.linalg.norm(motion.rotations, axis=-1)))]
    if list_joints:
        for j, name in enumerate(skeleton.names):
            parent = skeleton.names[skeleton.parents[j]] if skeleton.parents[j] >= 0 else "-"
            offset = ", ".join(f"{v:.4f}" for v in skeleton.offsets[j])
            lines.append(f"    {j:3d} {name:<32} parent {parent:<24} offset ({offset}) m")
    return "\n".join(lines)


def describe(path, fps=None, scale=None, list_joints=False) -> str:
    path = Path(path)
    if not path.exists():
        raise GestureError(f"{path} does not exist")
    if path.is_dir():
        return _dataset_summary(path)
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        from ..motion.bvh import read_bvh_with_info

        motion, info = read_bvh_with_info(path, scale=scale, fps=fps)
        orders = sorted(set(o for o in info.rotation_orders if o))
        extra = [f"  units      {info.units} ({info.scale:g} m per file unit)",
                 f"  rotation   orders {', '.join(orders)}; position channels on "
                 f"{sum(1 for p in info.position_channels if p)} joint(s)"]
        extra += [f"  note       {n}" for n in info.notes]
        return _motion_summary(motion, f"BVH {path}", extra, list_joints)
    if suffix == ".npy":
        from ..motion.zeggs import load_upper9

        motion = load_upper9(path)
        return _motion_summary(motion, f"ZEGGS upper9 array {path}", ["  units      metres (global positions)"],
                               list_joints)
    if _is_audio(path):   # whatever libsndfile reads, as generate does (.opus, .aiff, ...)
        return _audio_summary(path)
    raise MotionFileError(f"{path}: unknown file type {suffix!r}; give a .bvh, .npy, audio file or a folder")


def _is_audio(path: Path) -> bool:
    import soundfile as sf

    try:
        sf.info(str(path))
    except Exception:   # soundfile raises several types for files it cannot read
        return False
    return True


def _audio_summary(path: Path) -> str:
    import soundfile as sf

    from ..speech.audio import SAMPLE_RATE, load_audio, n_frames
    from ..errors import AudioError

    try:
        header = sf.info(str(path))
    except Exception as error:
        raise AudioError(f"cannot read {path} as audio ({error})") from error
    audio = load_audio(path)
    rms = float(np.sqrt(np.mean(audio.astype(np.float64) ** 2)))
    return "\n".join([f"audio {path}",
                      f"  format     {header.format} {header.subtype}, {header.samplerate} Hz, {header.channels} channel(s)",
                      f"  duration   {len(audio) / SAMPLE_RATE:.3f} s = {n_frames(len(audio), 20)} motion frames at 20 fps",
                      f"  level      peak {np.abs(audio).max():.3f}, RMS {20 * np.log10(max(rms, 1e-10)):.1f} dBFS"])


def _dataset_summary(root: Path) -> str:
    from ..training.dataset import load_dataset

    dataset = load_dataset(root)
    return f"dataset {root}\n" + dataset.summary()


def run(args) -> int:
    print(describe(args.path, fps=args.fps, scale=args.scale, list_joints=args.joints))
    return 0
