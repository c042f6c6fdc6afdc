"""3D View sidebar, tab "Gesture": strip, rig, generator settings, style, mapping, Generate."""
import bpy

from ..gesture_addon import compat, generate, keyframes, preferences, rig, runner, sound, style_preview


class GESTURE_UL_bone_mapping(bpy.types.UIList):
    """Model joint -> armature bone, editable; saved on the armature object."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        obj = data.id_data if hasattr(data, "id_data") else None
        row = layout.row(align=True)
        row.label(text=item.joint)
        if obj is not None and obj.type == "ARMATURE":
            row.prop_search(item, "bone", obj.data, "bones", text="")
        else:
            row.prop(item, "bone", text="")


class VIEW3D_PT_gesture_main(bpy.types.Panel):
    bl_label = "Speech Gestures"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Gesture"

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        settings = scene.gesture
        col = layout.column()
        if scene.sequence_editor is not None:
            col.prop_search(settings, "strip", scene.sequence_editor,
                            compat.all_strips_property(scene.sequence_editor), text="Sound Strip", icon="SOUND")
        else:
            col.prop(settings, "strip", icon="SOUND")
        if not settings.strip:
            default = sound.default_strip(scene)
            col.label(text=f"Using: {default.name}" if default else "No unmuted sound strip", icon="INFO")
        col.prop(settings, "armature")
        if settings.armature is None:
            active = context.active_object
            col.label(text=f"Using: {active.name}" if active and active.type == "ARMATURE"
                      else "Select an armature", icon="INFO")
        obj = _rig(context)
        if obj is not None and obj.library is not None:
            col.label(text="Linked rig: keys on it would not be saved", icon="LIBRARY_DATA_DIRECT")
            col.operator("anim.gesture_make_override", icon="LIBRARY_DATA_OVERRIDE").armature = obj.name
        col.separator()
        col.prop(settings, "generator", expand=False)
        col.prop(settings, "checkpoint")
        row = col.row(align=True)
        row.prop(settings, "seed")
        row.prop(settings, "takes")
        defaults = generate.checkpoint_defaults(settings.generator, settings.checkpoint)
        if settings.generator == "DIFFUSION":
            _auto_row(col, settings, "steps", defaults.get("steps"), "{:d}")
            col.prop(settings, "speech_adherence")
        else:
            _auto_row(col, settings, "temperature", defaults.get("temperature"), "{:.2f}")
        row = col.row(align=True)
        row.prop(settings, "pause_calm")
        row.prop(settings, "emphasis")
        row = col.row(align=True)   # keyable: the keyframe button beside it
        row.prop(settings, "energy", slider=True)
        row.prop_decorator(settings, "energy")
        col.prop(settings, "follow_keys")
        keyed = generate.keyed_in_strip(context) if settings.follow_keys else None
        if keyed is not None:
            poses, bones, baked = keyed
            if baked:
                col.label(text=f"{baked} bone(s) keyed on most frames (a baked clip): not followed", icon="INFO")
            col.label(text=f"Through {poses} keyed pose(s) on {bones} bone(s)" if poses
                      else "No keys of the rig's own on mapped bones in the strip", icon="KEYFRAME")
        col.prop(settings, "body_parts")
        row = col.row(align=True)
        row.prop(settings, "head", toggle=True)
        row.prop(settings, "hands", toggle=True)
        col.prop(settings, "root_motion")
        legs = col.column()
        legs.active = settings.body_parts == "ALL"
        legs.prop(settings, "legs")
        if settings.body_parts != "ALL":
            legs.label(text="Legs follow the hips: Upper Body leaves both as they are", icon="INFO")
        rig_obj = settings.armature or context.active_object
        if rig_obj is not None and rig_obj.type == "ARMATURE" and settings.legs != "UNTOUCHED":
            if not generate.mapped_legs(rig.mapping_for(rig_obj, generate.model_skeleton())):
                legs.label(text="No leg bones mapped: legs untouched", icon="INFO")
        col.separator()
        if settings.running:
            compat.progress_bar(col, settings.progress, settings.status or "generating")
            col.label(text="Esc to cancel", icon="CANCEL")
        else:
            status = runner.runtime.cached(preferences.python_path(context))
            if not status.usable:
                col.label(text=status.summary, icon=status.icon)
            elif status.mode == "in-process":
                _preload_row(col, settings)
            op = col.operator("anim.gesture_generate", text="Generate", icon="ARMATURE_DATA")
            op.generator = settings.generator
            op.seed = settings.seed


def _preload_row(layout, settings):
    """The model loads in the background from the panel's first draw; its state, or why it failed."""
    from ..gesture_addon import job

    runner.preload(settings.generator.lower(), settings.checkpoint)
    if job.preloader.loading:
        layout.label(text="Loading the model in the background", icon="TIME")
    elif job.preloader.error and not job.generator_loaded(settings.generator.lower(), settings.checkpoint):
        layout.label(text=f"Loading the model failed: {job.preloader.error}", icon="ERROR")


