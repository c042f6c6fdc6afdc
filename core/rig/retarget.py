"""Rotation transfer between skeletons with different rest poses (bpy-free, numpy).

The one implementation used by the add-on (model -> armature, Action -> model for style
references) and by the CLI (`--style REF.bvh` on another skeleton).

Method (world-delta transfer, all in core's y-up world):
    D_i(t)   = G_src,i(t) . S_src,i^-1           source joint i's rotation away from its rest
    G_tgt,j  = D_i(t) . C_j . S_tgt,j            target joint j (mapped from i) in the world
    local_j  = rest_j^-1 . G_tgt,parent^-1 . G_tgt,j
`S` are rest globals, `C_j` the minimal rotation that turns the target's rest bone direction
(towards its mapped children) onto the source's, so that T-pose and A-pose rigs agree.
Unmapped target joints keep their rest. Blender armatures come as ordinary core Skeletons
(the add-on's `gesture_addon.rig_channels.armature_skeleton`).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .bone_mapping import auto_map, side_of
from .legs import find_legs, pelvis as pelvis_joint
from ..errors import RetargetError
from ..motion import rotations as rot
from ..motion.motion import Motion
from ..motion.skeleton import Skeleton, fk, with_ancestors


# --- the transfer -----------------------------------------------------------------------------

def _rest_globals(skeleton: Skeleton):
    """Rest positions and rotations (J, 3), (J, 4)."""
    positions, quats = skeleton.rest_globals()
    return positions[0], quats[0]


def _descendant_map(skeleton: Skeleton, mapped: set):
    """For each joint the nearest mapped descendants (first mapped joint down every branch)."""
    children = [[] for _ in range(skeleton.num_joints)]
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            children[p].append(j)
    result = {}
    for j in range(skeleton.num_joints):
        found, stack = [], list(children[j])
        while stack:
            c = stack.pop()
            if c in mapped:
                found.append(c)
            else:
                stack.extend(children[c])
        result[j] = found
    return result


def resolve_mapping(source: Skeleton, target: Skeleton, mapping=None) -> dict:
    """{source_index: target_index} from a {source_name: target_name} mapping (auto when None)."""
    if mapping is None:
        mapping = auto_map(source.names, source.parents, target.names, target.parents)
    pairs = {}
    for s_name, t_name in mapping.items():
        if not s_name or not t_name:
            continue
        if s_name not in source.names or t_name not in target.names:
            continue
        pairs[source.names.index(s_name)] = target.names.index(t_name)
    if not pairs:
        raise RetargetError(
            "no joints could be mapped between the skeletons "
            f"({', '.join(source.names[:5])}, ... -> {', '.join(target.names[:5])}, ...). "
            "Name the bones after a common convention (Mixamo, Rigify, BVH/ZEGGS, UE) or "
            "fill in the bone mapping by hand.")
    return pairs


def _chain_descendants(skeleton: Skeleton, kids: list) -> list:
    """The descendants that continue a joint's chain: on a midline joint with both midline and
    sided descendants (hips -> spine and thighs, chest -> neck and shoulders) the midline ones.
    The mean towards the shoulders would tilt a rig's chest by however far its shoulders sit
    forward of its neck (15 degrees on the Rigify meta-rig), and the hips' mean towards spine and
    thighs is nearly zero."""
    midline = [k for k in kids if not side_of(skeleton.names[k])]
    return midline if midline and len(midline) < len(kids) else kids


def _aim_targets(source: Skeleton, target: Skeleton, pairs: dict) -> dict:
    """{source_index: mapped descendants its bone points at} for mapped joints that have any.
    A descendant whose target joint sits where the next one does (a zero-length bone, such as the
    Xia BVH's Spine1 under its Neck) is replaced by that next one: the target joint is both."""
    below = _descendant_map(source, set(pairs))
    tgt_pos, _ = _rest_globals(target)
    size = max(float(np.ptp(tgt_pos[:, 1])), 1e-9)
    result = {}
    for i in pairs:
        kids = []
        for k in _chain_descendants(source, below[i]):
            while True:
                nxt = _chain_descendants(source, below[k])
                if len(nxt) != 1 or np.linalg.norm(tgt_pos[pairs[nxt[0]]] - tgt_pos[pairs[k]]) > 1e-4 * size:
                    break
                k = nxt[0]
            kids.append(k)
        if kids:
            result[i] = kids
    return result


def _pelvis_frame(positions, joint, left, right, top):
    """(3, 3) columns: across the hips (right -> left hip joint), up to the top of the torso
    (orthogonal to the first), and their cross product."""
    across = positions[left] - positions[right]
    across /= np.linalg.norm(across)
    up = positions[top] - positions[joint]
    up = up - np.dot(up, across) * across
    up /= np.linalg.norm(up)
    return np.stack([across, up, np.cross(across, up)], axis=1)


def _pelvis(source: Skeleton, target: Skeleton, pairs: dict):
    """(source joint, C) when the source's root joint is a pelvis (both legs hang below it)
    mapped onto a joint both of the target's legs hang below, else None. A pelvis bone's own
    direction says nothing shared by skeletons (the Rigify meta-rig's points 14 degrees forward
    along the lumbar curve, the ZEGGS Hips -> Spine offset 13 degrees back), so aiming it, as the
    other bones are, tipped the pelvis and whatever hangs from it by their difference: the rest
    poses are aligned by the pelvis's frame instead (across the hip joints, up to the torso's
    topmost mapped joint)."""
    if 0 not in pairs:
        return None
    j = pairs[0]
    thighs = []
    for skeleton, joint in ((source, 0), (target, j)):
        legs = [leg for leg in find_legs(skeleton) if _descends_from(skeleton, leg.thigh, joint)]
        # the joint the thighs hang from (a generated Rigify rig's hips control turns about the
        # waist above it: its torso's lean depends on that pivot, which the aim gets right)
        if {leg.side for leg in legs} != {"L", "R"} or pelvis_joint(skeleton, legs) != joint:
            return None
        thighs.append({leg.side: leg.thigh for leg in legs})
    torso = [i for i in pairs if i != 0 and not side_of(source.names[i]) and _descends_from(source, i, 0)]
    if not torso:
        return None
    src_pos, _ = _rest_globals(source)
    tgt_pos, _ = _rest_globals(target)
    top = max(torso, key=lambda i: np.linalg.norm(src_pos[i] - src_pos[0]))
    frame_src = _pelvis_frame(src_pos, 0, thighs[0]["L"], thighs[0]["R"], top)
    frame_tgt = _pelvis_frame(tgt_pos, j, thighs[1]["L"], thighs[1]["R"], pairs[top])
    return 0, rot.matrix_to_quat(frame_src @ frame_tgt.T)


def _descends_from(skeleton: Skeleton, joint: int, ancestor: int) -> bool:
    while joint >= 0:
        joint = int(skeleton.parents[joint])
        if joint == ancestor:
            return True
    return False


def rest_alignment(source: Skeleton, target: Skeleton, pairs: dict) -> dict:
    """{target_index: C_j (xyzw)} aligning target rest bone directions with the source's (a
    pelvis by its frame, `_pelvis`)."""
    src_pos, _ = _rest_globals(source)
    tgt_pos, _ = _rest_globals(target)
    aims = _aim_targets(source, target, pairs)
    pelvis = _pelvis(source, target, pairs)
    result = {}
    for i in sorted(pairs):  # parents first
        j = pairs[i]
        if pelvis is not None and i == pelvis[0]:
            result[j] = pelvis[1]
            continue
        kids = aims.get(i)
        if kids:
            u = np.mean([src_pos[k] for k in kids], axis=0) - src_pos[i]
            v = np.mean([tgt_pos[pairs[k]] for k in kids], axis=0) - tgt_pos[j]
            if np.linalg.norm(u) > 1e-9 and np.linalg.norm(v) > 1e-9:
                result[j] = rot.rotation_between(v, u)
                continue
        # a leaf (hand, head): follow the alignment of the nearest mapped ancestor
        p = int(source.parents[i])
        while p >= 0 and p not in pairs:
            p = int(source.parents[p])
        result[j] = result.get(pairs[p], np.array([0.0, 0.0, 0.0, 1.0])) if p >= 0 else np.array([0.0, 0.0, 0.0, 1.0])
    return result


def _rotations_between(v, u):
    """Minimal rotations (T, 4) taking directions v (T, 3) onto u (T, 3); never near opposite here."""
    v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)
    u = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-12)
    q = np.concatenate([np.cross(v, u), 1.0 + np.sum(v * u, axis=-1, keepdims=True)], axis=-1)
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)


