"""ANIM_OT_gesture_generate: speech of a sound strip -> a new Action on an armature. JobOperator:
what every operator that runs a job shares (synchronous headless, modal with Esc in the UI)."""
import contextlib

import bpy
from bpy.props import BoolProperty, EnumProperty, IntProperty, StringProperty

from ..core.errors import Cancelled, GestureError
from ..gesture_addon import generate, preferences, runner
from ..gesture_addon.properties import GENERATORS, result_property

# result options: unset = the panel's setting
WRITE_OPTIONS = ("placement", "keys", "tolerance", "blend_in", "blend_out", "keep_previous", "edge_pose")
UNSET = " (unset: panel setting)"


class JobOperator:
    """Prepare a job on the main thread (_prepare), run it (now, or in a worker polled by modal()),
    write its results (_finish); every failure is a report and leaves the scene as it was."""
    _job = None
    _prepared = None
    _timer = None

    def execute(self, context):
        """Synchronous (scripts, `blender -b`): never waits on timers."""
        return self._start(context, modal=False)

    def invoke(self, context, _event):
        if bpy.app.background or context.window is None:
            return self._start(context, modal=False)
        if context.scene.gesture.running:
            self.report({"ERROR"}, "a generation is already running; wait for it or press Esc to cancel it.")
            return {"CANCELLED"}
        return self._start(context, modal=True)

    def _start(self, context, modal):
        """Read the scene, then generate now or in a worker thread polled by modal()."""
        try:
            self._prepared = self._prepare(context)
            python = preferences.python_path(context)
            if not modal:
                return self._conclude(None, runner.run(self._prepared.job, python))
        except GestureError as error:  # Cancelled included
            return self._conclude(error, None)
        self._job = runner.BackgroundJob(self._prepared.job, python).start()
        wm = context.window_manager
        # the result is written on the first tick after the job ends: a warm Generate takes about
        # 0.2 s, so a coarser tick would make it wait about as long again
        self._timer = wm.event_timer_add(0.05, window=context.window)
        wm.progress_begin(0, 100)
        settings = context.scene.gesture
        settings.running, settings.progress, settings.status = True, 0.0, "starting"
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _conclude(self, error, results, cancel_requested=False):
        """One ending for both paths: write the takes, or report why nothing was changed."""
        if isinstance(error, Cancelled) or (error is None and cancel_requested):
            self.report({"WARNING"}, "generation cancelled; nothing was changed")
            return {"CANCELLED"}
        if error is None:
            try:
                return self._finish(results)
            except Exception as failure:  # noqa: BLE001 - every failure becomes a report, the scene as it was
                error = failure
        self.report({"ERROR"}, str(error) if isinstance(error, GestureError) else f"generation failed: {error!r}")
        return {"CANCELLED"}

    def _end(self, context):
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        settings = context.scene.gesture
        settings.running, settings.status = False, ""
        for area in context.screen.areas if context.screen else ():
            area.tag_redraw()

    def modal(self, context, event):
        try:
            return self._poll(context, event)
        except Exception as error:  # noqa: BLE001 - a report, never a traceback in the UI
            self._job.cancel()
            with contextlib.suppress(Exception):  # clean-up only: the report says what went wrong
                self._end(context)
            return self._conclude(error, None)

    def _poll(self, context, event):
        job = self._job
        if event.type == "ESC" and event.value == "PRESS":
            job.cancel()
            context.scene.gesture.status = "cancelling..."
            return {"RUNNING_MODAL"}  # consumed; the timer picks up the end of the job
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        settings = context.scene.gesture
        settings.progress, settings.status = job.progress, job.message
        context.window_manager.progress_update(int(job.progress * 100))
        for area in context.screen.areas if context.screen else ():
            if area.type == "VIEW_3D":
                area.tag_redraw()
        if not job.done:
            return {"RUNNING_MODAL"}
        self._end(context)
        return self._conclude(job.error, job.results, job.cancel_requested)

    def cancel(self, context):
        if self._job is not None:
            self._job.cancel()
        self._end(context)


class ANIM_OT_gesture_generate(JobOperator, bpy.types.Operator):
    """Generate co-speech gestures from a sound strip onto an armature (Esc cancels)"""
    bl_idname = "anim.gesture_generate"
    bl_label = "Generate Gestures"
    bl_options = {"REGISTER", "UNDO"}

    strip: StringProperty(name="Strip", description="Sound strip name (empty: panel setting)")
    armature: StringProperty(name="Armature", description="Armature object name (empty: panel setting)")
    generator: EnumProperty(name="Generator", items=GENERATORS, default="DIFFUSION",
                            description="Generator (unset: panel setting)")
    seed: IntProperty(name="Seed", default=0, min=0, description="Random seed (unset: panel setting)")
    style_action: StringProperty(name="Style Action", description="Style reference Action (empty: panel setting)")
    # extensions beyond the public contract
    takes: IntProperty(name="Takes", default=0, min=0, max=8, description="Number of takes (0: panel setting)")
    checkpoint: StringProperty(name="Checkpoint", default="", subtype="FILE_PATH",
                               description="Checkpoint file (empty: panel setting)")
    placement: result_property("placement", UNSET)
    keys: result_property("keys", UNSET)
    tolerance: result_property("tolerance", UNSET)
    blend_in: result_property("blend_in", UNSET)
    blend_out: result_property("blend_out", UNSET)
    keep_previous: result_property("keep_previous", UNSET)
    edge_pose: result_property("edge_pose", UNSET)
    follow_keys: BoolProperty(name="Follow My Keys", default=True,
                              description="Pass through the poses keyed in the rig's own Action on mapped bones "
                                          "within the strip (unset: panel setting)")

    def _prepare(self, context):
        return generate.prepare(context, self._request(context))

    def _request(self, context):
        props = self.properties
        return generate.Request(
            strip=self.strip, armature=self.armature,
            generator=self.generator if props.is_property_set("generator") else "",
            seed=self.seed if props.is_property_set("seed") else None,
            style_action=self.style_action, takes=self.takes or None,
            checkpoint=self.checkpoint if self.checkpoint else None,
            write={name: getattr(self, name) for name in WRITE_OPTIONS if props.is_property_set(name)},
            follow_keys=self.follow_keys if props.is_property_set("follow_keys") else None)

    def _finish(self, results):
        written = generate.finish(self._prepared, results)
        job = self._prepared.job
        self.report({"INFO"}, f"{len(written.actions)} take(s) on {self._prepared.obj.name!r}: frames "
                              f"{job.frame_start}-{job.frame_start + job.frame_count - 1} ({written.active.name}), "
                              f"{written.keys_per_second:.1f} keys/s per curve"
                              + (f", through {self._prepared.keyed} keyed pose(s)" if self._prepared.keyed else ""))
        for name in written.kept_edited:
            self.report({"WARNING"}, f"you had edited the take now named {name!r}: it is kept (muted), "
                                     "not replaced; play it from Result and Takes")
        return {"FINISHED"}


classes = (ANIM_OT_gesture_generate,)
