"""Planted feet: analytic two-bone IK for the legs of any skeleton (bpy-free, numpy).

The generators drive the upper body only; a rig's legs, children of its hips, would swing with
every hips rotation. `plant_feet` keeps each ankle where it stood at the first frame (its rest
height, so on the floor) and solves thigh and shin per frame in closed form (law of cosines),
bending the knee the way the rig's rest pose bends it (or forward for straight rest legs). The
foot keeps its rest orientation, flat. The hips keep the model's rotation and vertical motion;
they are lowered only in frames where a leg could not reach its ankle otherwise.
Core convention: y up, metres; works on any `Skeleton` (a BVH one or an `armature_skeleton`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..motion import rotations as rot
from .bone_mapping import canonical
from ..motion.motion import Motion
from ..motion.skeleton import Skeleton, with_ancestors

UP = np.array([0.0, 1.0, 0.0])
# longest hip-ankle distance as a fraction of thigh + shin: a fully straight knee has no bend
# direction and snaps when the hips bob across it
MAX_REACH = 0.995
# how slowly planted feet follow hips that travel (kept root translation), seconds
FOLLOW_SECONDS = 2.0


@dataclass(frozen=True)
class Leg:
    side: str    # "L" | "R"
    thigh: int
    shin: int
    foot: int


def find_legs(skeleton: Skeleton, exclude=()) -> list[Leg]:
    """Thigh -> shin -> foot chains by name (Rigify, Mixamo, ZEGGS/BVH, Bandai, UE conventions),
    the preferred duplicate on generated Rigify rigs (FK controls before ORG-/DEF- bones)."""
    labels = [canonical(n) for n in skeleton.names]
    legs = []
    for side in ("L", "R"):
        chain = []
        for part in ("thigh", "shin", "foot"):
            found = [j for j, (label, _r) in enumerate(labels) if label == f"{side}.{part}"
                     and skeleton.names[j] not in exclude]
            if chain:  # must descend from the previous bone of the chain
                found = [j for j in found if _descends(skeleton, j, chain[-1])]
            if not found:
                break
            chain.append(min(found, key=lambda j: labels[j][1]))
        if len(chain) == 3:
            legs.append(Leg(side, *chain))
    return legs


def _descends(skeleton, j, ancestor):
    while j >= 0:
        j = int(skeleton.parents[j])
        if j == ancestor:
            return True
    return False


def _frame(primary, secondary):
    """Rotation matrices (..., 3, 3) whose columns are primary, the part of secondary
    perpendicular to it and their cross product."""
    x = primary / np.linalg.norm(primary, axis=-1, keepdims=True)
    y = secondary - np.sum(secondary * x, axis=-1, keepdims=True) * x
    y = y / np.maximum(np.linalg.norm(y, axis=-1, keepdims=True), 1e-12)
    return np.stack([x, y, np.cross(x, y)], axis=-1)


def _rest_bend(rest_pos, leg, forward):
    """Direction the knee bends at rest: its offset from the hip-ankle line, else `forward`."""
    hip, knee, ankle = rest_pos[leg.thigh], rest_pos[leg.shin], rest_pos[leg.foot]
    axis = (ankle - hip) / np.linalg.norm(ankle - hip)
    off = (knee - hip) - np.dot(knee - hip, axis) * axis
    length = np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee)
    if np.linalg.norm(off) > 1e-3 * length:
        return off / np.linalg.norm(off)
    return forward - np.dot(forward, axis) * axis


def _forward(rest_pos, legs):
    """The skeleton's rest facing (horizontal): perpendicular to the left-right hip line."""
    sides = {leg.side: leg for leg in legs}
    if "L" in sides and "R" in sides:
        lateral = rest_pos[sides["L"].thigh] - rest_pos[sides["R"].thigh]
        forward = np.cross(lateral, UP)
        if np.linalg.norm(forward) > 1e-9:
            return forward / np.linalg.norm(forward)
    return np.array([0.0, 0.0, 1.0])


