"""A body that cannot break: the generated arms kept inside what an arm can do.

Two guards on a Motion with the generators' 9 joints (ZEGGS names), applied by the pipeline to
every take before the body model adds the rest:
- the elbow's flexion is eased smoothly (tanh, continuous in value and slope) above ELBOW_KNEE
  toward core.motion.limits.TARGETS.elbow_flexion, which it never reaches;
- the forearms and hands are kept out of a body of capsules built from the skeleton (the torso:
  the chest's axis from the hips to the neck's base; the head: a sphere about its middle). Where
  an arm enters one, the shoulder turns it out; the turn is spread over the frames around the
  contact (a running maximum, then a Gaussian), so it eases in and out with no pop.
Frames far from any break (beyond the ease's reach) stay exactly as they were. Motions without
those joints pass unchanged.
"""
from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d, maximum_filter1d

from ..motion import rotations as rot
from ..motion.limits import TARGETS
from ..motion.measures import HEAD_FROM_CHEST, NECK_FROM_CHEST, SIDES, closest_points
from ..motion.motion import Motion
from ..motion.skeleton import fk

ELBOW_KNEE = 130.0     # degrees: real elbows reach 118-143 while gesturing; below this, untouched
# The capsules' radii: the targets' distances (core.motion.limits.TARGETS) plus room for what comes
# after the guard (the body model's head motion, 1.5-1.8 cm rms; another rig's proportions).
TORSO_RADIUS = TARGETS.chest_clearance + 0.03
HEAD_RADIUS = TARGETS.head_clearance + 0.03
HAND_LENGTH = 0.18     # m: the wrist to the fingertips of the ZEGGS hand, along its long axis
HAND_LONG_AXIS = np.array([0.0, 1.0, 0.0])
EASE_S = 0.25          # s: the turn out of a contact starts and ends this far from it (Gaussian sigma)
MAX_TURN = np.radians(45.0)
FORWARD = np.array([0.0, 0.0, 1.0])   # the chest's front (the skeleton faces +z)
FORWARD_LEAN = 0.5     # of the radius: how much a push leans out of the body's front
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
        straight = _turn(lower, upper)
        local = rot.quat_mul(rest, rot.expmap_to_quat(rotations[:, forearm]))
        relative = rot.quat_mul(local, rot.quat_inv(straight))
        eased = rot.soft_limit_swing(relative, upper, limit, knee)
        own = rot.quat_mul(rot.quat_inv(rest), rot.quat_mul(eased, straight))
        changed = rot.angle_between_quats(eased, relative) > 1e-12
        rotations[changed, forearm] = rot.expmap_near(own[changed], rotations[changed, forearm])
    return Motion(sk, rotations, motion.root_positions, motion.fps, motion.translations)


def _turn(a, b):
    """The shortest rotation (4,) xyzw taking unit vector a onto unit vector b."""
    axis = np.cross(a, b)
    sin, cos = np.linalg.norm(axis), float(np.dot(a, b))
    if sin < 1e-12:
        if cos > 0:
            return np.array([0.0, 0.0, 0.0, 1.0])
        other = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return rot.expmap_to_quat(other / np.linalg.norm(other) * np.pi)
    return rot.expmap_to_quat(axis / sin * np.arctan2(sin, cos))


def _body(positions, rotations, names):
    """The capsules per frame: the torso's axis (hips, neck base), the head's middle and the
    chest's forward direction, (T, 3) each."""
    hips = positions[:, names.index("Hips")]
    chest, q = positions[:, names.index("Spine3")], rotations[:, names.index("Spine3")]
    return (hips, chest + rot.quat_apply(q, NECK_FROM_CHEST), chest + rot.quat_apply(q, HEAD_FROM_CHEST),
            rot.quat_apply(q, FORWARD))


def _exit(offset, push, radius, axis=None):
    """How far (T,) a point at `offset` from a sphere's centre (or a capsule's axis, unit `axis`)
    must move along unit `push` to lie `radius` from it; 0 where it already does."""
    if axis is not None:   # only the components across the axis count
        offset = offset - (offset * axis).sum(-1, keepdims=True) * axis
        push = push - (push * axis).sum(-1, keepdims=True) * axis
    a = np.maximum((push * push).sum(-1), 1e-9)
    b = (offset * push).sum(-1)
    c = (offset * offset).sum(-1) - radius * radius
    distance = (-b + np.sqrt(np.maximum(b * b - a * c, 0.0))) / a
    return np.where(c < 0, distance, 0.0)


