"""Per-frame anatomical measures of a Motion on the core skeleton (ZEGGS names, y up, metres,
facing +z) and the frames that break core.motion.limits.TARGETS.

Angles are geometric (from joint positions and the parents' frames), so they mean the same on any
skeleton whose rest pose stands upright with straight arms and fingers (the ZEGGS and BVH T-poses):
- elbow flexion: 180 degrees minus the angle at the elbow (0 = straight);
- a finger joint's bend: how far its bone swings from its rest direction in the parent bone's
  frame (twist excluded), split into flexion (toward the palm, in the plane across the knuckle
  line) and spread (toward the thumb side, along the knuckle line);
- the wrist: the same swing of the hand's long axis (wrist to the middle knuckle) in the forearm's
  frame: flexion toward the palm, radial deviation toward the thumb;
- the neck: the head's rotation relative to the chest (Spine3): flexion forward, lateral flexion
  to the left, rotation to the left (about the chest's up axis);
- the shoulder: the upper arm's direction in the chest's frame (elevation from hanging; its
  forward (flexion) and outward (abduction) angles from hanging).
The middle of the head is halfway between Head and HeadEnd; the chest's axis is the segment from
the hips to the base of the neck. A skeleton without a head (the generators' 9 joints) gets both
from the chest's pose and the ZEGGS rest offsets (`estimated_head`)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import rotations as rot
from .limits import FINGER_NAMES, TARGETS, Targets
from .skeleton import fk

SIDES = ("Right", "Left")
FINGER_JOINTS = (1, 2, 3)   # joints with a bone below them; joint 4 is the fingertip
# in the chest's (Spine3) frame, metres: the neck's base (the ZEGGS rest offset) and the middle of the
# head (its mean over the real full-body ZEGGS take; the head's own motion moves it by 1.5-1.8 cm rms)
NECK_FROM_CHEST = np.array([0.0, 0.1766, 0.0])
HEAD_FROM_CHEST = np.array([0.0, 0.330, 0.004])
# a hand's long and thumb-side axes in the ZEGGS hand frame, for skeletons without fingers
HAND_LONG_AXIS = np.array([0.0, 1.0, 0.0])
HAND_RADIAL_AXIS = np.array([0.0, 0.0, 1.0])
LEFT = np.array([1.0, 0.0, 0.0])       # the character's left (it faces +z, its right side is -x)
UP = np.array([0.0, 1.0, 0.0])
FORWARD = np.array([0.0, 0.0, 1.0])


@dataclass
class BodyMeasures:
    """Per-frame measures; side axes are SIDES (right, left); angles in degrees, lengths in metres.
    Entries a skeleton cannot give (no fingers, no head) are None."""
    fps: float
    elbow_flexion: np.ndarray        # (T, 2)
    wrist_speed: np.ndarray          # (T, 2) m/s of the wrists in the world; frame t: from t-1 to t
    wrist_head: np.ndarray           # (T, 2) distance of each wrist to the middle of the head
    wrist_chest: np.ndarray          # (T, 2) distance of each wrist to the chest's axis
    forearm_chest: np.ndarray        # (T, 2) distance of each forearm (elbow-wrist segment) to it
    wrist_flexion: np.ndarray        # (T, 2) + toward the palm
    wrist_deviation: np.ndarray      # (T, 2) + radial (toward the thumb)
    wrist_bend: np.ndarray           # (T, 2) the hand's long axis off the forearm's line, any direction
    shoulder_elevation: np.ndarray   # (T, 2) 0 hanging, 180 straight up
    shoulder_flexion: np.ndarray     # (T, 2) forward from hanging (negative: extension, behind)
    shoulder_abduction: np.ndarray   # (T, 2) outward from hanging (negative: across the body)
    estimated_head: bool             # the head and neck come from the chest (no head joints)
    fingertip_head: np.ndarray | None = None   # (T, 2, 5) fingertips (FINGER_NAMES) to the head
    finger_bend: np.ndarray | None = None      # (T, 2, 5, 3) finger x joint 1..3 (FINGER_JOINTS)
    finger_flexion: np.ndarray | None = None   # (T, 2, 5, 3) + toward the palm (thumb: NaN)
    finger_spread: np.ndarray | None = None    # (T, 2, 5, 3) + toward the thumb (thumb: NaN)
    neck: dict = field(default_factory=dict)   # flexion, lateral, rotation: (T,) each (head joints only)

    @property
    def num_frames(self) -> int:
        return len(self.elbow_flexion)

    def hand_head(self) -> np.ndarray:
        """(T,) the nearest wrist or fingertip to the middle of the head."""
        near = self.wrist_head.min(axis=1)
        if self.fingertip_head is not None:
            near = np.minimum(near, self.fingertip_head.min(axis=(1, 2)))
        return near

    def arm_chest(self) -> np.ndarray:
        """(T,) the nearest wrist or forearm to the chest's axis."""
        return np.minimum(self.wrist_chest, self.forearm_chest).min(axis=1)


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _angle(a, b):
    """Degrees between vectors (..., 3)."""
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.degrees(np.arctan2(cross, (a * b).sum(-1)))


