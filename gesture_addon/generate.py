"""Generate, Blender side: read everything from the scene once (main thread) into a job.Job,
and write the results back (main thread). Nothing in the scene changes until `finish`."""
from dataclasses import dataclass, field

import bpy

from types import SimpleNamespace

import numpy as np

from . import keyframes, rig, sound, style_preview
from .job import Job, join_window
from ..core.errors import GestureError
from ..core.pipeline.directing import JOIN_MARGIN_S, sampled_window
from ..core.validation import ENERGY_RANGE, MAX_SEED
from ..core.motion.joints import BODY_JOINTS, BODY_PARENTS

LEG_BONES = ("UpLeg", "Leg", "Foot")
FINGER_JOINTS = tuple(j for j in BODY_JOINTS if "Hand" in j and not j.endswith("Hand"))   # LeftHandIndex1 ...


@dataclass
class Request:
    strip: str = ""
    armature: str = ""
    generator: str = ""        # "" = panel setting; else "DIFFUSION" | "FLOW"
    seed: int | None = None    # None = panel setting
    style_action: str = ""
    takes: int | None = None
    checkpoint: str | None = None
    write: dict = field(default_factory=dict)  # keyframes.WriteOptions fields set by the caller
    follow_keys: bool | None = None            # None = panel setting


@dataclass
class Prepared:
    job: Job
    obj: object
    strip_name: str
    options: keyframes.WriteOptions = field(default_factory=keyframes.WriteOptions)
    scene: object = None
    strip_timing: tuple = ()   # what the job was read from, checked again before writing (`finish`)
    style_name: str = ""       # the style reference Action (recorded on the takes)
    take: object = None        # Regenerate Range: the take Action whose range is replaced
    keyed: int = 0             # keyed poses the take follows


def write_options(settings, overrides: dict) -> keyframes.WriteOptions:
    """The panel's result settings, with what the caller set instead."""
    values = {name: getattr(settings, name) for name in ("placement", "keys", "tolerance", "blend_in",
                                                         "blend_out", "keep_previous", "edge_pose")}
    values.update(overrides)
    values["tolerance_deg"] = values.pop("tolerance")
    return keyframes.WriteOptions(**values)


def model_skeleton():
    """Names and parents of the joints a rig is mapped to: the generators' upper body and the
    whole body around it (core.rig.body: neck, head, clavicles, fingers, legs)."""
    return SimpleNamespace(names=list(BODY_JOINTS), parents=list(BODY_PARENTS))


def mapped_legs(mapping) -> list:
    """The sides ('Right', 'Left') whose thigh, shin and foot are all mapped."""
    return [side for side in ("Right", "Left") if all(f"{side}{part}" in mapping for part in LEG_BONES)]


def rigify_ik_legs(obj, mapping) -> list:
    """On a generated Rigify rig the legs follow their IK chain unless IK_FK = 1. Planted feet
    drive that chain: its foot and knee-target controls are keyed at rest (they hang from the
    rig's root, so the feet stay where they stand while the hips move). Returns those controls;
    `prepare` switches legs set to FK over to IK for the take (a constant IK_FK = 0)."""
    controls = []
    for suffix in ("L", "R"):
        holder = obj.pose.bones.get(f"thigh_parent.{suffix}")
        if holder is None or "IK_FK" not in holder.keys():
            continue
        controls += [n for n in (f"foot_ik.{suffix}", f"thigh_ik_target.{suffix}") if n in obj.pose.bones]
    return controls if mapped_legs(mapping) else []


def _resolve_armature(context, name):
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None or obj.type != "ARMATURE":
            raise GestureError(f"armature {name!r} not found; pass the name of an armature object.")
        return obj
    settings = context.scene.gesture
    if settings.armature is not None:
        return settings.armature
    obj = context.active_object if hasattr(context, "active_object") else None
    if obj is not None and obj.type == "ARMATURE":
        return obj
    arms = [o for o in context.scene.objects if o.type == "ARMATURE"]
    if len(arms) == 1:
        return arms[0]
    raise GestureError("no armature: select the rig to animate or set the armature in the Gesture panel.")


def _resolve_strip(scene, name):
    name = name or scene.gesture.strip
    if name:
        strip = sound.find_strip(scene, name)
        if strip is None:
            raise GestureError(f"sound strip {name!r} not found in scene {scene.name!r}; choose an existing strip.")
        return strip
    strip = sound.default_strip(scene)
    if strip is None:
        if sound.compat.sound_strips(scene):
            raise GestureError("every sound strip is muted; unmute the speech strip or choose one.")
        raise GestureError("no sound strip: add the speech as a sound strip in the Video Sequencer "
                           "(Add > Sound) or choose one in the Gesture panel.")
    return strip


