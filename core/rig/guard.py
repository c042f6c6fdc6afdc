"""A body that cannot break: the generated arms kept inside what an arm can do.

Guards on a Motion with the generators' 9 joints (ZEGGS names), applied by the pipeline to
every take before the body model adds the rest (and the capsules again on the whole body):
- the elbow's flexion is eased smoothly (tanh, continuous in value and slope) above ELBOW_KNEE
  toward core.motion.limits.TARGETS.elbow_flexion, which it never reaches; the wrist's bend
  likewise above WRIST_KNEE toward WRIST_LIMIT;
- the forearms and hands are kept out of a body of capsules built from the skeleton (the torso:
  the chest's axis from the hips to the neck's base; the head: a sphere about its middle). Where
  an arm enters one, the shoulder turns it out; the turn grows and fades at a bounded rate over
  the frames around the contact, rounded by a Gaussian, so it eases in and out with no pop.
Frames far from any break (beyond the ease's reach) stay exactly as they were. Motions without
those joints pass unchanged.
"""
from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..motion import rotations as rot
from ..motion.limits import TARGETS
from ..motion.measures import FINGER_NAMES, HEAD_FROM_CHEST, NECK_FROM_CHEST, SIDES, closest_points
from ..motion.motion import Motion
from ..motion.skeleton import fk

ELBOW_KNEE = 130.0     # degrees: real elbows reach 118-143 while gesturing; below this, untouched
WRIST_KNEE = 70.0      # degrees: real wrists bend up to 62-69 (the four Neutral takes, 067); below this, untouched
WRIST_LIMIT = TARGETS.wrist_bend - 2.0   # eased toward, never reached
# The capsules' radii: the targets' distances (core.motion.limits.TARGETS) plus room for what comes
# after the guard (the body model's head motion, 1.5-1.8 cm rms; another rig's proportions).
TORSO_RADIUS = TARGETS.chest_clearance + 0.03
HEAD_RADIUS = TARGETS.head_clearance + 0.03
HAND_LENGTH = 0.18     # m: the wrist to the fingertips of the ZEGGS hand, along its long axis
HAND_LONG_AXIS = np.array([0.0, 1.0, 0.0])
TURN_RATE = 1.0        # rad/s: the turn out of a contact grows and fades no faster (a wrist at arm's length: 0.6 m/s)
EASE_S = 0.1           # s: then rounded (Gaussian sigma), so that it starts and stops without a jolt
AXIS_S = 0.4           # s: the turn's axis, averaged over the frames around (sigma): a contact's push
                       # direction can swing from frame to frame, and two contacts a few frames apart
                       # may push different ways: a large turn whose axis swings fast flings the wrist
MAX_TURN = np.radians(45.0)   # a shoulder's largest turn out of a contact
FORWARD = np.array([0.0, 0.0, 1.0])   # the chest's front (the skeleton faces +z)
FORWARD_LEAN = 0.5     # of the radius: how much a push leans out of the body's front
OVERSHOOT = 0.005      # m: each turn aims this far past the capsule, so the easing's rounding stays clear
ROUNDS = 6             # easings, each of what the previous left
PASSES = 6             # each pass resolves what the previous left (the arm's lever changes as it turns)


def _has(motion, names) -> bool:
    return set(names) <= set(motion.skeleton.names)


