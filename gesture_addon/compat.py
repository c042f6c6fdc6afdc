"""The ONE module that knows Blender version differences. Branches on capability, not version.

- Sound strips: `sequence_editor.strips_all` (4.4+) / `sequences_all` (4.2), `strips` / `sequences`.
- UI: `layout.progress` (4.0+; a label where it is missing).
- Rendering: EEVEE is `BLENDER_EEVEE_NEXT` in 4.2-4.5 and `BLENDER_EEVEE` again in 5.0; 5.0 picks
  video output through `image_settings.media_type`; `ffmpeg.audio_mixrate` is not on every build.
- Actions: legacy `action.fcurves` (4.2), slotted actions with layers/strips/channelbags (4.4+;
  5.0 removed `Action.fcurves` / `groups` / `id_root`). On slotted versions the slot is created
  and assigned explicitly (legacy `fcurves.new` on a slot-less action would land in an unassigned
  slot that does not play).
"""
import bpy


# --- sound strips ----------------------------------------------------------------------------

def all_strips(scene):
    editor = scene.sequence_editor
    if editor is None:
        return []
    return list(getattr(editor, all_strips_property(editor)))


def sound_strips(scene):
    return [s for s in all_strips(scene) if s.type == "SOUND"]


def all_strips_property(editor) -> str:
    """Name of the sequence editor's collection of every strip (for `prop_search`)."""
    return "strips_all" if hasattr(editor, "strips_all") else "sequences_all"


def top_strips(scene):
    editor = scene.sequence_editor_create()
    return editor.strips if hasattr(editor, "strips") else editor.sequences


def can_create_sound_strips() -> bool:
    return bool(getattr(bpy.app.build_options, "audaspace", False))


def new_sound_strip(scene, name, filepath, channel, frame_start):
    """Create a sound strip (raises RuntimeError on builds without Audaspace, e.g. the 4.2 wheel)."""
    return top_strips(scene).new_sound(name, filepath, channel, frame_start)


def sound_offset(strip) -> float:
    """Seconds the sound is shifted inside its strip (4.5+; 0 where the property does not exist)."""
    return float(getattr(strip, "sound_offset", 0.0) or 0.0)


# --- UI and rendering -------------------------------------------------------------------------

def progress_bar(layout, factor: float, text: str):
    if hasattr(layout, "progress"):
        layout.progress(factor=factor, text=text)
    else:
        layout.label(text=f"{factor:.0%} {text}")


def eevee_engine(render) -> str:
    engines = {item.identifier for item in render.bl_rna.properties["engine"].enum_items}
    return "BLENDER_EEVEE_NEXT" if "BLENDER_EEVEE_NEXT" in engines else "BLENDER_EEVEE"


def use_mp4_video(render, audio_rate: int = 48000):
    """Render to an MPEG-4 file: H.264 picture, mono AAC sound."""
    if hasattr(render.image_settings, "media_type"):
        render.image_settings.media_type = "VIDEO"
    render.image_settings.file_format = "FFMPEG"
    ffmpeg = render.ffmpeg
    ffmpeg.format, ffmpeg.codec = "MPEG4", "H264"
    ffmpeg.audio_codec, ffmpeg.audio_channels = "AAC", "MONO"
    if hasattr(ffmpeg, "audio_mixrate"):
        ffmpeg.audio_mixrate = audio_rate


# --- actions and F-curves ----------------------------------------------------------------------

def is_slotted() -> bool:
    return "slots" in bpy.types.Action.bl_rna.properties


class ChannelWriter:
    """Creates F-curves on a new Action for one object, in groups, on every Action API shape."""

    def __init__(self, action, obj):
        self.action = action
        self.obj = obj
        self.slot = None
        self.channelbag = None
        if is_slotted():
            self.slot = action.slots.new(id_type="OBJECT", name=obj.name)
            layer = action.layers.new("Layer") if len(action.layers) == 0 else action.layers[0]
            strip = layer.strips.new(type="KEYFRAME") if len(layer.strips) == 0 else layer.strips[0]
            self.channelbag = strip.channelbag(self.slot, ensure=True)
            # 5.0: fcurves.new(data_path, index, group_name); 4.4/4.5: set fc.group afterwards
            self._group_param = "group_name" in (self.channelbag.fcurves.new.__doc__ or "")
        self._groups = {}

    def _group(self, name):
        groups = self.channelbag.groups if self.channelbag is not None else self.action.groups
        group = self._groups.get(name)
        if group is None:
            group = groups.get(name) if hasattr(groups, "get") else None
            if group is None:
                group = groups.new(name)
            self._groups[name] = group
        return group

    def fcurve(self, data_path, index, group):
        if self.channelbag is None:  # 4.2 legacy actions
            return self.action.fcurves.new(data_path, index=index, action_group=group)
        if self._group_param:
            return self.channelbag.fcurves.new(data_path, index=index, group_name=group)
        curve = self.channelbag.fcurves.new(data_path, index=index)
        curve.group = self._group(group)
        return curve


def assign_action(obj, action, slot=None):
    anim = obj.animation_data or obj.animation_data_create()
    anim.action = action
    if slot is not None and hasattr(anim, "action_slot"):
        anim.action_slot = slot


def action_fcurves(action, obj=None):
    """All F-curves of an Action for `obj` (its assigned slot, or every slot when none)."""
    if not is_slotted() or not hasattr(action, "layers"):
        return list(action.fcurves)
    slot = None
    if obj is not None and obj.animation_data is not None and obj.animation_data.action == action:
        slot = getattr(obj.animation_data, "action_slot", None)
    curves = []
    for layer in action.layers:
        for strip in layer.strips:
            if strip.type != "KEYFRAME":
                continue
            for bag in strip.channelbags:
                if slot is None or bag.slot == slot:
                    curves.extend(bag.fcurves)
    if not curves and hasattr(action, "fcurves"):
        try:
            curves = list(action.fcurves)
        except (AttributeError, RuntimeError):
            pass
    return curves


# --- NLA layering (keyframes.write_result) ----------------------------------------------------
# Kept apart from the rest of this module so that concurrent edits above merge cleanly.

def active_slot(anim):
    """The slot the active Action plays through (None on legacy Actions)."""
    return getattr(anim, "action_slot", None) if anim is not None else None


def set_strip_slot(strip, slot) -> None:
    """Make an NLA strip play `slot` of its Action (no-op on legacy Actions)."""
    if slot is not None and hasattr(strip, "action_slot"):
        try:
            strip.action_slot = slot
        except (AttributeError, TypeError, RuntimeError):
            pass


def strip_slot(strip):
    return getattr(strip, "action_slot", None)


def slot_fcurves(action, slot=None) -> list:
    """F-curves of `action` that play through `slot` (every slot's when None or on legacy Actions)."""
    if not is_slotted() or not hasattr(action, "layers"):
        return list(action.fcurves)
    curves = []
    for layer in action.layers:
        for strip in layer.strips:
            if strip.type == "KEYFRAME":
                for bag in strip.channelbags:
                    if slot is None or bag.slot == slot:
                        curves.extend(bag.fcurves)
    return curves