def rigify_fk_switches(obj, mapping) -> dict:
    """On a generated Rigify rig the arms follow IK unless IK_FK = 1: key it in the new Action for
    every arm whose FK controls are driven (the rig's own setting stays as it is)."""
    constants = {}
    bones = set(mapping.values())
    for side in ("L", "R"):
        holder = obj.pose.bones.get(f"upper_arm_parent.{side}")
        if holder is not None and "IK_FK" in holder.keys() and f"upper_arm_fk.{side}" in bones:
            constants[holder.name] = {'["IK_FK"]': 1.0}
    return constants


def check_writable(obj) -> None:
    """Gestures can be written and saved on `obj` (not linked, not in Edit Mode), else a clear error."""
    if obj.library is not None:
        raise GestureError(f"armature {obj.name!r} is linked from {obj.library.filepath!r}: keys written on it are "
                           "not saved with this file. Make a library override first (Gesture panel > Make Library "
                           "Override, or Object > Library Override > Make) and generate on the override.")
    override = getattr(obj, "override_library", None)
    if override is not None and getattr(override, "is_system_override", False):
        raise GestureError(f"armature {obj.name!r} is a non-editable library override: make it editable "
                           "(Object > Library Override > Make Editable) and generate again.")
    if obj.mode == "EDIT":
        raise GestureError(f"armature {obj.name!r} is in Edit Mode: switch to Pose or Object Mode (Tab) so that "
                           "its bones are up to date, and generate again.")


def make_override(context, obj):
    """A library override of the linked armature `obj`, editable, in place of it in the scene."""
    if obj is None or obj.type != "ARMATURE":
        raise GestureError("select the linked armature to override.")
    if obj.library is None:
        raise GestureError(f"armature {obj.name!r} is not linked: it can be animated as it is.")
    override = obj.override_hierarchy_create(context.scene, context.view_layer, do_fully_editable=True)
    if override is None:
        raise GestureError(f"Blender could not make a library override of {obj.name!r}.")
    if context.scene.gesture.armature == obj:
        context.scene.gesture.armature = override
    return override


def _strip_timing(scene, strip):
    return (scene.name, strip.name, strip.frame_start, strip.frame_final_start, strip.frame_final_end,
            sound.compat.sound_offset(strip))