def point_segment_distance(p, a, b):
    """Distance of points p to segments a-b, all (..., 3)."""
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-18), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def closest_points(p1, q1, p2, q2):
    """The closest points of segments p1-q1 and p2-q2, all (..., 3) (Ericson, Real-Time Collision
    Detection, 5.1.9, vectorised): (on the first, on the second)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e = (d1 * d1).sum(-1), (d2 * d2).sum(-1)
    b, c, f = (d1 * d2).sum(-1), (d1 * r).sum(-1), (d2 * r).sum(-1)
    denom = a * e - b * b
    tiny = 1e-18
    s = np.where(denom > tiny, np.clip((b * f - c * e) / np.where(denom > tiny, denom, 1.0), 0.0, 1.0), 0.0)
    t = (b * s + f) / np.maximum(e, tiny)
    # t outside [0, 1]: clamp it and recompute s for the clamped t
    s = np.where(t < 0.0, np.clip(-c / np.maximum(a, tiny), 0.0, 1.0), s)
    s = np.where(t > 1.0, np.clip((b - c) / np.maximum(a, tiny), 0.0, 1.0), s)
    t = np.clip(t, 0.0, 1.0)
    # the second segment a point (a sphere's centre): the first's nearest point is its projection
    s = np.where(e > tiny, s, np.clip(-c / np.maximum(a, tiny), 0.0, 1.0))
    return p1 + s[..., None] * d1, p2 + t[..., None] * d2


def segment_distance(p1, q1, p2, q2):
    """Closest distance between segments p1-q1 and p2-q2, all (..., 3)."""
    a, b = closest_points(p1, q1, p2, q2)
    return np.linalg.norm(a - b, axis=-1)


def swing_angles(direction, rest, side_axis, palm_axis):
    """(flexion, spread, bend) in degrees of unit `direction` (..., 3) against its `rest`
    direction: bend = the angle between them; flexion = the angle toward `palm_axis` in the
    plane of rest and palm_axis; spread = the angle out of that plane, toward `side_axis`."""
    along = (direction * rest).sum(-1)
    flexion = np.degrees(np.arctan2((direction * palm_axis).sum(-1), along))
    spread = np.degrees(np.arcsin(np.clip((direction * side_axis).sum(-1), -1.0, 1.0)))
    return flexion, spread, _angle(direction, rest)


def wrist_speed(positions, fps: float):
    """(T, ...) m/s of points (T, ..., 3): frame t's distance from frame t-1 times fps (frame 0
    takes frame 1's)."""
    if len(positions) < 2:
        return np.zeros(positions.shape[:-1])
    step = np.linalg.norm(np.diff(positions, axis=0), axis=-1) * fps
    return np.concatenate([step[:1], step], axis=0)


class _Frames:
    """FK of a motion with its rest pose: joint positions and rotations by name."""

    def __init__(self, motion):
        self.names = motion.skeleton.names
        self.parents = motion.skeleton.parents
        self.positions, self.rotations = fk(motion)
        rest_positions, rest_rotations = motion.skeleton.rest_globals()
        self.rest_positions, self.rest_rotations = rest_positions[0], rest_rotations[0]

    def has(self, *names) -> bool:
        return all(n in self.names for n in names)

    def parent(self, name) -> str:
        return self.names[int(self.parents[self.names.index(name)])]

    def p(self, name):
        return self.positions[:, self.names.index(name)]

    def q(self, name):
        return self.rotations[:, self.names.index(name)]

    def rest_p(self, name):
        return self.rest_positions[self.names.index(name)]

    def rest_q(self, name):
        return self.rest_rotations[self.names.index(name)]

    def in_frame(self, name, vectors):
        """World vectors (T, 3) in joint `name`'s frame."""
        return rot.quat_apply(rot.quat_inv(self.q(name)), vectors)

    def rest_in_frame(self, name, vector):
        return rot.quat_apply(rot.quat_inv(self.rest_q(name)), vector)


