"""Bone mapping operators: detect automatically and save on the armature, or clear."""
import bpy

from ..core.errors import GestureError
from ..gesture_addon import generate, rig


def _armature(context):
    settings = context.scene.gesture
    obj = settings.armature or context.active_object
    return obj if obj is not None and obj.type == "ARMATURE" else None


class ANIM_OT_gesture_detect_mapping(bpy.types.Operator):
    """Match the model's joints to the armature's bones by name and save the mapping on the armature"""
    bl_idname = "anim.gesture_detect_mapping"
    bl_label = "Detect Mapping"
    bl_options = {"REGISTER", "UNDO"}

    armature: bpy.props.StringProperty(name="Armature", description="Armature object (empty: panel setting)")

    def execute(self, context):
        obj = bpy.data.objects.get(self.armature) if self.armature else _armature(context)
        if obj is None or obj.type != "ARMATURE":
            self.report({"ERROR"}, "select an armature (or set it in the Gesture panel) first.")
            return {"CANCELLED"}
        skeleton = generate.model_skeleton()
        try:
            mapping = rig.detect_mapping(skeleton, obj)
        except GestureError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        rig.store_mapping(obj, skeleton.names, mapping)
        self.report({"INFO"}, f"mapped {len(mapping)} of {len(skeleton.names)} joints onto {obj.name!r}")
        return {"FINISHED"}


class ANIM_OT_gesture_clear_mapping(bpy.types.Operator):
    """Forget the saved mapping (the automatic one is used again)"""
    bl_idname = "anim.gesture_clear_mapping"
    bl_label = "Clear Mapping"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        obj = _armature(context)
        if obj is None:
            self.report({"ERROR"}, "select an armature first.")
            return {"CANCELLED"}
        obj.gesture_rig.mapping.clear()
        return {"FINISHED"}


classes = (ANIM_OT_gesture_detect_mapping, ANIM_OT_gesture_clear_mapping)