def prepare(context, request: Request) -> Prepared:
    scene = context.scene
    settings = scene.gesture
    obj = _resolve_armature(context, request.armature)
    check_writable(obj)
    strip = _resolve_strip(scene, request.strip)
    speech = sound.SoundStripAudio.from_strip(scene, strip)
    rest = rig.export_rest(obj)
    skeleton = model_skeleton()
    mapping = rig.mapping_for(obj, skeleton)
    if settings.body_parts == "UPPER":
        mapping_used = {j: b for j, b in mapping.items() if j != skeleton.names[0]}
    else:
        mapping_used = mapping
    if not mapping_used:
        raise GestureError(f"no bone of {obj.name!r} could be matched to the model's joints (hips, spine, arms). "
                           "Rename the bones after a common convention (Mixamo, Rigify, BVH/ZEGGS, UE) or "
                           "fill in the bone mapping in the Gesture panel.")
    kind = (request.generator or settings.generator).lower()
    checkpoint = settings.checkpoint if request.checkpoint is None else request.checkpoint
    checkpoint = bpy.path.abspath(checkpoint) if checkpoint else ""
    style_name = request.style_action
    style_action = bpy.data.actions.get(style_name) if style_name else settings.style_action
    if style_name and style_action is None:
        raise GestureError(f"style Action {style_name!r} not found; choose an Action of this file.")
    style = style_mapping = None
    if style_action is not None:
        style_rig = rig.find_action_rig(style_action, fallback=obj)
        if style_rig is None:
            raise GestureError(f"no armature in this file uses the bones of Action {style_action.name!r}; "
                               "import or keep the rig it was made for.")
        style = rig.read_action(style_action, style_rig, fps=sound.scene_fps(scene))
        style_mapping = {b: j for j, b in rig.mapping_for(style_rig, skeleton).items()}
        if not style_mapping:
            raise GestureError(f"the bones of {style_rig.name!r} (style reference) match no model joint; "
                               "fill in its bone mapping in the Gesture panel.")
    constants = rigify_fk_switches(obj, mapping)
    follow = settings.follow_keys if request.follow_keys is None else request.follow_keys
    keys = rig.keyed_poses(obj, keyframes.own_action(obj), set(mapping_used.values()), speech.frame_start,
                           speech.frame_count) if follow else {}
    planted = settings.legs == "PLANTED" and settings.body_parts == "ALL"
    ik_controls = rigify_ik_legs(obj, mapping) if planted else []
    for control in ik_controls:
        if control.startswith("foot_ik."):  # the feet on the IK chain for the take
            constants[f"thigh_parent.{control[-1]}"] = {'["IK_FK"]': 0.0}
    job = Job(
        audio=speech.audio, encoded=speech.encoded, encoded_first=speech.first,
        encoded_count=speech.sample_count, frame_start=speech.frame_start, frame_count=speech.frame_count,
        scene_fps=speech.fps, rig=rest, rotation_modes=rig.rotation_modes(obj, rest.names), mapping=mapping,
        generator=kind, checkpoint=checkpoint, seed=int(settings.seed if request.seed is None else request.seed),
        takes=int(settings.takes if request.takes is None else request.takes),
        steps=(None if settings.steps_auto else settings.steps) if kind == "diffusion" else None,
        temperature=(None if settings.temperature_auto else settings.temperature) if kind == "flow" else None,
        speech_adherence=settings.speech_adherence if kind == "diffusion" else None,
        pause_calm=settings.pause_calm, emphasis=settings.emphasis,
        style=style, style_mapping=style_mapping or {}, style_strength=settings.style_strength,
        body_parts=settings.body_parts, root_motion=settings.root_motion, constants=constants,
        legs=settings.legs, head=settings.head, hands=settings.hands, ik_controls=ik_controls,
        keys=keys, energy=scene_energy(scene, speech.frame_start, speech.frame_count))
    options = write_options(settings, request.write)
    if planted:  # the feet stay put only if the hips, thighs and shins are keyed close to the solved ones
        # (the foot's own rotation does not move the ankle: it keeps the general tolerance)
        options.chain_bones = tuple(mapping[j] for j in ["Hips"] + [f"{side}{part}" for side in mapped_legs(mapping)
                                                                    for part in LEG_BONES[:2]] if j in mapping)
    # short bones: a looser tolerance (gesture_addon.curves.FINGER_TOLERANCE_SCALE) moves the fingertips by millimetres
    options.finger_bones = tuple(bone for joint, bone in mapping.items() if joint in FINGER_JOINTS)
    if options.placement == "LAYER":
        job.settle_frames = keyframes.blend_frames(options, job.scene_fps, job.frame_count - 1)
    return Prepared(job, obj, strip.name, options, scene, _strip_timing(scene, strip),
                    style_action.name if style_action is not None else "", keyed=sum(len(p) for p in keys.values()))


def check_unchanged(prepared: Prepared) -> None:
    """The scene still holds what the job was read from (a UI generation runs while the user
    works): else a GestureError and nothing is written."""
    job = prepared.job
    try:
        obj, scene = prepared.obj, prepared.scene
        name = obj.name
        if scene is not None:
            scene.name  # noqa: B018 (raises ReferenceError once the scene is gone)
    except ReferenceError:
        raise GestureError("the armature or its scene was deleted (or another file opened) during the "
                           "generation; nothing was written.") from None
    if bpy.data.objects.get(name) != obj:
        raise GestureError(f"armature {name!r} was deleted during the generation; nothing was written.")
    check_writable(obj)
    if set(obj.data.bones.keys()) != set(job.rig.names) or rig.rotation_modes(obj, job.rig.names) != list(job.rotation_modes):
        raise GestureError(f"the bones of {name!r} changed during the generation (bones or rotation modes); "
                           "nothing was written: generate again.")
    if scene is not None and prepared.strip_timing:
        strip = sound.find_strip(scene, prepared.strip_name)
        if strip is None:
            raise GestureError(f"sound strip {prepared.strip_name!r} was deleted during the generation; "
                               "nothing was written.")
        if _strip_timing(scene, strip) != prepared.strip_timing:
            raise GestureError(f"sound strip {prepared.strip_name!r} was moved or trimmed during the generation; "
                               "nothing was written: generate again for its new place.")