def ease_elbows(motion: Motion, knee: float = ELBOW_KNEE, limit: float = TARGETS.elbow_flexion) -> Motion:
    """The motion with each elbow's flexion (the angle between upper arm and forearm, 0 =
    straight) eased above `knee` toward `limit` (degrees); the forearm's twist is kept."""
    sk = motion.skeleton
    if not _has(motion, [f"{s}{j}" for s in SIDES for j in ("ForeArm", "Hand")]):
        return motion
    rotations = motion.rotations.copy()
    for side in SIDES:
        forearm, hand = sk.names.index(f"{side}ForeArm"), sk.names.index(f"{side}Hand")
        upper = sk.offsets[forearm] / np.linalg.norm(sk.offsets[forearm])   # shoulder -> elbow, parent frame
        lower = sk.offsets[hand] / np.linalg.norm(sk.offsets[hand])         # elbow -> wrist, own frame
        rest = sk.rest_rotations[forearm]
        # local = rest * own; flexion is the swing of `upper` under local * straight^-1, where
        # `straight` turns the forearm's own axis onto the upper arm's
        straight = rot.rotation_between(lower, upper)
        local = rot.quat_mul(rest, rot.expmap_to_quat(rotations[:, forearm]))
        relative = rot.quat_mul(local, rot.quat_inv(straight))
        eased = rot.soft_limit_swing(relative, upper, limit, knee, steady_axes=True)
        own = rot.quat_mul(rot.quat_inv(rest), rot.quat_mul(eased, straight))
        changed = rot.angle_between_quats(eased, relative) > 1e-12
        rotations[changed, forearm] = rot.expmap_near(own[changed], rotations[changed, forearm])
    return Motion(sk, rotations, motion.root_positions, motion.fps, motion.translations)


def ease_wrists(motion: Motion, knee: float = WRIST_KNEE, limit: float = WRIST_LIMIT) -> Motion:
    """The motion with each hand's bend off the forearm's line (its long axis against the rest
    pose, any direction) eased above `knee` toward `limit` (degrees); the hand's twist is kept."""
    sk = motion.skeleton
    if not _has(motion, [f"{s}Hand" for s in SIDES]):
        return motion
    rotations = motion.rotations.copy()
    for side in SIDES:
        hand = sk.names.index(f"{side}Hand")
        # local = rest * own: the bend is the swing of the hand's long axis under `own`
        own = rot.expmap_to_quat(rotations[:, hand])
        eased = rot.soft_limit_swing(own, HAND_LONG_AXIS, limit, knee, steady_axes=True)
        changed = rot.angle_between_quats(eased, own) > 1e-12
        rotations[changed, hand] = rot.expmap_near(eased[changed], rotations[changed, hand])
    return Motion(sk, rotations, motion.root_positions, motion.fps, motion.translations)


def _body(positions, rotations, names):
    """The capsules per frame: the torso's axis (hips, neck base), the head's middle and the
    chest's forward direction, (T, 3) each; from the neck and head joints where the skeleton has
    them (the whole body, whose head moves on its own), else from the chest's pose."""
    hips = positions[:, names.index("Hips")]
    chest, q = positions[:, names.index("Spine3")], rotations[:, names.index("Spine3")]
    if {"Neck", "Head", "HeadEnd"} <= set(names):
        neck = positions[:, names.index("Neck")]
        head = 0.5 * (positions[:, names.index("Head")] + positions[:, names.index("HeadEnd")])
    else:
        neck, head = chest + rot.quat_apply(q, NECK_FROM_CHEST), chest + rot.quat_apply(q, HEAD_FROM_CHEST)
    return hips, neck, head, rot.quat_apply(q, FORWARD)


def _hand_tips(positions, rotations, names, side):
    """(T, K, 3) the ends of a hand: its fingertips' joints where the skeleton has them (as
    core.motion.measures measures them), else HAND_LENGTH along the hand's long axis."""
    tips = [f"{side}Hand{finger}4" for finger in FINGER_NAMES]
    if set(tips) <= set(names):
        return positions[:, [names.index(t) for t in tips]]
    hand = names.index(f"{side}Hand")
    return (positions[:, hand] + rot.quat_apply(rotations[:, hand], HAND_LENGTH * HAND_LONG_AXIS))[:, None]


def _exit(offset, push, radius):
    """How far (T,) a point at `offset` from the nearest point of a capsule's axis (or a sphere's
    centre) must move along unit `push` to lie `radius` from that point; 0 where it already does.
    (Exact across a capsule's middle; near its ends, the next pass measures again.)"""
    b = (offset * push).sum(-1)
    c = (offset * offset).sum(-1) - radius * radius
    return np.where(c < 0, -b + np.sqrt(np.maximum(b * b - c, 0.0)), 0.0)


