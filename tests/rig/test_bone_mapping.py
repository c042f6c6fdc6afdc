"""core/rig/bone_mapping.py: automatic joint mapping for the common rig naming conventions."""
import pytest

from core.rig.bone_mapping import auto_map, canonical
from core.motion.joints import UPPER9_NAMES as MODEL, UPPER9_PARENTS as MODEL_PARENTS


def _rig(spec):
    """spec: list of (name, parent_name or None) -> names, parents."""
    names = [n for n, _ in spec]
    return names, [names.index(p) if p else -1 for _, p in spec]


def _arm(prefix, side_fmt, parts, top, clavicle):
    out = []
    for side in ("L", "R"):
        names = [side_fmt.format(p=p, s=side, side="Left" if side == "L" else "Right",
                                 l=side.lower()) for p in parts]
        parent = top
        if clavicle:
            out.append((prefix + names[0], prefix + top))
            parent = names[0]
            names = names[1:]
        for n in names:
            out.append((prefix + n, prefix + parent if not parent.startswith(prefix) else parent))
            parent = prefix + n
    return out


RIGS = {
    "mixamo": (_rig([("mixamorig:Hips", None), ("mixamorig:Spine", "mixamorig:Hips"),
                     ("mixamorig:Spine1", "mixamorig:Spine"), ("mixamorig:Spine2", "mixamorig:Spine1"),
                     ("mixamorig:Neck", "mixamorig:Spine2"), ("mixamorig:Head", "mixamorig:Neck"),
                     ("mixamorig:LeftShoulder", "mixamorig:Spine2"), ("mixamorig:LeftArm", "mixamorig:LeftShoulder"),
                     ("mixamorig:LeftForeArm", "mixamorig:LeftArm"), ("mixamorig:LeftHand", "mixamorig:LeftForeArm"),
                     ("mixamorig:RightShoulder", "mixamorig:Spine2"), ("mixamorig:RightArm", "mixamorig:RightShoulder"),
                     ("mixamorig:RightForeArm", "mixamorig:RightArm"), ("mixamorig:RightHand", "mixamorig:RightForeArm")]),
               {"Hips": "mixamorig:Hips", "Spine3": "mixamorig:Spine2", "Spine2": "mixamorig:Spine1",
                "LeftArm": "mixamorig:LeftArm", "RightHand": "mixamorig:RightHand"}),
    "rigify_metarig": (_rig([("spine", None), ("spine.001", "spine"), ("spine.002", "spine.001"),
                             ("spine.003", "spine.002"), ("spine.004", "spine.003"), ("spine.005", "spine.004"),
                             ("spine.006", "spine.005"), ("shoulder.L", "spine.003"), ("upper_arm.L", "shoulder.L"),
                             ("forearm.L", "upper_arm.L"), ("hand.L", "forearm.L"), ("shoulder.R", "spine.003"),
                             ("upper_arm.R", "shoulder.R"), ("forearm.R", "upper_arm.R"), ("hand.R", "forearm.R"),
                             ("pelvis.L", "spine"), ("thigh.L", "spine")]),
                       {"Hips": "spine", "Spine3": "spine.003", "Spine2": "spine.002", "LeftArm": "upper_arm.L",
                        "RightForeArm": "forearm.R", "LeftHand": "hand.L"}),
    "bandai": (_rig([("joint_Root", None), ("Hips", "joint_Root"), ("Spine", "Hips"), ("Chest", "Spine"),
                     ("Neck", "Chest"), ("Shoulder_L", "Chest"), ("UpperArm_L", "Shoulder_L"),
                     ("LowerArm_L", "UpperArm_L"), ("Hand_L", "LowerArm_L"), ("Shoulder_R", "Chest"),
                     ("UpperArm_R", "Shoulder_R"), ("LowerArm_R", "UpperArm_R"), ("Hand_R", "LowerArm_R")]),
               {"Hips": "Hips", "Spine3": "Chest", "Spine2": "Spine", "LeftForeArm": "LowerArm_L",
                "RightArm": "UpperArm_R"}),
    "ue_mannequin": (_rig([("root", None), ("pelvis", "root"), ("spine_01", "pelvis"), ("spine_02", "spine_01"),
                           ("spine_03", "spine_02"), ("clavicle_l", "spine_03"), ("upperarm_l", "clavicle_l"),
                           ("lowerarm_l", "upperarm_l"), ("hand_l", "lowerarm_l"), ("clavicle_r", "spine_03"),
                           ("upperarm_r", "clavicle_r"), ("lowerarm_r", "upperarm_r"), ("hand_r", "lowerarm_r"),
                           ("neck_01", "spine_03"), ("head", "neck_01")]),
                     {"Hips": "pelvis", "Spine3": "spine_03", "Spine2": "spine_02", "LeftArm": "upperarm_l",
                      "RightHand": "hand_r"}),
    "generated_rigify": (_rig([("root", None), ("torso", "root"), ("ORG-spine", "torso"),
                               ("ORG-spine.001", "ORG-spine"), ("ORG-spine.002", "ORG-spine.001"),
                               ("ORG-spine.003", "ORG-spine.002"), ("ORG-spine.004", "ORG-spine.003"),
                               ("ORG-spine.005", "ORG-spine.004"), ("ORG-spine.006", "ORG-spine.005"), ("ORG-shoulder.L", "ORG-spine.003"),
                               ("ORG-upper_arm.L", "ORG-shoulder.L"), ("DEF-upper_arm.L", "ORG-shoulder.L"),
                               ("upper_arm_fk.L", "ORG-shoulder.L"), ("forearm_fk.L", "upper_arm_fk.L"),
                               ("hand_fk.L", "forearm_fk.L"), ("ORG-shoulder.R", "ORG-spine.003"),
                               ("upper_arm_fk.R", "ORG-shoulder.R"), ("forearm_fk.R", "upper_arm_fk.R"),
                               ("hand_fk.R", "forearm_fk.R"), ("DEF-forearm.R", "upper_arm_fk.R")]),
                         {"LeftArm": "upper_arm_fk.L", "RightForeArm": "forearm_fk.R", "LeftHand": "hand_fk.L",
                          "Hips": "ORG-spine", "Spine3": "ORG-spine.003"}),
    "generic_dot_sides": (_rig([("hips", None), ("chest", "hips"), ("arm.L", "chest"), ("elbow.L", "arm.L"),
                                ("wrist.L", "elbow.L"), ("arm.R", "chest"), ("elbow.R", "arm.R"), ("wrist.R", "elbow.R")]),
                          {"Hips": "hips", "Spine3": "chest", "LeftForeArm": "elbow.L", "RightHand": "wrist.R"}),
}