def _scale_ratio(source: Skeleton, target: Skeleton, pairs: dict) -> float:
    src_pos, _ = _rest_globals(source)
    tgt_pos, _ = _rest_globals(target)
    i0 = min(pairs)
    ratios = []
    for i, j in pairs.items():
        if i == i0:
            continue
        ds = np.linalg.norm(src_pos[i] - src_pos[i0])
        dt = np.linalg.norm(tgt_pos[j] - tgt_pos[pairs[i0]])
        if ds > 1e-9 and dt > 1e-9:
            ratios.append(dt / ds)
    return float(np.median(ratios)) if ratios else 1.0


def _midline_reach(source: Skeleton, target: Skeleton, pairs: dict, i_root: int, j_anchor: int) -> dict:
    """{midline source joint aiming at midline descendants: target/source rest distance of each
    of those descendants from the root (source) and the anchor (target)}."""
    src_pos, _ = _rest_globals(source)
    tgt_pos, _ = _rest_globals(target)
    if side_of(source.names[i_root]):
        return {}
    result = {}
    for i, kids in _aim_targets(source, target, pairs).items():
        if side_of(source.names[i]) or any(side_of(source.names[k]) for k in kids):
            continue
        ds = np.array([np.linalg.norm(src_pos[k] - src_pos[i_root]) for k in kids])
        dt = np.array([np.linalg.norm(tgt_pos[pairs[k]] - tgt_pos[j_anchor]) for k in kids])
        if (ds > 1e-9).all() and (dt > 1e-9).all():
            result[i] = dt / ds
    return result