def _chest_points(frames: _Frames):
    """(neck base, middle of the head, estimated): from the joints, or from the chest's pose."""
    chest, q = frames.p("Spine3"), frames.q("Spine3")
    estimated = not frames.has("Neck", "Head", "HeadEnd")
    neck = frames.p("Neck") if frames.has("Neck") else chest + rot.quat_apply(q, NECK_FROM_CHEST)
    head = (0.5 * (frames.p("Head") + frames.p("HeadEnd")) if not estimated
            else chest + rot.quat_apply(q, HEAD_FROM_CHEST))
    return neck, head, estimated


def _hand_axes(frames: _Frames, side: str):
    """(long axis, thumb-side axis) of a hand in its own frame: from the middle, index and little
    finger knuckles at rest, or the ZEGGS hand's axes for a skeleton without fingers."""
    hand = f"{side}Hand"
    knuckles = [f"{hand}{f}1" for f in ("Middle", "Index", "Pinky")]
    if not frames.has(*knuckles):
        return HAND_LONG_AXIS, HAND_RADIAL_AXIS
    middle, index, pinky = (frames.rest_p(k) - frames.rest_p(hand) for k in knuckles)
    long_axis = _unit(frames.rest_in_frame(hand, middle))
    radial = frames.rest_in_frame(hand, index - pinky)
    return long_axis, _unit(radial - (radial @ long_axis) * long_axis)


def _palm(long_axis, radial, side):
    """The palm's normal (toward the palm) from a hand's long and thumb-side axes: the left hand is
    the right hand's mirror image."""
    normal = np.cross(radial, long_axis)
    return normal if side == "Right" else -normal


def _fingers(frames: _Frames, side: str):
    """(bend, flexion, spread): (T, 5, 3) each for one hand."""
    frames_count = len(frames.positions)
    shape = (frames_count, len(FINGER_NAMES), len(FINGER_JOINTS))
    bend, flexion, spread = np.full(shape, np.nan), np.full(shape, np.nan), np.full(shape, np.nan)
    hand = f"{side}Hand"
    long_axis, radial = _hand_axes(frames, side)
    palm_hand = _palm(long_axis, radial, side)
    for f, finger in enumerate(FINGER_NAMES):
        for k, joint in enumerate(FINGER_JOINTS):
            name, child = f"{hand}{finger}{joint}", f"{hand}{finger}{joint + 1}"
            parent = frames.parent(name)
            now = _unit(frames.in_frame(parent, frames.p(child) - frames.p(name)))
            rest = _unit(frames.rest_in_frame(parent, frames.rest_p(child) - frames.rest_p(name)))
            # the hand's axes carried into the parent bone's rest frame
            to_parent = rot.quat_mul(rot.quat_inv(frames.rest_q(parent)), frames.rest_q(hand))
            side_axis = rot.quat_apply(to_parent, radial)
            palm_axis = rot.quat_apply(to_parent, palm_hand)
            side_axis = _unit(side_axis - (side_axis @ rest) * rest)
            palm_axis = _unit(palm_axis - (palm_axis @ rest) * rest - (palm_axis @ side_axis) * side_axis)
            fl, sp, bd = swing_angles(now, rest, side_axis, palm_axis)
            bend[:, f, k] = bd
            if finger != "Thumb":   # the thumb bends across the palm: these axes are not its own
                flexion[:, f, k], spread[:, f, k] = fl, sp
    return bend, flexion, spread


def _neck(frames: _Frames) -> dict:
    """The head's rotation relative to the chest, against the rest pose: flexion, lateral, rotation."""
    relative = rot.quat_mul(rot.quat_inv(frames.q("Spine3")), frames.q("Head"))
    rest = rot.quat_mul(rot.quat_inv(frames.rest_q("Spine3")), frames.rest_q("Head"))
    change = rot.quat_mul(relative, rot.quat_inv(rest))            # in the chest's frame
    up = _unit(frames.rest_in_frame("Spine3", UP))
    forward = _unit(frames.rest_in_frame("Spine3", FORWARD))
    left = np.cross(up, forward)
    head_up = rot.quat_apply(change, up)
    twist = 2.0 * np.arctan2(change[:, :3] @ up, change[:, 3])
    twist = (twist + np.pi) % (2 * np.pi) - np.pi
    return {"flexion": np.degrees(np.arctan2(head_up @ forward, head_up @ up)),
            "lateral": np.degrees(np.arcsin(np.clip(head_up @ left, -1.0, 1.0))),
            "rotation": np.degrees(twist)}