def _fk_of(motion, joints):
    """Global positions {joint: (T, 3)} and rotations {joint: (T, 4)} of `joints` and their
    ancestors only: a rig's hundreds of other bones need no FK here (and a (T, J) array of them
    would be 0.9 GB for the ZEGGS skeleton at the 3-hour limit)."""
    skeleton = motion.skeleton
    needed = with_ancestors(skeleton.parents, joints)
    positions, globals_ = {}, {}
    for j in sorted(needed):   # parents first
        local = rot.quat_mul(skeleton.rest_rotations[j][None], rot.expmap_to_quat(motion.rotations[:, j]))
        p = int(skeleton.parents[j])
        if p < 0:
            positions[j], globals_[j] = motion.root_positions, local
            continue
        offset = skeleton.offsets[j][None] if motion.translations is None else motion.translations[:, j]
        positions[j] = positions[p] + rot.quat_apply(globals_[p], offset)
        globals_[j] = rot.quat_mul(globals_[p], local)
    return positions, globals_


def _path(skeleton, top, joint) -> list:
    """Joints from `top` down to `joint` (both included)."""
    path = [joint]
    while path[-1] != top:
        path.append(int(skeleton.parents[path[-1]]))
    return path[::-1]


def _set_chain(motion, path, parent_global, wanted):
    """Set the local rotations along `path` (parents first, below a joint whose global rotation is
    `parent_global`) so that the joints in `wanted` get those global rotations (T, 4); joints in
    between keep their local rotations. Walks the chain instead of the whole skeleton's FK."""
    skeleton = motion.skeleton
    for joint in path:
        rest = skeleton.rest_rotations[joint][None]
        if joint in wanted:
            local = rot.quat_mul(rot.quat_inv(rest), rot.quat_mul(rot.quat_inv(parent_global), wanted[joint]))
            motion.rotations[:, joint] = rot.quat_to_expmap_continuous(local, axis=0)
            parent_global = wanted[joint]
        else:
            parent_global = rot.quat_mul(parent_global, rot.quat_mul(rest, rot.expmap_to_quat(motion.rotations[:, joint])))


def _move_hips(motion, hips, g, delta):
    """Move joint `hips` of `motion` (in place) by `delta` (T, 3) in world space; `g`: global
    rotations of its ancestors (_fk_of)."""
    p = int(motion.skeleton.parents[hips])
    if p < 0:
        motion.root_positions = motion.root_positions + delta
        return
    if motion.translations is None:
        motion.translations = np.repeat(motion.skeleton.offsets[None], motion.num_frames, axis=0)
    motion.translations[:, hips] += rot.quat_apply(rot.quat_inv(g[p]), delta)


def pelvis(skeleton: Skeleton, legs: list[Leg]) -> int:
    """The joint both thighs hang from (their lowest common ancestor): where the body's hips are.
    Usually the hips joint itself; on a generated Rigify rig a bone below its torso control, whose
    pivot lies higher up at the waist."""
    def ancestors(j):
        chain = []
        while j >= 0:
            j = int(skeleton.parents[j])
            chain.append(j)
        return chain
    common = set.intersection(*(set(ancestors(leg.thigh)) for leg in legs))
    return next(j for j in ancestors(legs[0].thigh) if j in common)


def hold_pelvis(motion: Motion, legs: list[Leg], hips: int) -> Motion:
    """A copy of `motion` whose hips joint moves so that the pelvis (`pelvis`) keeps its rest
    horizontal position: hips in place even when the hips control turns about another point."""
    joint = pelvis(motion.skeleton, legs)
    if joint == hips or not legs:
        return motion
    out = motion.copy()
    rest_pos, _rest_q = out.skeleton.rest_globals()
    positions, g = _fk_of(out, [joint])
    shift = positions[joint] - rest_pos[0, joint]
    _move_hips(out, hips, g, -(shift - (shift @ UP)[:, None] * UP))
    return out