class LocalTransfer(NamedTuple):
    """retarget_motion's result before its exp-maps: the moved target joints' local rotations."""
    moved: list                   # target joints the transfer rotates
    local: np.ndarray             # (T, len(moved), 4) their local rotations, xyzw
    root_positions: np.ndarray    # (T, 3)
    translations: np.ndarray | None   # (T, Jt, 3) or None: rest offsets

    def motion(self, target: Skeleton, fps: float) -> Motion:
        """The Motion on `target`: the unmoved joints at rest, exp-maps continuous in time."""
        rotations = np.zeros((len(self.local), target.num_joints, 3))
        rotations[:, self.moved] = rot.quat_to_expmap_continuous(self.local, axis=0)
        return Motion(target, rotations, self.root_positions, float(fps), self.translations)


def retarget_motion(source_motion: Motion, target_skeleton: Skeleton, mapping=None, *,
                    align_rest: bool = True, root_motion: bool | str = True, anchor: str | None = None) -> Motion:
    """Transfer `source_motion` onto `target_skeleton` (same fps and frame count).

    mapping: {source_joint_name: target_joint_name}; None = `bone_mapping.auto_map`.
    align_rest: correct differing rest poses (T-pose vs A-pose) by bone direction.
    root_motion: move the target joint mapped from the source's topmost mapped joint by the
    source root's displacement since frame 0, scaled by the ratio of the skeletons' sizes;
    "vertical" keeps only its vertical part, False keeps it in place. The target's joint 0 (or
    the mapped root's local offset, through `translations`) carries the displacement.
    anchor: the target joint that stands where the source's topmost mapped joint does when the
    torso's lean is matched (default: the one mapped from it; Upper Body maps the source hips
    onto a spine bone and anchors at the rig's unmoved hips).
    """
    transferred = retarget_locals(source_motion, target_skeleton, mapping, align_rest=align_rest,
                                  root_motion=root_motion, anchor=anchor)
    return transferred.motion(target_skeleton, source_motion.fps)