def measure(motion) -> BodyMeasures:
    """Every per-frame measure of `motion` (a core Motion with at least the ZEGGS 9 joints)."""
    frames = _Frames(motion)
    hips = frames.p("Hips")
    neck, head, estimated = _chest_points(frames)
    chest_up = _unit(frames.rest_in_frame("Spine3", UP))
    chest_forward = _unit(frames.rest_in_frame("Spine3", FORWARD))
    chest_left = np.cross(chest_up, chest_forward)
    per_side = {key: [] for key in ("elbow", "speed", "head", "chest", "forearm", "wflex", "wdev", "wbend",
                                    "elev", "sflex", "sabd")}
    fingertip_head, finger = [], []
    has_fingers = all(frames.has(*(f"{s}Hand{f}{k}" for f in FINGER_NAMES for k in range(1, 5))) for s in SIDES)
    for side in SIDES:
        shoulder, elbow, wrist = (frames.p(f"{side}{j}") for j in ("Arm", "ForeArm", "Hand"))
        per_side["elbow"].append(_angle(elbow - shoulder, wrist - elbow))
        per_side["speed"].append(wrist_speed(wrist, motion.fps))
        per_side["head"].append(np.linalg.norm(wrist - head, axis=-1))
        per_side["chest"].append(point_segment_distance(wrist, hips, neck))
        per_side["forearm"].append(segment_distance(elbow, wrist, hips, neck))
        # the wrist: the hand's long axis in the forearm's frame against its rest direction
        long_axis, radial = _hand_axes(frames, side)
        to_forearm = rot.quat_mul(rot.quat_inv(frames.rest_q(f"{side}ForeArm")), frames.rest_q(f"{side}Hand"))
        now = _unit(frames.in_frame(f"{side}ForeArm", rot.quat_apply(frames.q(f"{side}Hand"), long_axis)))
        rest = rot.quat_apply(to_forearm, long_axis)
        fl, dev, bend = swing_angles(now, rest, rot.quat_apply(to_forearm, radial),
                                     rot.quat_apply(to_forearm, _palm(long_axis, radial, side)))
        per_side["wflex"].append(fl)
        per_side["wdev"].append(dev)
        per_side["wbend"].append(bend)
        # the shoulder: the upper arm in the chest's frame
        arm = _unit(frames.in_frame("Spine3", elbow - shoulder))
        outward = chest_left if side == "Left" else -chest_left
        down = -chest_up
        per_side["elev"].append(_angle(arm, np.broadcast_to(down, arm.shape)))
        per_side["sflex"].append(np.degrees(np.arctan2(arm @ chest_forward, arm @ down)))
        per_side["sabd"].append(np.degrees(np.arctan2(arm @ outward, arm @ down)))
        if has_fingers:
            tips = np.stack([frames.p(f"{side}Hand{f}4") for f in FINGER_NAMES], axis=1)
            fingertip_head.append(np.linalg.norm(tips - head[:, None], axis=-1))
            finger.append(_fingers(frames, side))
    stacked = {key: np.stack(values, axis=1) for key, values in per_side.items()}
    out = BodyMeasures(motion.fps, stacked["elbow"], stacked["speed"], stacked["head"], stacked["chest"],
                       stacked["forearm"], stacked["wflex"], stacked["wdev"], stacked["wbend"], stacked["elev"],
                       stacked["sflex"], stacked["sabd"], estimated)
    if has_fingers:
        out.fingertip_head = np.stack(fingertip_head, axis=1)
        out.finger_bend, out.finger_flexion, out.finger_spread = (np.stack([h[i] for h in finger], axis=1)
                                                                   for i in range(3))
    if frames.has("Head"):
        out.neck = _neck(frames)
    return out


VIOLATIONS = ("elbow", "wrist", "fingers", "wrist speed", "hand in head", "arm in chest")


def violations(measures: BodyMeasures, targets: Targets = TARGETS) -> dict:
    """{criterion: (T,) bool} for VIOLATIONS and "any": the frames that break a target (a criterion
    the skeleton cannot measure, fingers without finger joints, is all False)."""
    frames = measures.num_frames
    out = {
        "elbow": measures.elbow_flexion.max(axis=1) > targets.elbow_flexion,
        "wrist": measures.wrist_bend.max(axis=1) > targets.wrist_bend,
        "fingers": (np.nanmax(measures.finger_bend, axis=(1, 2, 3)) > targets.finger_bend
                    if measures.finger_bend is not None else np.zeros(frames, bool)),
        "wrist speed": measures.wrist_speed.max(axis=1) > targets.wrist_speed,
        "hand in head": measures.hand_head() < targets.head_clearance,
        "arm in chest": measures.arm_chest() < targets.chest_clearance,
    }
    out["any"] = np.logical_or.reduce([out[k] for k in VIOLATIONS])
    return out