def _posed(motion: Motion):
    """fk of only the joints the guard reads (a whole body's legs and most fingers are skipped)."""
    names = motion.skeleton.names
    wanted = [j for j in ["Hips", "Spine3", "Neck", "Head", "HeadEnd"]
              + [f"{s}{j}" for s in SIDES for j in ("Arm", "ForeArm", "Hand")]
              + [f"{s}Hand{f}4" for s in SIDES for f in FINGER_NAMES] if j in names]
    return fk(motion, joints=[names.index(j) for j in wanted])


def penetrations(motion: Motion, side: str, posed=None):
    """(depth (T,) m, push (T, 3) unit world direction, contact (T, 3) the arm's deepest point):
    how far the side's forearm or hand must move along `push` to leave the torso and the head.
    The push points away from the capsule, leaning forward (out of the body's front), so that
    it turns continuously with the pose even when an arm reaches the capsule's axis.
    posed: the motion's (positions, rotations) from _posed, when the caller has them."""
    names = motion.skeleton.names
    positions, rotations = posed or _posed(motion)
    hips, neck, head, forward = _body(positions, rotations, names)
    elbow, wrist = positions[:, names.index(f"{side}ForeArm")], positions[:, names.index(f"{side}Hand")]
    # the arm's segments (the forearm, wrist to each fingertip), all at once against both capsules
    tips = np.moveaxis(_hand_tips(positions, rotations, names, side), 1, 0)
    starts = np.concatenate([elbow[None], np.broadcast_to(wrist, tips.shape)])
    ends = np.concatenate([wrist[None], tips])
    on_torso, on_axis = closest_points(starts, ends, hips, neck)
    on_head, _ = closest_points(starts, ends, head, head)
    points = np.concatenate([on_torso, on_head])
    away = np.concatenate([on_torso - on_axis, on_head - head])
    radius = np.repeat([TORSO_RADIUS, HEAD_RADIUS], len(starts))[:, None]
    lean = away + FORWARD_LEAN * radius[..., None] * forward
    direction = lean / np.maximum(np.linalg.norm(lean, axis=-1, keepdims=True), 1e-9)
    needed = _exit(away, direction, radius)
    deepest, frames = needed.argmax(axis=0), np.arange(len(positions))
    depth = needed[deepest, frames]
    inside = depth > 0
    push = np.where(inside[:, None], direction[deepest, frames], 0.0)
    contact = np.where(inside[:, None], points[deepest, frames], wrist)
    return depth, push, contact


def _cone(values, step):
    """The smallest series >= values (T,) that changes by at most `step` per frame: each peak
    widened into a cone (a dilation by -step |k|)."""
    from scipy.ndimage import grey_dilation

    reach = int(np.ceil(np.max(values) / step)) if len(values) else 0
    return grey_dilation(np.asarray(values, dtype=np.float64), structure=-step * np.abs(np.arange(-reach, reach + 1)),
                         mode="nearest")


def _turned(motion: Motion, turns: dict) -> Motion:
    """The motion with each shoulder (by joint index) turned by its exp-maps (T, 3), given in the
    shoulder's parent frame, before its own rotation; frames without a turn keep their bits."""
    sk, rotations = motion.skeleton, motion.rotations.copy()
    for arm, turn in turns.items():
        near = np.linalg.norm(turn, axis=-1) > 1e-9
        rest = sk.rest_rotations[arm]   # local = rest * own: the turn goes before both
        local = rot.quat_mul(rest, rot.expmap_to_quat(rotations[near, arm]))
        own = rot.quat_mul(rot.quat_inv(rest), rot.quat_mul(rot.expmap_to_quat(turn[near]), local))
        rotations[near, arm] = rot.expmap_near(own, rotations[near, arm])
    return Motion(sk, rotations, motion.root_positions, motion.fps, motion.translations)