def retarget_locals(source_motion: Motion, target_skeleton: Skeleton, mapping=None, *, align_rest: bool = True,
                    root_motion: bool | str = True, anchor: str | None = None) -> LocalTransfer:
    """retarget_motion without its last step, the exp-maps (a third of its time): the moved
    joints' local quaternions, for callers that want rotations as quaternions anyway."""
    source = source_motion.skeleton
    target = target_skeleton
    pairs = resolve_mapping(source, target, mapping)
    frames = source_motion.num_frames
    (src_rest_pos, s_src, s_tgt, tgt_rest_pos, align, aims, aim_rest, target_from_source, i_root, j_anchor,
     midline, order, slot, placed, depth, corrected, j_root, chained, src_read) = _transfer_plan(
        source, target, pairs, align_rest, anchor, source_motion.translations is None)
    # (T, Js, 3), (T, Js, 4) x 2: world poses of the source joints read below (NaN elsewhere)
    src_pos_t, g_src, local_src = fk(source_motion, with_locals=True, joints=src_read)

    def _aim_correction(i, j, delta, g_j):
        """Rotation (T, 4) that points target joint j where source joint i's mapped descendants
        are in each frame. Source joints the target lacks (ZEGGS Spine, Spine1 on a three-bone
        spine) bend the chain, so i's rotation alone would not put them there. Midline joints
        aim from their own position at the point in the source's direction from the mapped root
        at the target's own distance, so that torsos of other proportions lean as the source's
        does (errors do not add up along the spine); the limbs keep the source's bone directions."""
        kids = aims[i]
        if i in midline:
            goal = tgt_pos[:, slot[j_anchor]] + np.mean(
                midline[i][None, :, None] * (src_pos_t[:, kids] - src_pos_t[:, i_root, None]), axis=1)
            want = goal - tgt_pos[:, slot[j]]
            v = np.mean(tgt_rest_pos[[pairs[k] for k in kids]], axis=0) - tgt_rest_pos[j]
            have = rot.quat_apply(rot.quat_mul(g_j, rot.quat_inv(s_tgt[j])[None]), v[None])
        else:
            want = np.mean(src_pos_t[:, kids], axis=1) - src_pos_t[:, i]
            have = rot.quat_apply(delta, aim_rest[i][None])
        return _rotations_between(have, want)

    identity = np.array([0.0, 0.0, 0.0, 1.0])
    g_tgt = np.zeros((frames, len(order), 4))
    tgt_pos = np.zeros((frames, len(order), 3))
    moved = sorted(target_from_source)
    local = np.zeros((frames, len(moved), 4))
    for level in sorted(set(depth.values())):
        js = [j for j in order if depth[j] == level and j not in chained]
        if not js:
            continue
        cols = [slot[j] for j in js]
        parents = [int(target.parents[j]) for j in js]
        placed_here = [k for k, j in enumerate(js) if j in placed]
        if parents[0] < 0:   # the root level: the joints have no parent (level 0 only)
            tgt_pos[:, cols] = target.offsets[js]
            parent_global = np.broadcast_to(identity, (frames, len(js), 4))
        else:
            parent_global = g_tgt[:, [slot[p] for p in parents]]
            if placed_here:
                tgt_pos[:, [cols[k] for k in placed_here]] = tgt_pos[:, [slot[parents[k]] for k in placed_here]] + \
                    rot.quat_apply(parent_global[:, placed_here], target.offsets[[js[k] for k in placed_here]][None])
        mapped = [k for k, j in enumerate(js) if j in target_from_source]
        rest = [k for k, j in enumerate(js) if j not in target_from_source]
        if mapped:
            jm = [js[k] for k in mapped]
            im = [target_from_source[j] for j in jm]
            c = np.array([align.get(j, identity) for j in jm])
            # G_tgt = D C S_tgt with D = G_src S_src^-1: the constants first, one product per frame
            g = rot.quat_mul(g_src[:, im], rot.quat_mul(rot.quat_inv(s_src[im]), rot.quat_mul(c, s_tgt[jm]))[None])
            for k, (i, j) in enumerate(zip(im, jm)):
                if i in corrected:
                    delta = rot.quat_mul(g_src[:, i], rot.quat_inv(s_src[i])[None])
                    g[:, k] = rot.quat_mul(_aim_correction(i, j, delta, g[:, k]), g[:, k])
            g_tgt[:, [slot[j] for j in jm]] = g
            local[:, [moved.index(j) for j in jm]] = rot.quat_mul(
                rot.quat_inv(target.rest_rotations[jm])[None], rot.quat_mul(rot.quat_inv(parent_global[:, mapped]), g))
        if rest:
            ju = [js[k] for k in rest]
            g_tgt[:, [slot[j] for j in ju]] = rot.quat_mul(parent_global[:, rest], target.rest_rotations[ju][None])
    shortcut = [j for j in moved if j in chained]
    if shortcut:
        # local_j = rest_j^-1 . G_tgt,parent^-1 . G_tgt,j with G_tgt = G_src K (not aimed) and the
        # parent's mapped source joint one up the source: (K_p R rest_j)^-1 . L_src,i . K_j, R
        # the rest rotations of the unmapped joints in between (a palm bone), L_src the source's
        # local rotation: one constant linear map per frame instead of the chain's world rotations
        def k_of(js):   # G_tgt,j = G_src,i K_j
            return rot.quat_mul(rot.quat_inv(s_src[[target_from_source[j] for j in js]]),
                                rot.quat_mul(np.array([align.get(j, identity) for j in js]), s_tgt[js]))
        above = rot.quat_mul(np.array([chained[j][1] for j in shortcut]), target.rest_rotations[shortcut])
        before = rot.quat_inv(rot.quat_mul(k_of([chained[j][0] for j in shortcut]), above))
        local[:, [moved.index(j) for j in shortcut]] = rot.quat_sandwich(
            before, local_src[:, [target_from_source[j] for j in shortcut]], k_of(shortcut))
    root_positions = np.repeat(tgt_rest_pos[None, 0], frames, axis=0)
    translations = None
    if root_motion:
        src_positions = src_pos_t[:, i_root]
        displacement = (src_positions - src_positions[:1]) * _scale_ratio(source, target, pairs)
        if root_motion == "vertical":   # in place, but the hips still rise and sink
            displacement[:, [0, 2]] = 0.0
        if j_root == 0:
            root_positions = root_positions + displacement
        else:
            p = int(target.parents[j_root])
            translations = np.repeat(target.offsets[None], frames, axis=0)
            translations[:, j_root] += rot.quat_apply(rot.quat_inv(g_tgt[:, slot[p]]), displacement)
    return LocalTransfer(moved, local, root_positions, translations)


