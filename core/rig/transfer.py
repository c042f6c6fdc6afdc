"""A generated take on a rig: whole body, rotation transfer, planted feet (bpy-free).

`body_on_rig` is the one path from the whole-body motion (core.rig.body, full ZEGGS skeleton) to the
rig's joints, used by the add-on (target = `gesture_addon.rig_channels.armature_skeleton`) and
usable on any core Skeleton. It decides which target joints get keys:
- upper body, clavicles; neck and head if `head`; fingers if `hands`;
- legs: "PLANTED" two-bone IK with the ankles held (core.rig.legs), "FOLLOW" rigid under the
  moving hips (straight at their mean pose, core.rig.legs.hang_legs), "UNTOUCHED" no keys at all;
- the hips' location: the model's own translation ("KEEP") or only its vertical part
  ("IN_PLACE": the pelvis the thighs hang from keeps its rest horizontal position), plus any
  lowering the planted legs need;
- `settle`: the hips ease from the rig's own pose where an NLA strip blends (core.rig.legs.settle_hips).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from . import body as bd
from . import bone_mapping
from . import legs as lg
from . import retarget as rt
from ..motion import rotations as rot
from ..motion.motion import Motion
from ..motion.skeleton import Skeleton, with_ancestors

LEG_MODES = ("PLANTED", "FOLLOW", "UNTOUCHED")
ROOT_MODES = ("IN_PLACE", "KEEP")
LEG_JOINTS = tuple(f"{side}{part}" for side in bd.SIDES for part in ("UpLeg", "Leg", "Foot", "ToeBase"))
FINGER_JOINTS = tuple(f"{side}Hand{finger}" for side in bd.SIDES for finger in bd.FINGERS)


@dataclass
class RigTake:
    pose: Motion       # on the target skeleton: root, translations and the rotations of `posed`
    rotated: list      # target joints whose rotation is keyed
    located: list      # target joints whose location is keyed (the hips)
    legs: list         # the mapped legs (core.rig.legs.Leg); empty = none mapped, legs untouched
    quaternions: np.ndarray        # (T, len(rotated), 4) local rotations of `rotated`, sign-continuous
    transferred: rt.LocalTransfer  # every joint the transfer moved, as it moved them
    posed: frozenset   # joints whose rotation is `pose`'s (the hips, what is above them, the legs):
                       # the leg layers read and change those as exp-maps

    @functools.cached_property
    def motion(self) -> Motion:
        """The whole take as a Motion on the target skeleton (its exp-maps made on first use: the
        add-on keys `quaternions`)."""
        rotations = self.transferred.motion(self.pose.skeleton, self.pose.fps).rotations
        posed = sorted(self.posed)
        rotations[:, posed] = self.pose.rotations[:, posed]
        return Motion(self.pose.skeleton, rotations, self.pose.root_positions, self.pose.fps, self.pose.translations)


def body_on_rig(full: Motion, target: Skeleton, mapping: dict, *, legs: str = "PLANTED", head: bool = True,
                hands: bool = True, root: str = "IN_PLACE", drive_hips: bool = True,
                ik_legs: bool = False, settle: tuple = (0.0, 0.0)) -> RigTake:
    """`full`: whole-body motion (core.rig.body skeleton), the take keeps its frame rate; `mapping`:
    {body joint: target joint name}. drive_hips=False leaves the hips joint alone (Body Parts =
    Upper Body). ik_legs: the rig's own IK holds the feet (a generated Rigify rig's IK chain):
    "PLANTED" then keys nothing on the legs here, the caller keys the IK controls at rest.
    settle: (frames in, frames out) where the result blends with the rig's own pose (an NLA
    strip's blend in / out): the hips hold their rest pose there (core.rig.legs.settle_hips)."""
    if legs not in LEG_MODES or root not in ROOT_MODES:
        raise ValueError(f"legs must be one of {LEG_MODES}, root one of {ROOT_MODES}")
    hips_name = full.skeleton.names[0]
    transfer = {j: b for j, b in mapping.items() if j not in LEG_JOINTS}
    if not drive_hips:
        transfer = _hips_onto_lowest_spine(full.skeleton, transfer)
    keep = set(transfer) - (set() if head else set(bd.HEAD_JOINTS)) - (set() if hands else set(FINGER_JOINTS))
    root_motion = False
    if drive_hips and hips_name in transfer:
        root_motion = True if root == "KEEP" else "vertical"
    anchor = None if drive_hips or hips_name not in mapping else mapping[hips_name]
    transferred = rt.retarget_locals(full, target, transfer, root_motion=root_motion, anchor=anchor)
    rotated = sorted(target.index(transfer[j]) for j in keep)
    hips = target.index(transfer[hips_name]) if drive_hips and hips_name in transfer else None
    found = _mapped_legs(target, mapping) if drive_hips and hips is not None and legs != "UNTOUCHED" else []
    # only legs below the driven hips: a rig whose legs hang elsewhere keeps them as they are
    found = [leg for leg in found if _below(target, leg.thigh, hips)]
    # the leg layers below read and change the hips, what is above them and the legs as exp-maps;
    # every other joint keeps the transfer's quaternions (no exp-maps of the fingers and the head)
    posed = frozenset(with_ancestors(target.parents, [hips] + [j for leg in found for j in (leg.thigh, leg.shin, leg.foot)])
                      if hips is not None else ())
    column = {j: k for k, j in enumerate(transferred.moved)}
    rotations = np.zeros((full.num_frames, target.num_joints, 3))
    converted = [j for j in sorted(posed) if j in column]
    rotations[:, converted] = rot.quat_to_expmap_continuous(transferred.local[:, [column[j] for j in converted]], axis=0)
    out = Motion(target, rotations, transferred.root_positions, full.fps, transferred.translations)
    if hips is not None:
        out = lg.settle_hips(out, hips, *settle)
    if found and root == "IN_PLACE":
        out = lg.hold_pelvis(out, found, hips)
    if found and legs == "PLANTED" and not ik_legs:
        # in place: `out` is this function's own (the transfer made it), no copy of the whole rig
        out = lg.plant_feet(out, found, hips, follow_seconds=lg.FOLLOW_SECONDS if root == "KEEP" else None,
                            in_place=True)
    elif found and legs == "FOLLOW":
        out = lg.hang_legs(out, found)
    if found and (legs == "FOLLOW" or not ik_legs):
        rotated += [j for leg in found for j in (leg.thigh, leg.shin, leg.foot)]
    located = []
    if hips is not None:
        if int(target.parents[hips]) < 0:
            moved = np.ptp(out.root_positions, axis=0).max() > 0
        else:
            moved = out.translations is not None and np.abs(out.translations[:, hips] - target.offsets[hips]).max() > 0
        located = [hips] if moved else []
    rotated = sorted(set(rotated))
    quaternions = np.empty((full.num_frames, len(rotated), 4))
    from_pose = [k for k, j in enumerate(rotated) if j in posed or j not in column]
    as_moved = [k for k, j in enumerate(rotated) if j not in posed and j in column]
    quaternions[:, from_pose] = rot.expmap_to_quat(out.rotations[:, [rotated[k] for k in from_pose]])
    quaternions[:, as_moved] = transferred.local[:, [column[rotated[k]] for k in as_moved]]
    return RigTake(out, rotated, located, found, rot.quat_continuity(quaternions, axis=0), transferred, posed)


