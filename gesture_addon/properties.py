"""Scene settings of the Gesture panel and the bone mapping saved on each armature object."""
import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty,
                       PointerProperty, StringProperty)

from ..core.validation import STYLE_STRENGTH_RANGE  # what both generators accept
from ..core.pipeline.rhythm import DEFAULT_EMPHASIS, DEFAULT_PAUSE_CALM
from ..core.validation import ENERGY_RANGE, EMPHASIS_RANGE, PAUSE_CALM_RANGE, SPEECH_ADHERENCE_RANGE


GENERATORS = [("DIFFUSION", "Diffusion", "DiffMotion-v2 diffusion model (steps control quality/speed)"),
              ("FLOW", "Flow", "Normalising flow with style transfer (temperature controls variety)")]
BODY_PARTS = [("UPPER", "Upper Body", "Drive the spine, arms and hands; leave the hips as they are"),
              ("ALL", "All Mapped Bones", "Drive every mapped bone, including the hips")]
ROOT_MOTION = [("IN_PLACE", "In Place", "No horizontal hips motion; the hips still rise and sink a little"),
               ("KEEP", "Keep Hips Translation", "Move the hips bone with the generated root motion")]
LEGS = [("PLANTED", "Planted", "Two-bone IK keeps each foot where it stands while the hips move"),
        ("FOLLOW", "Follow Hips", "Legs rigid under the hips, straight at their average pose: they swing with every hips rotation"),
        ("UNTOUCHED", "Untouched", "No keys on the legs: they keep their own animation")]

PLACEMENTS = [("LAYER", "Layer", "NLA tracks above the rig's own animation, blending in and out at the strip's "
               "edges: only the driven bones change, and only over the strip"),
              ("REPLACE", "Replace", "The gestures become the active Action; the previous Action is kept on a "
               "muted NLA track")]
KEY_MODES = [("REDUCED", "Reduced", "Bezier keys within the tolerance: few keys, easy to edit"),
             ("EVERY_FRAME", "Every Frame", "A linear key on every frame")]
EDGE_POSES = [("TAKE", "Take's Edges", "Outside the strip the driven bones that none of the rig's own animation "
               "drives hold the take's first and last pose (between two strips they ease from one to the next)"),
              ("RIG", "Rig's Pose", "Outside the strip those bones hold the pose the rig had before Generate "
               "(its bind pose when it was never posed)")]
# Ranges shared by the panel settings and the operator's parameters (a test checks them against core)
TOLERANCE_RANGE = (0.01, 10.0)      # degrees
BLEND_RANGE = (0.0, 10.0)           # seconds


def result_property(name, note=""):
    """The result options, the same on the panel and on the operator (`note`: added to the tooltip)."""
    if name == "placement":
        return EnumProperty(name="Placement", items=PLACEMENTS, default="LAYER",
                            description="Where the gestures go" + note)
    if name == "keys":
        return EnumProperty(name="Keys", items=KEY_MODES, default="REDUCED", description="How they are keyed" + note)
    if name == "tolerance":
        return FloatProperty(name="Tolerance", default=0.5, min=TOLERANCE_RANGE[0], max=TOLERANCE_RANGE[1],
                             precision=2, description="Largest rotation error of the reduced keys, degrees" + note)
    if name == "edge_pose":
        return EnumProperty(name="Outside the Strip", items=EDGE_POSES, default="TAKE",
                            description="What the driven bones hold before and after the strip (Layer)" + note)
    if name in ("blend_in", "blend_out"):
        side = "in from" if name == "blend_in" else "back to"
        return FloatProperty(name=name.replace("_", " ").title(), default=0.5, min=BLEND_RANGE[0], max=BLEND_RANGE[1],
                             description=f"Seconds over which the gestures fade {side} the rig's own animation" + note)
    return BoolProperty(name="Keep Previous", default=False,
                        description="Keep the strip's earlier result (muted) instead of replacing it (a take whose "
                                    "keys you edited is always kept)" + note)


def _is_armature(_self, obj):
    return obj.type == "ARMATURE"


class GestureBoneMapItem(bpy.types.PropertyGroup):
    joint: StringProperty(name="Joint", description="Joint of the model skeleton")
    bone: StringProperty(name="Bone", description="Bone driven by this joint (empty: not driven)")


class GestureRigSettings(bpy.types.PropertyGroup):
    mapping: CollectionProperty(type=GestureBoneMapItem)
    mapping_index: IntProperty(default=0)


