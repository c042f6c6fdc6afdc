"""ANIM_OT_gesture_regenerate_range: a new sample for part of the playing take, joined to the rest."""
import bpy
from bpy.props import IntProperty, StringProperty

from ..core.errors import GestureError
from ..gesture_addon import generate
from .generate import JobOperator


class ANIM_OT_gesture_regenerate_range(JobOperator, bpy.types.Operator):
    """Sample frames Start to End of the playing take again, joined to the motion around them;
    the rest of the take stays as it is (Esc cancels, Ctrl Z brings the previous take back)"""
    bl_idname = "anim.gesture_regenerate_range"
    bl_label = "Regenerate Range"
    bl_options = {"REGISTER", "UNDO"}

    armature: StringProperty(name="Armature", description="Armature object name (empty: panel setting)")
    strip: StringProperty(name="Strip", description="Sound strip name (empty: panel setting)")
    frame_start: IntProperty(name="Start", description="First frame regenerated (unset: the timeline's preview range)")
    frame_end: IntProperty(name="End", description="Last frame regenerated (unset: the timeline's preview range)")
    seed: IntProperty(name="Seed", default=0, min=0,
                      description="Seed of the new sample (unset: the take's seed plus the ranges regenerated "
                                  "in it so far plus one)")

    def _prepare(self, context):
        props, scene = self.properties, context.scene
        first, last = self.frame_start, self.frame_end
        if not (props.is_property_set("frame_start") and props.is_property_set("frame_end")):
            if not scene.use_preview_range:
                raise GestureError("set the frames to regenerate: a preview range on the timeline (Ctrl P), "
                                   "or the operator's Start and End.")
            first = first if props.is_property_set("frame_start") else scene.frame_preview_start
            last = last if props.is_property_set("frame_end") else scene.frame_preview_end
        request = generate.Request(strip=self.strip, armature=self.armature,
                                   seed=self.seed if props.is_property_set("seed") else None)
        return generate.prepare_range(context, request, first, last)

    def _finish(self, results):
        keys = generate.finish_range(self._prepared, results)
        job = self._prepared.job
        first, stop = job.regenerate
        self.report({"INFO"}, f"frames {job.frame_start + first}-{job.frame_start + stop - 1} of "
                              f"{self._prepared.take.name!r} regenerated with seed {job.seed} ({keys} keys)")
        return {"FINISHED"}


classes = (ANIM_OT_gesture_regenerate_range,)
