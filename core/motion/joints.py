"""The generators' joints as plain data (no numpy, no scipy), so that Blender's main thread can
name them without importing the maths (a stock Blender has numpy but no scipy)."""

UPPER9_NAMES = ("Hips", "Spine2", "Spine3", "RightArm", "RightForeArm", "RightHand",
                "LeftArm", "LeftForeArm", "LeftHand")
UPPER9_PARENTS = (-1, 0, 1, 2, 3, 4, 2, 6, 7)


def _body_joints():
    """The whole-body joints a rig's bones are mapped to (core.rig.body's ZEGGS skeleton without its
    end joints, fingertips and toes; a test checks they agree) and their parents."""
    parent = {"Spine": "Hips", "Spine1": "Spine", "Spine2": "Spine1", "Spine3": "Spine2", "Neck": "Spine3",
              "Neck1": "Neck", "Head": "Neck1"}
    for side in ("Right", "Left"):
        parent.update({f"{side}Shoulder": "Spine3", f"{side}Arm": f"{side}Shoulder",
                       f"{side}ForeArm": f"{side}Arm", f"{side}Hand": f"{side}ForeArm"})
        for finger in ("Thumb", "Index", "Middle", "Ring", "Pinky"):
            for k in (1, 2, 3):
                parent[f"{side}Hand{finger}{k}"] = f"{side}Hand{finger}{k - 1}" if k > 1 else f"{side}Hand"
    for side in ("Right", "Left"):
        parent.update({f"{side}UpLeg": "Hips", f"{side}Leg": f"{side}UpLeg", f"{side}Foot": f"{side}Leg"})
    names = ["Hips"] + list(parent)
    return tuple(names), tuple([-1] + [names.index(parent[n]) for n in names[1:]])


BODY_JOINTS, BODY_PARENTS = _body_joints()