def hang_legs(motion: Motion, legs: list[Leg], seconds: float = FOLLOW_SECONDS) -> Motion:
    """Follow Hips: a copy of `motion` whose legs hang under the pelvis (`pelvis`) as at rest
    where the pelvis has its pose averaged over `seconds` (Gaussian sigma), so that they swing
    with every turn of the hips and come straight again within a few seconds. The model's
    standing pelvis pitches about 15 degrees back from the rest pose, as a person's does (real
    thighs undo it): legs kept at rest under it would stand that much askew all the time, and
    the hips ease in from the rig's rest where a strip blends (settle_hips)."""
    if not legs:
        return motion
    from scipy.ndimage import gaussian_filter1d

    out = motion.copy()
    joint = pelvis(out.skeleton, legs)
    _rest_pos, rest_q = out.skeleton.rest_globals()
    _positions, g = _fk_of(out, [joint])
    change = rot.quat_continuity(rot.quat_mul(g[joint], rot.quat_inv(rest_q[0, joint])[None]), axis=0)
    posture = gaussian_filter1d(change, seconds * out.fps, axis=0, mode="nearest")
    posture /= np.linalg.norm(posture, axis=-1, keepdims=True)
    hang = rot.quat_mul(change, rot.quat_inv(posture))
    for leg in legs:
        path = _path(out.skeleton, joint, leg.foot)[1:]
        wanted = {j: rot.quat_mul(hang, rest_q[0, j][None]) for j in (leg.thigh, leg.shin, leg.foot)}
        _set_chain(out, path, g[joint], wanted)
    return out


def settle_hips(motion: Motion, hips: int, frames_in: float, frames_out: float) -> Motion:
    """A copy of `motion` whose hips (rotation and displacement from rest) hold the rest pose over
    the first `frames_in` and last `frames_out` frames and ease into the motion over as many
    frames next to them. Why: an NLA strip that blends in and out mixes every channel with the
    rig's own pose separately, and planted legs are exact only for the hips they were solved for;
    with the hips at rest wherever the strip blends, the legs solved for them are the rest legs
    too, and the blended feet stay where they stand."""
    frames = motion.num_frames
    t = np.arange(frames, dtype=np.float64)
    weight = np.ones(frames)
    for held, since in ((frames_in, t), (frames_out, frames - 1 - t)):
        if held > 0:
            s = np.clip((since - held) / held, 0.0, 1.0)
            weight = np.minimum(weight, s * s * (3 - 2 * s))   # smoothstep
    if weight.min() == 1.0:
        return motion
    out = motion.copy()
    out.rotations[:, hips] *= weight[:, None]   # exp-map scaled: rotation eased from rest
    if int(motion.skeleton.parents[hips]) < 0:
        rest = motion.skeleton.offsets[hips]
        out.root_positions = rest + weight[:, None] * (out.root_positions - rest)
    elif out.translations is not None:
        rest = motion.skeleton.offsets[hips]
        out.translations[:, hips] = rest + weight[:, None] * (out.translations[:, hips] - rest)
    return out


