"""BVH read/write. Inside core lengths are metres; files keep their own units (scale converts).

Conventions (as Blender's bundled importer reads them):
- rotation channels in the order listed, local R = R(first) @ R(second) @ R(third), degrees;
- position channels *replace* the joint's OFFSET on their axes (ZEGGS's root OFFSET is not added);
- joints without position channels use their OFFSET.
"""
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import rotations as rot
from ..errors import MotionFileError
from .motion import Motion
from .skeleton import Skeleton, fk_arrays

# Frame Times at or above this are not capture rates (hand-keyed poses, trajectories with 1.0).
MAX_FRAME_TIME = 0.25
WRITE_BLOCK_FRAMES = 8192   # frames converted and written at a time
_UNIT_SCALES = (("m", 1.0), ("cm", 0.01), ("mm", 0.001))
# span (hand to foot along the bones) of a human skeleton in metres for the unit guess;
# outside it for m, cm and mm -> unknown units, normalised to a standing height of 1.7 m
_PLAUSIBLE_SPAN_M = (0.8, 4.0)
NOMINAL_HEIGHT_M = 1.7


@dataclass
class BVHInfo:
    path: str
    frame_time: float
    fps: float
    scale: float                   # metres per file unit used
    units: str                     # "m", "cm", "mm", "given" or "normalised"
    rotation_orders: list          # per joint, e.g. "ZYX" (empty string: no rotation channels)
    position_channels: list        # per joint, e.g. "XYZ" ("" if none)
    raw_span: float = 0.0          # skeleton span in file units (see skeleton_span)
    notes: list = field(default_factory=list)


class _Tokens:
    def __init__(self, text, path):
        self.words = text.split()
        self.i = 0
        self.path = path

    def next(self, what="a token"):
        if self.i >= len(self.words):
            raise MotionFileError(f"{self.path}: BVH ends early while reading {what}; the file is truncated "
                                  "or not a BVH file")
        word = self.words[self.i]
        self.i += 1
        return word

    def expect(self, word):
        got = self.next(repr(word))
        if got.upper() != word.upper():
            raise MotionFileError(f"{self.path}: expected {word!r} in the BVH hierarchy, found {got!r}")

    def number(self, what):
        word = self.next(what)
        try:
            return float(word)
        except ValueError:
            raise MotionFileError(f"{self.path}: expected a number for {what}, found {word!r}") from None


def _parse_hierarchy(tokens):
    names, parents, offsets, channels, end_sites = [], [], [], [], {}
    tokens.expect("HIERARCHY")
    keyword = tokens.next("ROOT")
    if keyword.upper() != "ROOT":
        raise MotionFileError(f"{tokens.path}: expected ROOT after HIERARCHY, found {keyword!r}")

    def joint(parent):
        name = tokens.next("a joint name")
        # names may contain spaces in some exporters; join until the brace
        while tokens.i < len(tokens.words) and tokens.words[tokens.i] != "{":
            name += " " + tokens.next()
        tokens.expect("{")
        index = len(names)
        names.append(name)
        parents.append(parent)
        offsets.append([0.0, 0.0, 0.0])
        channels.append([])
        while True:
            word = tokens.next(f"the body of joint {name!r}")
            upper = word.upper()
            if upper == "OFFSET":
                offsets[index] = [tokens.number(f"OFFSET of {name!r}") for _ in range(3)]
            elif upper == "CHANNELS":
                count = int(tokens.number(f"CHANNELS of {name!r}"))
                channels[index] = [tokens.next("a channel name") for _ in range(count)]
            elif upper == "JOINT":
                joint(index)
            elif upper == "END":
                tokens.expect("Site")
                tokens.expect("{")
                tokens.expect("OFFSET")
                end_sites[index] = np.array([tokens.number("End Site OFFSET") for _ in range(3)])
                tokens.expect("}")
            elif word == "}":
                return
            else:
                raise MotionFileError(f"{tokens.path}: unexpected {word!r} inside joint {name!r}")

    joint(-1)
    return names, parents, offsets, channels, end_sites