def finish(prepared: Prepared, results) -> keyframes.Written:
    job = prepared.job
    check_unchanged(prepared)
    written = keyframes.write_result(prepared.obj, prepared.strip_name, job.frame_start, job.scene_fps, results,
                                     [f"seed {result.seed}" for result in results], prepared.options)
    for action, result in zip(written.actions, results):   # what the Style Reference panel compares
        style_preview.record_take(action, result, job, prepared.style_name)
        action[keyframes.TAG_FOLLOWED] = int(bool(job.keys))
    return written


# --- directing: energy, keyed poses, Regenerate Range -------------------------------------------

ENERGY_PATH = "gesture.energy"
# how far beyond a regenerated range an old key may carry its join (core.pipeline.directing's
# JOIN_MARGIN_S where no key lies that far): nothing further from the range changes
JOIN_REACH_S = 0.5


def scene_energy(scene, frame_start: int, frame_count: int):
    """The scene's Energy on each frame of the strip (its F-curve where it is animated), or None
    where it is 1 on every frame."""
    curve = None
    anim = scene.animation_data
    if anim is not None and anim.action is not None:
        curve = next((c for c in keyframes.compat.action_fcurves(anim.action, scene) if c.data_path == ENERGY_PATH
                      and not c.mute), None)
    if curve is not None:
        values = np.array([curve.evaluate(float(f)) for f in range(frame_start, frame_start + frame_count)])
    else:
        values = np.full(frame_count, float(scene.gesture.energy))
    values = np.clip(values, *ENERGY_RANGE)   # a curve's Bezier overshoot: the property's own range
    return None if np.all(values == 1.0) else values


def keyed_in_strip(context):
    """(keyed poses, keyed bones, baked bones) of the rig's own Action on mapped bones within the
    strip (the panel's note beside Follow My Keys; rig.baked: not followed), or None without a
    rig or strip."""
    scene = context.scene
    try:
        obj = _resolve_armature(context, "")
        strip = _resolve_strip(scene, "")
    except GestureError:
        return None
    first = int(strip.frame_final_start)
    bones = set(rig.mapping_for(obj, model_skeleton()).values())
    count = int(strip.frame_final_end) - first
    found = rig.keyed_frames(obj, keyframes.own_action(obj), bones, first, count)
    followed = [frames for _curves, frames in found.values() if not rig.baked(frames, count)]
    return sum(len(frames) for frames in followed), len(followed), len(found) - len(followed)


_defaults = {}   # {config file identity: {"steps": .., "temperature": ..}}