class TransferPlan(NamedTuple):
    """What retarget_motion needs of the two rest poses and the mapping alone (_transfer_plan)."""
    src_rest_pos: np.ndarray      # (Js, 3) source rest positions
    s_src: np.ndarray             # (Js, 4) source rest world rotations
    s_tgt: np.ndarray             # (Jt, 4) target rest world rotations
    tgt_rest_pos: np.ndarray      # (Jt, 3) target rest positions
    align: dict                   # target joint -> rest alignment rotation (4,)
    aims: dict                    # source joint -> its mapped descendants the target joint aims at
    aim_rest: dict                # source joint -> rest direction to those descendants
    target_from_source: dict      # target joint -> mapped source joint
    i_root: int                   # topmost mapped source joint
    j_anchor: int                 # target joint the midline aims are measured from
    midline: dict                 # source joint -> reach factors of the spine's aims
    order: list                   # the target joints the transfer fills, parents first
    slot: dict                    # target joint -> its column in the transfer's arrays
    placed: set                   # target joints whose positions an aim reads
    depth: dict                   # target joint -> hierarchy level
    corrected: set                # the aimed source joints
    j_root: int                   # target joint of i_root
    chained: dict                 # _chained_joints
    src_read: list                # source joints whose world pose the transfer reads


_PLANS = {}   # the last few transfers' rest-pose plans (_transfer_plan)


def _transfer_plan(source, target, pairs: dict, align_rest: bool, anchor, rigid_ok: bool) -> TransferPlan:
    """What retarget_motion needs of the two rest poses and the mapping alone (alignments, aims,
    the target joints it fills and in which order): kept for the last few, since every take of
    a Generate and every Generate on the same rig asks for the same (a rig of hundreds of bones
    took several ms each time). rigid_ok: the source has no per-frame offsets."""
    key = (source.rest_key(), target.rest_key(), tuple(sorted(pairs.items())), align_rest, anchor, rigid_ok)
    if key not in _PLANS:
        if len(_PLANS) >= 8:
            _PLANS.pop(next(iter(_PLANS)))
        _PLANS[key] = _make_plan(source, target, pairs, align_rest, anchor, rigid_ok)
    return _PLANS[key]