def _channel_layout(names, channels, path):
    """Per joint: (position axes string, their column indices), (rotation order, column indices)."""
    layout = []
    column = 0
    for name, chans in zip(names, channels):
        pos_axes, pos_cols, rot_axes, rot_cols = "", [], "", []
        for c in chans:
            lower = c.lower()
            if len(c) < 2 or c[0].upper() not in "XYZ" or lower[1:] not in ("position", "rotation"):
                raise MotionFileError(f"{path}: joint {name!r} has an unknown channel {c!r}")
            if lower.endswith("position"):
                pos_axes += c[0].upper()
                pos_cols.append(column)
            else:
                rot_axes += c[0].upper()
                rot_cols.append(column)
            column += 1
        if rot_axes and (len(rot_axes) != 3 or len(set(rot_axes)) != 3):
            raise MotionFileError(f"{path}: joint {name!r} has rotation channels {rot_axes!r}; "
                                  "expected three distinct axes")
        layout.append((pos_axes, pos_cols, rot_axes, rot_cols))
    return layout, column


@dataclass
class BVHData:
    """A parsed BVH before conversion: channel values exactly as in the file."""
    path: str
    names: list
    parents: list
    offsets: np.ndarray   # (J, 3) file units
    end_sites: dict
    layout: list          # per joint (position axes, their columns, rotation order, their columns)
    data: np.ndarray      # (frames, channels) file values
    frame_time: float


# frames converted at a time from Euler angles (keeps the temporaries small for long files)
_CONVERT_FRAMES = 8192
# the MOTION section is parsed in pieces of about this many characters: memory stays at the
# size of the resulting float64 array instead of one Python string per number
_CHUNK_CHARS = 1 << 22


def _read_header(handle):
    """Tokens of everything up to and including the Frame Time value, and the rest of that line."""
    words = []
    while True:   # readline, not iteration: iteration disables tell(), used for the size check
        line = handle.readline()
        if not line:
            break
        searched = max(0, len(words) - 2)
        words.extend(line.split())
        # the header ends with "Frame Time: <value>"; the value may be followed by data
        for i in range(searched, len(words) - 2):
            if words[i].upper() == "FRAME" and words[i + 1].upper() == "TIME:":
                return words[:i + 3], words[i + 3:]
        if len(words) > 10_000_000:   # no MOTION section after millions of words: not a BVH
            break
    return words, []


def _frame_count(value, path):
    try:
        number = float(value)
    except ValueError:
        raise MotionFileError(f"{path}: expected a number of frames after 'Frames:', found {value!r}") from None
    if not number.is_integer() or number < 1:
        raise MotionFileError(f"{path}: 'Frames: {value}' is not a positive whole number of frames")
    return int(number)


def parse_bvh(path, max_frames: int | None = None) -> BVHData:
    """Parse a BVH file. The MOTION section is streamed; max_frames: read only the first frames
    (the header's frame count must still be consistent with the file size)."""
    path = Path(path)
    try:
        handle = open(path, encoding="utf-8", errors="replace")
    except OSError as error:
        raise MotionFileError(f"cannot read BVH file {path}: {error.strerror or error}") from error
    with handle:
        try:
            header, rest = _read_header(handle)
            tokens = _Tokens(" ".join(header), path)
            if not tokens.words or tokens.words[0].upper() != "HIERARCHY":
                raise MotionFileError(f"{path}: not a BVH file (it must start with HIERARCHY)")
            names, parents, offsets, channels, end_sites = _parse_hierarchy(tokens)
            layout, width = _channel_layout(names, channels, path)
            tokens.expect("MOTION")
            tokens.expect("Frames:")
            frames = _frame_count(tokens.next("Frames"), path)
            tokens.expect("Frame")
            tokens.expect("Time:")
            frame_time = tokens.number("Frame Time")
            if tokens.i != len(tokens.words):
                raise MotionFileError(f"{path}: unexpected {tokens.words[tokens.i]!r} in the MOTION header")
            data = _read_motion(handle, rest, path, frames, width, max_frames)
        except OSError as error:
            raise MotionFileError(f"cannot read BVH file {path}: {error.strerror or error}") from error
    return BVHData(str(path), names, parents, np.array(offsets, dtype=np.float64), end_sites, layout, data,
                   frame_time)