def _auto_row(layout, settings, name, default, form):
    """A sampling setting with its Auto toggle: the checkpoint's value shown while Auto is on."""
    row = layout.row(align=True)
    if getattr(settings, f"{name}_auto"):
        label = name.title()
        row.label(text=f"{label}: {form.format(default)} (checkpoint)" if default is not None else f"{label}: checkpoint's")
    else:
        row.prop(settings, name)
    row.prop(settings, f"{name}_auto", toggle=True)


def _rig(context):
    obj = context.scene.gesture.armature or context.active_object
    return obj if obj is not None and obj.type == "ARMATURE" else None


class GestureSubPanel:
    """Where the sub-panels of the Gesture tab live: under the main panel, closed at first."""
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Gesture"
    bl_parent_id = "VIEW3D_PT_gesture_main"
    bl_options = {"DEFAULT_CLOSED"}


class VIEW3D_PT_gesture_style(GestureSubPanel, bpy.types.Panel):
    bl_label = "Style Reference"

    def draw(self, context):
        scene = context.scene
        settings = scene.gesture
        col = self.layout.column()
        col.prop(settings, "style_action")
        col.prop(settings, "style_strength")
        strip = settings.strip or getattr(sound.default_strip(scene), "name", "")
        table = style_preview.panel_table(scene, settings, _rig(context), strip)
        if table is None:
            return
        box = col.box()
        if table.rows:
            grid = box.grid_flow(row_major=True, columns=len(table.columns) + 1, even_columns=False, align=True)
            for text in ["", *table.columns]:
                grid.label(text=text)
            for label, values in table.rows:
                grid.label(text=label)
                for value in values:
                    grid.label(text=value)
        for text, icon in table.notes:
            for number, line in enumerate(style_preview.wrapped(text)):
                box.label(text=line, icon=icon if number == 0 else "BLANK1")


class VIEW3D_PT_gesture_mapping(GestureSubPanel, bpy.types.Panel):
    bl_label = "Bone Mapping"

    def draw(self, context):
        settings = context.scene.gesture
        obj = settings.armature or context.active_object
        layout = self.layout
        if obj is None or obj.type != "ARMATURE":
            layout.label(text="Select an armature", icon="INFO")
            return
        row = layout.row(align=True)
        row.operator("anim.gesture_detect_mapping", icon="VIEWZOOM").armature = obj.name
        row.operator("anim.gesture_clear_mapping", icon="X", text="")
        rig_settings = obj.gesture_rig
        if len(rig_settings.mapping) == 0:
            layout.label(text="Automatic (Detect Mapping to edit)", icon="INFO")
        else:
            layout.template_list("GESTURE_UL_bone_mapping", "", rig_settings, "mapping", rig_settings,
                                 "mapping_index", rows=5)


class VIEW3D_PT_gesture_result(GestureSubPanel, bpy.types.Panel):
    """Where the gestures go, how they are keyed, and the takes of the strip's result."""
    bl_label = "Result and Takes"
    bl_options = set()  # open: the takes are switched here

    def draw(self, context):
        scene = context.scene
        settings = scene.gesture
        col = self.layout.column()
        col.row().prop(settings, "placement", expand=True)
        if settings.placement == "LAYER":
            row = col.row(align=True)
            row.prop(settings, "blend_in")
            row.prop(settings, "blend_out")
            col.prop(settings, "edge_pose")
            col.label(text="Outside: the take's first and last pose" if settings.edge_pose == "TAKE"
                      else "Outside: the rig's pose (bind pose if never posed)", icon="INFO")
        col.prop(settings, "keys")
        if settings.keys == "REDUCED":
            col.prop(settings, "tolerance")
        col.prop(settings, "keep_previous")
        obj = _rig(context)
        strip = settings.strip or getattr(sound.default_strip(scene), "name", "")
        takes = keyframes.result_takes(obj, strip) if obj is not None and strip else []
        if not takes:
            return
        col.separator()
        col.label(text=f"Takes of {strip!r} on {obj.name!r}:")
        grid = col.grid_flow(columns=2, align=True)
        for take in takes:
            op = grid.operator("anim.gesture_activate_take", text=take.label, depress=take.active,
                               icon="PLAY" if take.active else "NONE")
            op.armature, op.strip, op.take = obj.name, strip, take.label
        if settings.running or not any(t.active for t in takes):
            return
        col.separator()
        if scene.use_preview_range:
            first, last = scene.frame_preview_start, scene.frame_preview_end
            op = col.operator("anim.gesture_regenerate_range", text=f"Regenerate Frames {first}-{last}",
                              icon="FILE_REFRESH")
            op.armature, op.strip, op.frame_start, op.frame_end = obj.name, strip, first, last
        else:
            col.label(text="Regenerate Range: set a preview range (Ctrl P)", icon="INFO")


classes = (GESTURE_UL_bone_mapping, VIEW3D_PT_gesture_main, VIEW3D_PT_gesture_result, VIEW3D_PT_gesture_style,
           VIEW3D_PT_gesture_mapping)