def plant_feet(motion: Motion, legs: list[Leg], hips: int, follow_seconds: float | None = None,
               in_place: bool = False) -> Motion:
    """A copy of `motion` (or `motion` itself, changed, with in_place: no second copy of hours of
    rotations) whose legs keep the ankles where they stood at frame 0 (height of the
    rest pose). `hips` is the joint that carries the body (the mapped hips); it is lowered in
    the frames where a stretched leg could not reach otherwise. follow_seconds: for hips that
    travel (kept root translation), the ankles follow the hips' horizontal path smoothed over
    this many seconds instead (the feet slide slowly under the body, no steps)."""
    if not legs:
        return motion
    skeleton = motion.skeleton
    out = motion if in_place else Motion(skeleton, motion.rotations.copy(), motion.root_positions.copy(), motion.fps,
                                         None if motion.translations is None else motion.translations.copy())
    frames = out.num_frames
    rest_pos, rest_q = skeleton.rest_globals()
    rest_pos, rest_q = rest_pos[0], rest_q[0]
    positions, g = _fk_of(out, [hips] + [leg.thigh for leg in legs])
    forward = _forward(rest_pos, legs)

    # ankle anchors: rest height, horizontally where the hips put the leg at the first frame
    shift = positions[hips][:1] - rest_pos[hips]
    if follow_seconds:
        from scipy.ndimage import gaussian_filter1d

        shift = gaussian_filter1d(positions[hips] - rest_pos[hips], follow_seconds * motion.fps,
                                  axis=0, mode="nearest")
    shift = shift - (shift @ UP)[:, None] * UP
    anchors = {leg: rest_pos[leg.foot][None] + shift for leg in legs}
    lengths = {leg: (np.linalg.norm(rest_pos[leg.shin] - rest_pos[leg.thigh]),
                     np.linalg.norm(rest_pos[leg.foot] - rest_pos[leg.shin])) for leg in legs}

    # lower the hips where a leg would have to stretch beyond MAX_REACH
    drop = np.zeros(frames)
    for leg in legs:
        reach = MAX_REACH * sum(lengths[leg])
        r = positions[leg.thigh] - anchors[leg]
        vertical = r @ UP
        horizontal = np.linalg.norm(r - vertical[:, None] * UP, axis=-1)
        allowed = np.sqrt(np.maximum(reach ** 2 - horizontal ** 2, 0.0))
        drop = np.maximum(drop, vertical - allowed)
    if drop.max() > 0:
        _move_hips(out, hips, g, -drop[:, None] * UP)
        # the legs hang from the hips: all lowered
        positions = {j: p - drop[:, None] * UP for j, p in positions.items()}

    for leg in legs:
        thigh_len, shin_len = lengths[leg]
        pelvis = int(skeleton.parents[leg.thigh])
        pelvis_delta = rot.quat_mul(g[pelvis], rot.quat_inv(rest_q[pelvis])[None])
        bend_rest = _rest_bend(rest_pos, leg, forward)
        bend = rot.quat_apply(pelvis_delta, bend_rest[None])   # the knee turns with the hips

        hip = positions[leg.thigh]
        to_ankle = anchors[leg] - hip
        d = np.clip(np.linalg.norm(to_ankle, axis=-1), abs(thigh_len - shin_len) + 1e-6,
                    thigh_len + shin_len - 1e-6)
        axis = to_ankle / np.linalg.norm(to_ankle, axis=-1, keepdims=True)
        along = (thigh_len ** 2 - shin_len ** 2 + d ** 2) / (2 * d)
        radius = np.sqrt(np.maximum(thigh_len ** 2 - along ** 2, 0.0))
        side = bend - np.sum(bend * axis, axis=-1, keepdims=True) * axis
        side = side / np.maximum(np.linalg.norm(side, axis=-1, keepdims=True), 1e-12)
        knee = hip + along[:, None] * axis + radius[:, None] * side
        ankle = hip + d[:, None] * axis

        wanted = {leg.foot: np.tile(rest_q[leg.foot], (frames, 1))}   # flat, as at rest
        for joint, head, tail, rest_head, rest_tail in (
                (leg.thigh, hip, knee, rest_pos[leg.thigh], rest_pos[leg.shin]),
                (leg.shin, knee, ankle, rest_pos[leg.shin], rest_pos[leg.foot])):
            rest_frame = _frame(rest_tail - rest_head, bend_rest)
            frame = _frame(tail - head, bend)
            wanted[joint] = rot.quat_mul(rot.matrix_to_quat(frame @ rest_frame.T[None]), rest_q[joint][None])
        _set_chain(out, _path(skeleton, leg.thigh, leg.foot), g[pelvis], wanted)
    return out