def _read_motion(handle, first_words, path, frames, width, max_frames):
    expected = frames * width
    # every number takes at least two characters (a digit and a separator): a header that
    # promises more numbers than that is wrong, and must not make us allocate for it
    remaining = max(0, Path(path).stat().st_size - handle.tell()) if handle.seekable() else None
    if remaining is not None and expected > (remaining + len(" ".join(first_words))) // 2 + 1:
        raise MotionFileError(f"{path}: the header promises {frames} frames x {width} channels, more than "
                              "the file holds; the file is truncated or damaged")
    wanted = expected if max_frames is None else min(frames, max(1, int(max_frames))) * width
    flat = np.empty(wanted, dtype=np.float64)
    filled = 0
    found = 0
    pending = " ".join(first_words) + " " if first_words else ""   # whole numbers: keep them apart

    def take(text):
        nonlocal filled, found
        try:
            values = np.array(text.split(), dtype=np.float64)
        except ValueError:
            raise MotionFileError(f"{path}: the MOTION section contains something that is not a number") from None
        found += len(values)
        use = values[:max(0, wanted - filled)]
        flat[filled:filled + len(use)] = use
        filled += len(use)

    while True:
        piece = handle.read(_CHUNK_CHARS)
        if not piece:
            break
        text = pending + piece
        # keep a possibly cut number for the next piece
        cut = max(text.rfind(" "), text.rfind("\n"), text.rfind("\t"))
        pending = text[cut + 1:] if cut >= 0 else text
        take(text[:cut + 1] if cut >= 0 else "")
        if max_frames is not None and filled >= wanted:
            break
    if pending:
        take(pending)
    if max_frames is None or filled < wanted:
        if found != expected:
            raise MotionFileError(f"{path}: expected {frames} frames x {width} channels = {expected} numbers "
                                  f"after the header, found {found}; the file is truncated or damaged")
    data = flat.reshape(-1, width)
    if not np.isfinite(data).all():
        raise MotionFileError(f"{path}: the MOTION section contains NaN or infinite values")
    return data


def bvh_to_motion(parsed: BVHData, scale=None, fps=None):
    """Convert parsed channels to a Motion in metres; see read_bvh_with_info."""
    path, frame_time, data, layout = parsed.path, parsed.frame_time, parsed.data, parsed.layout
    if fps is None:
        if not (0 < frame_time < MAX_FRAME_TIME):
            raise MotionFileError(
                f"{path}: Frame Time {frame_time:g} s ({1 / frame_time if frame_time > 0 else 0:g} fps) is "
                "not a capture rate (key poses or a trajectory, not a recording). Give the real frame "
                "rate if you know it (info --fps, generate --style-fps).")
        fps = 1.0 / frame_time
        # Frame Times are printed with few digits (0.008333 for 120 fps): snap to a whole rate
        # when the difference is within that print precision
        if abs(fps - round(fps)) < 1e-4 * fps:
            fps = float(round(fps))
    elif not fps > 0:
        raise MotionFileError(f"{path}: fps must be positive, got {fps}")
    frames = data.shape[0]
    joints = len(parsed.names)
    offsets = parsed.offsets
    rotations = np.zeros((frames, joints, 4))
    rotations[..., 3] = 1.0
    translations = np.repeat(offsets[None], frames, axis=0)
    has_positions = False
    by_order = {}
    for j, (pos_axes, pos_cols, rot_axes, rot_cols) in enumerate(layout):
        for axis, col in zip(pos_axes, pos_cols):
            translations[:, j, "XYZ".index(axis)] = data[:, col]
            has_positions = has_positions or j > 0
        if rot_axes:
            by_order.setdefault(rot_axes, []).append((j, rot_cols))
    for order, entries in by_order.items():  # one conversion per rotation order (speed)
        joint_ids = [j for j, _ in entries]
        columns = np.array([cols for _, cols in entries])  # (J', 3)
        for begin in range(0, frames, _CONVERT_FRAMES):   # blocks: bounded temporaries
            block = slice(begin, begin + _CONVERT_FRAMES)
            rotations[block, joint_ids] = rot.euler_to_quat(data[block][:, columns], order, degrees=True)
    skeleton = Skeleton(parsed.names, parsed.parents, offsets,
                        end_sites={k: v.copy() for k, v in parsed.end_sites.items()})
    root = translations[:, 0].copy()

    # unit guess from the skeleton's size (longest path between two joints along the bones, joints
    # with moving position channels excluded): independent of pose and of where the root is
    moving = np.ptp(translations, axis=0).max(axis=-1) > 1e-6
    span = skeleton_span(skeleton, exclude=moving)
    first, _ = fk_arrays(skeleton, rot.quat_to_expmap(rotations[:1]), root[:1], translations[:1])
    height = float(np.ptp(first[0, :, 1]))
    notes = []
    if scale is not None:
        units = "given"
    else:
        units, scale = "normalised", None
        for unit, factor in _UNIT_SCALES:
            if _PLAUSIBLE_SPAN_M[0] <= span * factor <= _PLAUSIBLE_SPAN_M[1]:
                units, scale = unit, factor
                break
        if scale is None:
            scale = NOMINAL_HEIGHT_M / height if height > 0 else 1.0
            notes.append(f"units unknown (bone span {span:g}, frame-0 height {height:g}); "
                         f"scaled to a {NOMINAL_HEIGHT_M} m tall frame 0")
    skeleton = skeleton.scaled(scale)
    motion = Motion(skeleton, rot.quat_to_expmap_continuous(rotations, axis=0), root * scale, float(fps),
                    translations * scale if has_positions else None)
    info = BVHInfo(path, frame_time, float(fps), scale, units, [l[2] for l in layout],
                   [l[0] for l in layout], span, notes)
    return motion, info