def _mapped_legs(target: Skeleton, mapping: dict) -> list:
    """The legs whose thigh, shin and foot are all mapped (the user may unmap a leg)."""
    legs = []
    for side in bd.SIDES:
        names = [mapping.get(f"{side}{part}") for part in ("UpLeg", "Leg", "Foot")]
        if all(n in target.names for n in names):
            legs.append(lg.Leg(side[0], *(target.index(n) for n in names)))
    return legs


def _hips_onto_lowest_spine(source: Skeleton, mapping: dict) -> dict:
    """Upper Body: the rig's pelvis stays, and the hips' rotation moves to its lowest mapped spine
    bone (replacing that joint's own), so that the torso still leans as the model's does (the
    model's hips pitch back while its spine bends forward; without the hips the torso tips over)."""
    hips = source.names[0]
    spine = [n for n in source.names[1:] if n in mapping and source.parents[source.index(n)] >= 0
             and not bone_mapping.side_of(n) and _below(source, source.index(n), 0)
             and n not in bd.HEAD_JOINTS]
    result = {j: b for j, b in mapping.items() if j != hips}
    if hips in mapping and spine:
        lowest = spine[0]
        del result[lowest]
        result[hips] = mapping[lowest]
    return result


def _below(skeleton, joint, ancestor) -> bool:
    while joint >= 0:
        if joint == ancestor:
            return True
        joint = int(skeleton.parents[joint])
    return False