def checkpoint_defaults(kind: str, checkpoint: str = "") -> dict:
    """The sampling defaults of the checkpoint Generate would use (steps, temperature), read from
    its config beside it (no model loaded); {} when there is none."""
    import json
    from pathlib import Path

    from ..core.models.generator import DEFAULT_CHECKPOINTS

    path = Path(bpy.path.abspath(checkpoint)) if checkpoint else DEFAULT_CHECKPOINTS.get(kind.lower())
    if path is None:
        return {}
    config = path.with_name(path.name.replace(".safetensors", ".config.json"))
    try:
        key = (str(config), config.stat().st_mtime_ns)
    except OSError:
        return {}
    if key not in _defaults:
        try:
            data = json.loads(config.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            data = {}
        _defaults.clear()
        _defaults[key] = {name: data[field] for name, field in (("steps", "default_steps"),
                                                                  ("temperature", "default_temperature"))
                          if field in data}
    return _defaults[key]


def take_seed(action, fallback: int = 0) -> int:
    label = str(action.get(keyframes.TAG_TAKE, ""))
    return int(label.split()[-1]) if label.startswith("seed ") and label.split()[-1].isdigit() else fallback


def prepare_range(context, request: Request, frame_first: int, frame_last: int) -> Prepared:
    """Regenerate Range: the job of a new sample (request.seed; None = the take's seed plus the
    ranges regenerated so far plus one) for the playing take of the strip, frames frame_first ..
    frame_last (scene frames, both regenerated), joined to the take around it; the keyed poses it
    followed are followed again inside the range."""
    scene = context.scene
    obj = _resolve_armature(context, request.armature)
    strip = _resolve_strip(scene, request.strip)
    take = next((t for t in keyframes.result_takes(obj, strip.name) if t.active), None)
    if take is None:
        raise GestureError(f"no take of sound strip {strip.name!r} plays on {obj.name!r}: Generate first, "
                           "or play one of its takes (Result and Takes).")
    action = take.action
    seed = request.seed
    if seed is None:
        seed = min(take_seed(action) + int(action.get(keyframes.TAG_REGENERATED, 0)) + 1, MAX_SEED)
    followed = bool(action.get(keyframes.TAG_FOLLOWED, 0))
    prepared = prepare(context, Request(strip=strip.name, armature=obj.name, generator=request.generator, seed=seed,
                                        style_action=request.style_action, takes=1, checkpoint=request.checkpoint,
                                        write=request.write, follow_keys=followed))
    job = prepared.job
    first, last = int(frame_first), int(frame_last)
    strip_last = job.frame_start + job.frame_count - 1
    if last < first:
        raise GestureError(f"the range to regenerate ends (frame {last}) before it starts (frame {first}).")
    if last < job.frame_start or first > strip_last:
        raise GestureError(f"frames {first}-{last} lie outside the take of {strip.name!r} (frames "
                           f"{job.frame_start}-{strip_last}): set the preview range over the part to regenerate.")
    first, last = max(first, job.frame_start), min(last, strip_last)
    prepared.job = range_job(obj, action, job, first - job.frame_start, last - job.frame_start + 1)
    prepared.take = action
    return prepared


def range_job(obj, action, job: Job, first: int, stop: int) -> Job:
    """The job that regenerates frames [first, stop) (from job.frame_start) of the take `action`:
    joined to the take around them (keyframes.join_windows), and sampled only over the frames that
    may change and a little speech either side (core.pipeline.directing.sampled_window), with the
    take's values there."""
    job.regenerate = (first, stop)
    margin, reach = (int(round(s * job.scene_fps)) for s in (JOIN_MARGIN_S, JOIN_REACH_S))
    job.join = keyframes.join_windows(obj, action, job.frame_start, job.frame_count, first, stop, margin, reach)
    # as far as any group's join may reach, whatever the take's keys: every regeneration of the
    # range samples the same speech, whose features then come from the speech cache
    job = job.window(*sampled_window(job.frame_count, first - reach, stop + reach, job.scene_fps))
    job.previous = _take_values(obj, action, job)
    return job


def _take_values(obj, action, job) -> dict:
    """{bone: {path: (frame_count, k)}}: what the take plays on the job's frames, per channel
    group, evaluated where joining the range reads it (the three frames at each end of the group's
    join window, core.pipeline.directing.join_rotations) and linear between them."""
    groups = {}
    for curve in keyframes.compat.action_fcurves(action, obj):
        bone, path = rig._bone_of(curve.data_path)
        if bone is not None and path in ("rotation_quaternion", "rotation_euler", "rotation_axis_angle", "location"):
            groups.setdefault(bone, {}).setdefault(path, {})[curve.array_index] = curve
    values = {}
    for bone, entry in groups.items():
        for path, curves in entry.items():
            width = 4 if path != "rotation_euler" and path != "location" else 3
            if sorted(curves) != list(range(width)):
                continue
            first, stop = join_window(job, bone, path)
            ends = sorted({min(max(f, 0), job.frame_count - 1)
                           for f in (first - 1, first, first + 1, stop - 2, stop - 1, stop)})
            known = np.array([[curves[i].evaluate(float(job.frame_start + f)) for i in range(width)] for f in ends])
            frames = np.arange(job.frame_count)
            values.setdefault(bone, {})[path] = np.stack([np.interp(frames, ends, known[:, i]) for i in range(width)], 1)
    return values


def finish_range(prepared: Prepared, results) -> int:
    """The regenerated range written into the take (keyframes.replace_range); returns the keys written."""
    job = prepared.job
    check_unchanged(prepared)
    action = prepared.take
    try:
        action.name  # noqa: B018 (raises ReferenceError once the Action is gone)
    except ReferenceError:
        raise GestureError("the take was deleted during the generation; nothing was written.") from None
    if keyframes.playing_take(prepared.obj) is not action:
        raise GestureError(f"another take plays on {prepared.obj.name!r} now; nothing was written: "
                           "regenerate the range again.")
    result = results[0]
    read = {}   # the take's keys, read once for the edit check and the replacing
    unedited = not keyframes.is_edited(action, read)
    written = keyframes.replace_range(prepared.obj, action, job.frame_start, job.join, result.channels,
                                      prepared.options, read)
    action[keyframes.TAG_REGENERATED] = int(action.get(keyframes.TAG_REGENERATED, 0)) + 1
    if unedited:   # the range is ours: the take still counts as unedited
        action[keyframes.TAG_FINGERPRINT] = keyframes.fingerprint(action, read)
    return written