def read_bvh_with_info(path, scale=None, fps=None, max_frames=None):
    """Read a BVH. scale: metres per file unit (None = guess m/cm/mm from the size of frame 0,
    else normalise the height to 1.7 m). fps: override the file's Frame Time (needed for files
    whose Frame Time is not a capture rate). max_frames: read only the first frames.
    Returns (Motion in metres, BVHInfo)."""
    return bvh_to_motion(parse_bvh(path, max_frames=max_frames), scale=scale, fps=fps)


def skeleton_span(skeleton: Skeleton, exclude=None) -> float:
    """Longest path between two joints summed over bone lengths (tree diameter)."""
    lengths = np.linalg.norm(skeleton.offsets, axis=1)
    lengths[0] = 0.0
    if exclude is not None:
        lengths[np.asarray(exclude)] = 0.0
    depth = np.zeros(skeleton.num_joints)  # longest downward path from each joint
    best = 0.0
    for j in range(skeleton.num_joints - 1, -1, -1):
        downs = sorted((depth[c] + lengths[c] for c in skeleton.children(j)), reverse=True)
        depth[j] = downs[0] if downs else 0.0
        best = max(best, sum(downs[:2]))
    return float(best)


def read_bvh(path, scale=None, fps=None, max_frames=None) -> Motion:
    return read_bvh_with_info(path, scale=scale, fps=fps, max_frames=max_frames)[0]


def write_bvh(path, motion: Motion, order="ZYX", unit_scale=100.0, decimals=6) -> None:
    """Write `motion` as BVH, atomically (core.atomic: an interrupted or failed write leaves the
    old file). unit_scale: file units per metre (100 = cm, the ZEGGS convention). Rest rotations
    are folded into the channels. Joints whose translations differ from their offsets get
    position channels."""
    write_bvh_takes([path], [motion], order=order, unit_scale=unit_scale, decimals=decimals)