class GestureSceneSettings(bpy.types.PropertyGroup):
    strip: StringProperty(name="Sound Strip", description="Sound strip with the speech (empty: the first unmuted one)")
    armature: PointerProperty(name="Armature", type=bpy.types.Object, poll=_is_armature,
                              description="Rig to animate (empty: the active armature)")
    generator: EnumProperty(name="Generator", items=GENERATORS, default="DIFFUSION",
                            description="Which model makes the gestures (both follow the speech and a style)")
    checkpoint: StringProperty(name="Checkpoint", subtype="FILE_PATH",
                               description="A .safetensors checkpoint (empty: the bundled model)")
    seed: IntProperty(name="Seed", default=0, min=0,
                      description="The same seed gives the same take; take k of a Generate uses seed + k - 1")
    steps_auto: BoolProperty(name="Auto", default=True,
                             description="Use the checkpoint's own number of diffusion steps (shown beside)")
    steps: IntProperty(name="Steps", default=12, min=1, max=500,
                       description="Diffusion sampling steps when Auto is off: more is slower and a little smoother")
    speech_adherence: FloatProperty(name="Speech Adherence", default=1.0, min=SPEECH_ADHERENCE_RANGE[0],
                                    max=SPEECH_ADHERENCE_RANGE[1],
                                    description="Diffusion: how strongly the motion follows the speech "
                                                "(classifier-free guidance; 1 = the plain model, higher "
                                                "doubles the sampling cost)")
    pause_calm: FloatProperty(name="Calm in Pauses", default=DEFAULT_PAUSE_CALM, min=PAUSE_CALM_RANGE[0],
                              max=PAUSE_CALM_RANGE[1], subtype="FACTOR",
                              description="How still the hands hold while the speaker pauses (0: as the "
                                          "model moves, 1: a hold that ends as the next phrase begins)")
    emphasis: FloatProperty(name="Emphasis", default=DEFAULT_EMPHASIS, min=EMPHASIS_RANGE[0], max=EMPHASIS_RANGE[1],
                            description="How much more the gestures move on loud, stressed speech than on "
                                        "quiet speech (0: as the model moves)")
    temperature_auto: BoolProperty(name="Auto", default=True,
                                   description="Use the checkpoint's own flow sampling temperature (shown beside)")
    temperature: FloatProperty(name="Temperature", default=0.8, min=0.0, max=2.0,
                               description="Flow sampling temperature when Auto is off: higher varies more, "
                                           "0 is the most likely motion")
    takes: IntProperty(name="Takes", default=1, min=1, max=8,
                       description="Number of takes: one plays, the others are muted NLA strips to switch to")
    style_action: PointerProperty(name="Style Action", type=bpy.types.Action,
                                  description="Reference Action whose hand height, speed, range and balance the gestures take on")
    style_strength: FloatProperty(name="Strength", default=1.0, min=STYLE_STRENGTH_RANGE[0],
                                  max=STYLE_STRENGTH_RANGE[1], subtype="FACTOR",
                                  description="How much of the reference's style the gestures take on (0: none)")
    body_parts: EnumProperty(name="Body Parts", items=BODY_PARTS, default="ALL",
                             description="Which mapped bones the gestures drive")
    root_motion: EnumProperty(name="Root Motion", items=ROOT_MOTION, default="IN_PLACE",
                              description="Whether the hips travel with the generated root motion")
    legs: EnumProperty(name="Legs", items=LEGS, default="PLANTED",
                       description="How the legs follow the hips (with All Mapped Bones: Upper Body leaves "
                                   "the hips, so the legs, as they are)")
    head: BoolProperty(name="Head", default=True,
                       description="Animate neck and head from the speech and the chest's motion")
    hands: BoolProperty(name="Hands", default=True,
                        description="Relaxed fingers that follow the wrists (not the rig's flat rest)")
    follow_keys: BoolProperty(name="Follow My Keys", default=True,
                              description="The take passes through the poses keyed in the rig's own Action on "
                                          "mapped bones within the strip, moving into and out of each")
    energy: FloatProperty(name="Energy", default=1.0, min=ENERGY_RANGE[0], max=ENERGY_RANGE[1],
                          description="How much the character gestures at this frame, on top of the speech "
                                      "rhythm: 0.2 a calm aside, 1 as generated, 2 emphatic. Key it over time")
    placement: result_property("placement")
    keys: result_property("keys")
    tolerance: result_property("tolerance")
    blend_in: result_property("blend_in")
    blend_out: result_property("blend_out")
    keep_previous: result_property("keep_previous")
    edge_pose: result_property("edge_pose")
    running: BoolProperty(default=False, options={"SKIP_SAVE"})
    progress: FloatProperty(default=0.0, min=0.0, max=1.0, subtype="FACTOR", options={"SKIP_SAVE"})
    status: StringProperty(default="", options={"SKIP_SAVE"})


classes = (GestureBoneMapItem, GestureRigSettings, GestureSceneSettings)
_register, _unregister = bpy.utils.register_classes_factory(classes)


def register():
    _register()
    bpy.types.Scene.gesture = PointerProperty(type=GestureSceneSettings)
    bpy.types.Object.gesture_rig = PointerProperty(type=GestureRigSettings)


def unregister():
    del bpy.types.Object.gesture_rig
    del bpy.types.Scene.gesture
    _unregister()