def _frame_turns(motion: Motion) -> dict:
    """{shoulder joint: (T, 3)} the turns that take each arm out of the capsules frame by frame
    (no easing yet): a few passes, each resolving what the previous left."""
    sk = motion.skeleton
    turns = {sk.names.index(f"{side}Arm"): np.zeros((motion.num_frames, 3)) for side in SIDES}
    for _ in range(PASSES):
        current = _turned(motion, turns)
        positions, globals_ = posed = _posed(current)
        moved = False
        for side in SIDES:
            depth, push, contact = penetrations(current, side, posed)
            inside = depth > 1e-4
            if not inside.any():
                continue
            moved = True
            arm = sk.names.index(f"{side}Arm")
            lever = contact[inside] - positions[inside, arm]
            axis = np.cross(lever, push[inside])                      # world: turns the contact along push
            size = np.linalg.norm(axis, axis=-1)
            angle = np.minimum((depth[inside] + OVERSHOOT) / np.maximum(size, 1e-6), MAX_TURN)   # |axis| = |lever| sin
            local = rot.quat_apply(rot.quat_inv(globals_[inside, int(sk.parents[arm])]),
                                   axis / np.maximum(size[:, None], 1e-9) * angle[:, None])
            total = rot.quat_to_expmap(rot.quat_mul(rot.expmap_to_quat(local), rot.expmap_to_quat(turns[arm][inside])))
            size = np.linalg.norm(total, axis=-1, keepdims=True)   # all passes together turn at most MAX_TURN
            turns[arm][inside] = total * np.minimum(1.0, MAX_TURN / np.maximum(size, 1e-12))
        if not moved:
            break
    return turns


def _eased(turn, fps: float):
    """A shoulder's turns (T, 3) spread over time: their size widened into cones of TURN_RATE and
    rounded by a Gaussian (never below what a frame needs, bar the rounding), their direction the
    average of the contacts' around (the larger turns weigh more), shorter where they push apart,
    and beyond their reach the nearest contact's; zero far from any contact."""
    size = np.linalg.norm(turn, axis=-1)
    if not size.any():
        return turn
    sigma = EASE_S * fps
    envelope = gaussian_filter1d(_cone(size, TURN_RATE / fps), sigma, mode="nearest")
    # |direction| <= 1: where contacts around push opposite ways the turn shrinks and passes
    # smoothly from one to the other (the next round resolves what it leaves), where a unit axis
    # would flip within a frame at full size
    weights = gaussian_filter1d(size, AXIS_S * fps, mode="nearest")
    direction = gaussian_filter1d(turn, AXIS_S * fps, axis=0, mode="nearest")
    reached = weights > 1e-9 * size.max()
    direction = np.where(reached[:, None], direction / np.maximum(weights, 1e-300)[:, None], _nearest_axes(turn, size))
    return np.where(envelope[:, None] > 1e-7, direction * envelope[:, None], 0.0)


def _nearest_axes(turn, size):
    """(T, 3) unit axis of each frame's turn, or where it has none, of the nearest frame's."""
    from scipy.ndimage import distance_transform_edt

    nearest = distance_transform_edt(size <= 1e-12, return_distances=False, return_indices=True)[0]
    return turn[nearest] / size[nearest][:, None]


def keep_arms_clear(motion: Motion) -> Motion:
    """The motion with both forearms and hands outside the torso and head capsules, each arm
    turned out at the shoulder where it entered one, smoothly over time."""
    joints = ["Hips", "Spine3"] + [f"{s}{j}" for s in SIDES for j in ("Arm", "ForeArm", "Hand")]
    if not _has(motion, joints):
        return motion
    for _ in range(ROUNDS):   # the easing keeps every frame's turn but may bend its axis: check again
        turns = _frame_turns(motion)
        if not any(np.any(t) for t in turns.values()):
            break
        motion = _turned(motion, {arm: _eased(turn, motion.fps) for arm, turn in turns.items()})
    return motion


def guarded(motion: Motion) -> Motion:
    """The guards: elbows and wrists eased, then the arms kept clear of the body."""
    return keep_arms_clear(ease_wrists(ease_elbows(motion)))