def write_bvh_takes(paths, motions, order="ZYX", unit_scale=100.0, decimals=6) -> None:
    """Write one BVH per motion; the files are replaced only as a set (core.atomic.atomic_set):
    if any of them cannot be written completely, none of the existing files changes."""
    from ..atomic import atomic_set

    paths = [Path(p) for p in paths]
    try:
        with atomic_set(paths) as temporaries:
            for temporary, motion in zip(temporaries, motions):
                with open(temporary, "w", encoding="utf-8") as handle:
                    write_bvh_to(handle, motion, order=order, unit_scale=unit_scale, decimals=decimals)
    except OSError as error:
        where = error.filename or (paths[0] if len(paths) == 1 else paths[0].parent)
        raise MotionFileError(f"cannot write BVH file {where}: {error.strerror or error}. "
                              "Choose a folder you can write to with enough free space; "
                              "existing files were left as they were.") from error


def write_bvh_to(handle, motion: Motion, order="ZYX", unit_scale=100.0, decimals=6) -> None:
    """The BVH text of `motion` into an open text file (see write_bvh)."""
    order = order.upper()
    if order not in rot.EULER_ORDERS:
        raise ValueError(f"order must be one of {rot.EULER_ORDERS}")
    skeleton = motion.skeleton
    joints = skeleton.num_joints
    with_position = np.zeros(joints, dtype=bool)
    with_position[0] = True
    if motion.translations is not None:
        moving = np.abs(motion.translations - skeleton.offsets[None]).max(axis=0).max(axis=-1) > 1e-6  # 1 um
        with_position |= moving
    rotation_channels = " ".join(f"{axis}rotation" for axis in order)
    fmt = f"{{:.{decimals}f}}"
    lines = ["HIERARCHY"]

    def write_joint(j, depth):
        indent = "\t" * depth
        keyword = "ROOT" if j == 0 else "JOINT"
        lines.append(f"{indent}{keyword} {skeleton.names[j]}")
        lines.append(f"{indent}{{")
        offset = skeleton.offsets[j] * unit_scale
        lines.append(f"{indent}\tOFFSET " + " ".join(fmt.format(v) for v in offset))
        if with_position[j]:
            lines.append(f"{indent}\tCHANNELS 6 Xposition Yposition Zposition {rotation_channels}")
        else:
            lines.append(f"{indent}\tCHANNELS 3 {rotation_channels}")
        children = skeleton.children(j)
        for c in children:
            write_joint(c, depth + 1)
        if not children:
            end = skeleton.end_sites.get(j)
            if end is None:  # keep a visible end bone: a tenth of this bone's length, same direction
                end = skeleton.offsets[j] * 0.1 if j > 0 else np.array([0.0, 0.05, 0.0])
            lines.append(f"{indent}\tEnd Site")
            lines.append(f"{indent}\t{{")
            lines.append(f"{indent}\t\tOFFSET " + " ".join(fmt.format(v) for v in np.asarray(end) * unit_scale))
            lines.append(f"{indent}\t}}")
        lines.append(f"{indent}}}")

    write_joint(0, 0)
    lines.append("MOTION")
    lines.append(f"Frames: {motion.num_frames}")
    lines.append(f"Frame Time: {1.0 / motion.fps:.10f}")
    # channel columns follow the hierarchy's depth-first order (= index order for skeletons read
    # from BVH files; a reader lists joints in this order)
    order_in_file = []

    def dfs(j):
        order_in_file.append(j)
        for c in skeleton.children(j):
            dfs(c)

    dfs(0)
    handle.write("\n".join(lines) + "\n")
    for begin in range(0, motion.num_frames, WRITE_BLOCK_FRAMES):  # blocks: bounded memory for hours
        frames = slice(begin, begin + WRITE_BLOCK_FRAMES)
        local = rot.quat_mul(skeleton.rest_rotations[None], rot.expmap_to_quat(motion.rotations[frames]))
        angles = rot.quat_to_euler(local, order, degrees=True)  # (frames, J, 3)
        columns = []
        for j in order_in_file:
            if with_position[j]:
                position = motion.root_positions[frames] if j == 0 else motion.translations[frames, j]
                columns.append(position * unit_scale)
            columns.append(angles[:, j])
        table = np.concatenate(columns, axis=1)
        table[np.abs(table) < 0.5 * 10.0 ** -decimals] = 0.0  # no "-0.000000"
        np.savetxt(handle, table, fmt=f"%.{decimals}f", delimiter=" ")