@pytest.mark.parametrize("rig", sorted(RIGS))
def test_model_joints_map_onto_rig(rig):
    (names, parents), expected = RIGS[rig]
    mapping = auto_map(MODEL, MODEL_PARENTS, names, parents)
    for source, target in expected.items():
        assert mapping.get(source) == target, (rig, source, mapping)
    assert len(set(mapping.values())) == len(mapping)  # one-to-one


def test_mapping_is_symmetric_between_sides():
    (names, parents), _ = RIGS["mixamo"]
    mapping = auto_map(MODEL, MODEL_PARENTS, names, parents)
    assert mapping["LeftArm"].endswith("LeftArm") and mapping["RightArm"].endswith("RightArm")


@pytest.mark.parametrize("name, label", [
    ("LeftShoulder", "L.clavicle"), ("mixamorig7:RightForeArm", "R.forearm"), ("upper_arm.L", "L.upperarm"),
    ("UpperArm_R", "R.upperarm"), ("lowerarm_l", "L.forearm"), ("Left_Hand", "L.hand"), ("thigh_r", "R.thigh"),
    ("RightUpLeg", "R.thigh"), ("calf_l", "L.shin"), ("Toes_L", "L.toe"), ("pelvis", "hips"), ("Neck", "neck"),
    ("spine_02", "spine"), ("HeadTop_End", None), ("RightHandThumb1", "R.thumb1"), ("LHipJoint", None),
    ("mixamorig:LeftHandIndex2", "L.index2"), ("f_index.01.L", "L.index1"), ("thumb.03.R", "R.thumb3"),
    ("DEF-f_pinky.02.L", "L.pinky2"), ("middle_01_r", "R.middle1"), ("ring_03_l", "L.ring3"),
    ("LeftHandIndex4", None), ("f_index.01_master.L", None),
])
def test_canonical_names(name, label):
    assert canonical(name)[0] == label


def test_nothing_mappable_gives_empty_mapping():
    assert auto_map(MODEL, MODEL_PARENTS, ["Bone", "Bone.001"], [-1, 0]) == {}


@pytest.mark.parametrize("neck_chain, expected", [
    (["Neck", "Neck1", "Head"], {"Neck": "Neck", "Neck1": "Neck1", "Head": "Head"}),             # the core's own
    (["neck_01", "neck_02", "head"], {"Neck": "neck_01", "Neck1": "neck_02", "Head": "head"}),    # UE 5
    (["spine.004", "spine.005", "spine.006"], {"Neck": "spine.004", "Neck1": "spine.005", "Head": "spine.006"}),
    (["Neck", "Head"], {"Neck": "Neck", "Head": "Head"}),                                         # one neck bone
])
def test_the_neck_bones_between_neck_and_head_map_in_order(neck_chain, expected):
    from core.motion.joints import BODY_JOINTS, BODY_PARENTS

    spine = ["spine", "spine.001", "spine.002", "spine.003"] if neck_chain[0] == "spine.004" else ["Hips", "Spine3"]
    spec = [(spine[0], None)] + [(b, a) for a, b in zip(spine, spine[1:])]
    spec += list(zip(neck_chain, spine[-1:] + neck_chain))
    mapping = auto_map(list(BODY_JOINTS), list(BODY_PARENTS), *_rig(spec))
    assert {j: mapping.get(j) for j in ("Neck", "Neck1", "Head") if mapping.get(j)} == expected