def penetrations(motion: Motion, side: str):
    """(depth (T,) m, push (T, 3) unit world direction, contact (T, 3) the arm's deepest point):
    how far the side's forearm or hand must move along `push` to leave the torso and the head.
    The push points away from the capsule, leaning forward (out of the body's front), so that
    it turns continuously with the pose even when an arm reaches the capsule's axis."""
    names = motion.skeleton.names
    positions, rotations = fk(motion)
    hips, neck, head, forward = _body(positions, rotations, names)
    elbow, wrist = positions[:, names.index(f"{side}ForeArm")], positions[:, names.index(f"{side}Hand")]
    tip = wrist + rot.quat_apply(rotations[:, names.index(f"{side}Hand")], HAND_LENGTH * HAND_LONG_AXIS)
    spine = (neck - hips) / np.linalg.norm(neck - hips, axis=-1, keepdims=True)
    candidates = []
    for start, end in ((elbow, wrist), (wrist, tip)):        # the arm's segments against the torso
        on_arm, on_axis = closest_points(start, end, hips, neck)
        candidates.append((on_arm, on_arm - on_axis, TORSO_RADIUS, spine))
    on_hand, _ = closest_points(wrist, tip, head, head)      # the hand against the head
    candidates.append((on_hand, on_hand - head, HEAD_RADIUS, None))
    depth = np.zeros(len(positions))
    push = np.zeros((len(positions), 3))
    contact = wrist.copy()
    for point, away, radius, axis in candidates:
        lean = away + FORWARD_LEAN * radius * forward
        direction = lean / np.maximum(np.linalg.norm(lean, axis=-1, keepdims=True), 1e-9)
        needed = _exit(away, direction, radius, axis)
        deeper = needed > depth
        depth = np.where(deeper, needed, depth)
        push[deeper] = direction[deeper]
        contact[deeper] = point[deeper]
    return depth, push, contact


def keep_arms_clear(motion: Motion) -> Motion:
    """The motion with both forearms and hands outside the torso and head capsules, each arm
    turned out at the shoulder where it entered one, smoothly over time."""
    joints = ["Hips", "Spine3"] + [f"{s}{j}" for s in SIDES for j in ("Arm", "ForeArm", "Hand")]
    if not _has(motion, joints):
        return motion
    sk = motion.skeleton
    sigma = EASE_S * motion.fps
    for _ in range(PASSES):
        turned = False
        rotations = motion.rotations.copy()
        positions, globals_ = fk(motion)
        for side in SIDES:
            depth, push, contact = penetrations(motion, side)
            if not (depth > 1e-4).any():
                continue
            turned = True
            arm = sk.names.index(f"{side}Arm")
            lever = contact - positions[:, arm]
            axis = np.cross(lever, push)                              # world: turns the contact along push
            size = np.linalg.norm(axis, axis=-1)
            angle = np.minimum(depth / np.maximum(size, 1e-6), MAX_TURN)   # |axis| = |lever| sin: moves by depth
            axis = axis / np.maximum(size[:, None], 1e-9)
            # in the shoulder's parent frame, where a local rotation applies it
            parent = globals_[:, int(sk.parents[arm])]
            local_axis = rot.quat_apply(rot.quat_inv(parent), axis)
            wide = 2 * int(np.ceil(sigma)) + 1
            envelope = gaussian_filter1d(maximum_filter1d(angle, wide, mode="nearest"), sigma, mode="nearest")
            weights = gaussian_filter1d(maximum_filter1d(angle, wide, mode="nearest")[:, None] * local_axis,
                                        sigma, axis=0, mode="nearest")
            direction = weights / np.maximum(np.linalg.norm(weights, axis=-1, keepdims=True), 1e-12)
            near = envelope > 1e-7   # beyond the Gaussian's reach the frames keep their bits
            correction = rot.expmap_to_quat(direction[near] * envelope[near, None])
            rest = sk.rest_rotations[arm]   # local = rest * own: the correction goes before both
            local = rot.quat_mul(rest, rot.expmap_to_quat(rotations[near, arm]))
            rotations[near, arm] = rot.expmap_near(rot.quat_mul(rot.quat_inv(rest), rot.quat_mul(correction, local)),
                                                   rotations[near, arm])
        if not turned:
            break
        motion = Motion(sk, rotations, motion.root_positions, motion.fps, motion.translations)
    return motion


def guarded(motion: Motion) -> Motion:
    """Both guards: elbows eased, then the arms kept clear of the body."""
    return keep_arms_clear(ease_elbows(motion))
