"""Anatomical joint limits of the whole body (degrees) with their sources, and the targets that
generated motion is checked against (core.motion.measures measures every frame).

Sources:
- AAOS: American Academy of Orthopaedic Surgeons, *Joint Motion: Method of Measuring and
  Recording* (1965), the average ranges as tabulated in C. C. Norkin and D. J. White,
  *Measurement of Joint Motion: A Guide to Goniometry* (F. A. Davis), Appendix A.
- Kapandji: I. A. Kapandji, *The Physiology of the Joints*, vol. 1 (upper limb) and vol. 3
  (spine): the elbow's active flexion 145 degrees (160 passive), the proximal finger joints
  flexing past 90 degrees (index about 100-110), the knuckles' side movement about 30 degrees.

Zero is the anatomical neutral: arm hanging, elbow straight, hand in line with the forearm,
fingers straight, head upright. On the ZEGGS skeleton (and every BVH skeleton with straight fingers
at rest) finger joint k is, counted from the hand: 1 the knuckle (MCP; the thumb's CMC), 2 the
middle joint (PIP; the thumb's MCP), 3 the end joint (DIP; the thumb's IP).
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Range:
    """One degree of freedom: the most it goes each way from neutral (degrees, both >= 0)."""
    positive: float       # flexion / toward the palm / abduction / radial / to the left ...
    negative: float       # extension / hyperextension / adduction / ulnar / to the right ...
    source: str

    def contains(self, angle) -> bool:
        return -self.negative <= angle <= self.positive


AAOS = "AAOS (Norkin & White, Appendix A)"
KAPANDJI = "Kapandji, The Physiology of the Joints"

# joint -> degree of freedom -> Range. Signs: positive = the first named direction.
JOINT_LIMITS = {
    "shoulder": {
        "flexion/extension": Range(180.0, 60.0, AAOS),      # forward elevation / backward
        "abduction": Range(180.0, 0.0, AAOS),               # sideways elevation
        "rotation (medial/lateral)": Range(70.0, 90.0, AAOS),
    },
    "elbow": {
        "flexion": Range(150.0, 0.0, AAOS + "; active 145, passive 160: " + KAPANDJI),
        "pronation/supination": Range(80.0, 80.0, AAOS),
    },
    "wrist": {
        "flexion/extension": Range(80.0, 70.0, AAOS),       # toward the palm / back of the hand
        "radial/ulnar deviation": Range(20.0, 30.0, AAOS),
        "bend (any direction)": Range(80.0, 0.0, AAOS + ": flexion, the largest of the two"),
    },
    "neck": {   # the whole cervical spine: the head relative to the chest
        "flexion/extension": Range(45.0, 45.0, AAOS),
        "lateral flexion": Range(45.0, 45.0, AAOS),
        "rotation": Range(60.0, 60.0, AAOS),
    },
    "finger MCP": {   # index to little finger, joint 1
        "flexion/extension": Range(90.0, 45.0, AAOS),
        "spread (abduction/adduction)": Range(30.0, 30.0, KAPANDJI + " (AAOS gives none)"),
    },
    "finger PIP": {   # joint 2: a hinge, no side movement
        "flexion/extension": Range(100.0, 0.0, AAOS + "; 100-110 at the index: " + KAPANDJI),
        "spread (abduction/adduction)": Range(0.0, 0.0, KAPANDJI + " (hinge)"),
    },
    "finger DIP": {   # joint 3: a hinge
        "flexion/extension": Range(90.0, 10.0, AAOS),
        "spread (abduction/adduction)": Range(0.0, 0.0, KAPANDJI + " (hinge)"),
    },
    "thumb CMC": {"flexion/extension": Range(15.0, 20.0, AAOS), "abduction": Range(70.0, 0.0, AAOS)},
    "thumb MCP": {"flexion/extension": Range(50.0, 0.0, AAOS)},
    "thumb IP": {"flexion/extension": Range(80.0, 20.0, AAOS)},
}

FINGER_NAMES = ("Thumb", "Index", "Middle", "Ring", "Pinky")
FINGER_JOINT_KINDS = ("MCP", "PIP", "DIP")          # finger joints 1, 2, 3
THUMB_JOINT_KINDS = ("CMC", "MCP", "IP")


def finger_limit(finger: str, joint: int) -> dict:
    """The ranges of finger joint `joint` (1..3) of `finger` (a FINGER_NAMES entry)."""
    if finger == "Thumb":
        return JOINT_LIMITS[f"thumb {THUMB_JOINT_KINDS[joint - 1]}"]
    return JOINT_LIMITS[f"finger {FINGER_JOINT_KINDS[joint - 1]}"]


@dataclass(frozen=True)
class Targets:
    """What every frame of generated motion must meet (core.motion.measures.violations): the
    anatomical limits with a margin for capture noise and for people beyond the average range."""
    elbow_flexion: float = 145.0        # degrees: Kapandji's active flexion
    wrist_bend: float = 80.0            # degrees, the hand off the forearm's line in any direction (AAOS flexion 80)
    finger_bend: float = 115.0          # degrees, every finger joint (PIP 100-110 plus margin)
    wrist_speed: float = 3.0            # m/s
    head_clearance: float = 0.09        # m, wrists and fingertips from the middle of the head
    chest_clearance: float = 0.10       # m, wrists and forearms from the chest's axis


TARGETS = Targets()