def _make_plan(source, target, pairs, align_rest, anchor, rigid_ok):
    """_transfer_plan's work."""
    src_rest_pos, s_src = _rest_globals(source)
    _, s_tgt = _rest_globals(target)
    align = rest_alignment(source, target, pairs) if align_rest else {}
    aims = _aim_targets(source, target, pairs)
    if align_rest and _pelvis(source, target, pairs) is not None:
        del aims[0]     # a pelvis turns as the source's does, aligned by its frame
    aim_rest = {i: np.mean(src_rest_pos[kids], axis=0) - src_rest_pos[i] for i, kids in aims.items()}
    target_from_source = {j: i for i, j in pairs.items()}

    tgt_rest_pos, _ = _rest_globals(target)
    i_root = min(pairs)                       # topmost mapped source joint (parents come first)
    j_anchor = pairs[i_root] if anchor is None else target.index(anchor)
    midline = _midline_reach(source, target, pairs, i_root, j_anchor)
    # a limb joint whose mapped descendants are its own children at fixed offsets needs no aim:
    # its rotation alone puts them where they are (the finger chains, forearm -> hand)
    rigid = {i: rigid_ok and all(int(source.parents[k]) == i for k in kids)
             for i, kids in aims.items()}
    # only mapped joints and their ancestors matter: a rig's other bones (face, palm, twist
    # helpers) keep their rest and take no part in the transfer
    needed = with_ancestors(target.parents, list(target_from_source) + [j_anchor])
    # arrays over the needed joints only (slot[j]: joint j's column), filled a hierarchy level at
    # a time: the joints of one depth (the fingers of both hands, say) in one batch of the same
    # per-element arithmetic as joint by joint
    order = sorted(needed)
    slot = {j: k for k, j in enumerate(order)}
    # positions only where an aim reads them (the midline joints, the anchor) and above
    placed = with_ancestors(target.parents, [pairs[i] for i in midline] + [j_anchor])
    depth = {}
    for j in order:
        depth[j] = depth[int(target.parents[j])] + 1 if target.parents[j] >= 0 else 0
    # the source joints whose target joints are aimed (_aim_correction)
    corrected = {i for i in pairs if align_rest and i in aims and (i in midline or not rigid.get(i))}
    j_root = pairs[i_root]
    chained = _chained_joints(source, target, target_from_source, order, corrected,
                              placed | {int(target.parents[j_root])})
    # the source's world poses retarget_motion reads: the mapped joints not chained, the aimed
    # ones and what they aim at, the root (chained joints take the source's local rotations)
    src_read = {target_from_source[j] for j in order if j in target_from_source and j not in chained}
    src_read |= {i_root} | corrected | {k for i in corrected for k in aims[i]}
    return TransferPlan(src_rest_pos, s_src, s_tgt, tgt_rest_pos, align, aims, aim_rest, target_from_source, i_root,
                        j_anchor, midline, order, slot, placed, depth, corrected, j_root, chained, sorted(src_read))


def _chained_joints(source, target, target_from_source: dict, order: list, corrected: set, read: set) -> dict:
    """The joints of `order` (target joints the transfer needs) whose world rotations nothing
    reads, so that retarget_motion gets the mapped ones' local rotations from the source's own
    local ones (a finger bone: its parent's mapped source joint is its own's source parent, and
    neither is aimed): {mapped joint: (its mapped target ancestor, product (4,) of the rest
    rotations of the unmapped joints in between)}, {unmapped joint: None}. `corrected`: the
    aimed source joints; `read`: target joints whose world rotation or position is used."""
    identity = np.array([0.0, 0.0, 0.0, 1.0])
    links = {}
    for j, i in target_from_source.items():
        between, p = identity, int(target.parents[j])
        while p >= 0 and p not in target_from_source:
            between = rot.quat_mul(target.rest_rotations[p], between)
            p = int(target.parents[p])
        if p >= 0 and i not in corrected and target_from_source[p] not in corrected \
                and int(source.parents[i]) == target_from_source[p]:
            links[j] = (p, between)
    children = {j: [] for j in order}
    for j in order:
        if int(target.parents[j]) in children:
            children[int(target.parents[j])].append(j)
    chained = {}
    for j in reversed(order):   # children first: a joint is chained when all of its are
        if j not in read and (j in links or j not in target_from_source) and all(c in chained for c in children[j]):
            chained[j] = links.get(j)
    return chained
