"""The bpy-free half of Generate: a Job (plain arrays read from the scene once) -> per-bone channel
arrays for every take. Runs in Blender's main thread (headless), in a worker thread (UI, torch in
process) or in a worker process on another interpreter (see runner.py / worker.py).

No bpy here: only numpy and the add-on's core.
"""
from dataclasses import dataclass, field

import numpy as np

from ..core import retarget as rt
from ..core.audio import n_frames
from ..core.errors import GestureError, RetargetError
from ..core.motion import Motion
from ..core.skeleton import Skeleton

BODY_PARTS = ("UPPER", "ALL")
ROOT_MOTION = ("IN_PLACE", "KEEP")
ROTATION_PATH = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}


def _load_generator(kind, checkpoint):
    from ..core.generator import load_generator

    return load_generator(kind, checkpoint or None)


# Tests replace this with a test double; the add-on always loads a real checkpoint.
load_generator_hook = _load_generator


@dataclass
class Job:
    audio: np.ndarray                 # float32 mono 16 kHz: exactly the strip's visible audio
    frame_start: int                  # first visible scene frame (keys start here)
    frame_count: int                  # visible scene frames (keys on frame_start .. +count-1)
    scene_fps: float
    rig: rt.ArmatureRest
    rotation_modes: list              # one per bone of `rig`
    mapping: dict                     # {model joint: bone name}
    generator: str = "diffusion"      # "diffusion" | "flow"
    checkpoint: str = ""
    seed: int = 0
    takes: int = 1
    steps: int | None = None
    temperature: float | None = None
    style: Motion | None = None       # on an armature_skeleton of the style rig
    style_mapping: dict = field(default_factory=dict)  # {style bone: model joint}
    style_strength: float = 1.0
    body_parts: str = "ALL"
    root_motion: str = "IN_PLACE"

    # --- exchange with a worker process: arrays + JSON, no pickle --------------------------
    def to_arrays(self) -> dict:
        import json

        meta = {k: getattr(self, k) for k in ("frame_start", "frame_count", "scene_fps", "rotation_modes",
                                              "mapping", "generator", "checkpoint", "seed", "takes", "steps",
                                              "temperature", "style_mapping", "style_strength",
                                              "body_parts", "root_motion")}
        meta["rig_names"] = self.rig.names
        arrays = {"audio": self.audio, "rig_parents": self.rig.parents,
                  "rig_matrix_local": self.rig.matrix_local, "rig_matrix_world": self.rig.matrix_world}
        if self.style is not None:
            s = self.style
            meta["style"] = {"skeleton": s.skeleton.to_dict(), "fps": s.fps}
            arrays["style_rotations"] = s.rotations
            arrays["style_root"] = s.root_positions
            if s.translations is not None:
                arrays["style_translations"] = s.translations
        arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        return arrays

    @classmethod
    def from_arrays(cls, arrays) -> "Job":
        import json

        meta = json.loads(bytes(arrays["meta"]).decode())
        rig = rt.ArmatureRest(meta.pop("rig_names"), arrays["rig_parents"], arrays["rig_matrix_local"],
                              arrays["rig_matrix_world"])
        style = None
        style_meta = meta.pop("style", None)
        if style_meta:
            style = Motion(Skeleton.from_dict(style_meta["skeleton"]), arrays["style_rotations"],
                           arrays["style_root"], style_meta["fps"],
                           arrays["style_translations"] if "style_translations" in arrays else None)
        return cls(audio=np.asarray(arrays["audio"], dtype=np.float32), rig=rig, style=style, **meta)


@dataclass
class TakeResult:
    channels: dict      # {bone name: {data path: (frame_count, k) float array}}
    model_motion: Motion  # the generator's output (model skeleton, model fps)


def rotation_path(mode: str) -> str:
    return ROTATION_PATH.get(mode, "rotation_euler")


def model_style(job: Job, skeleton: Skeleton):
    """The style Action's motion retargeted onto the model skeleton (None without a style)."""
    if job.style is None:
        return None
    mapping = job.style_mapping or None
    try:
        return rt.retarget_motion(job.style, skeleton, mapping)
    except RetargetError as error:
        raise GestureError(f"the style reference cannot be read onto the model skeleton: {error}") from error


def take_channels(job: Job, motion: Motion, target: Skeleton | None = None) -> dict:
    """One generated take (model skeleton) -> channel arrays for the rig's mapped bones."""
    target = target or rt.armature_skeleton(job.rig)
    mapping = dict(job.mapping)
    if job.body_parts == "UPPER":
        root_name = motion.skeleton.names[0]
        mapping.pop(root_name, None)
    mapping = {j: b for j, b in mapping.items() if b in job.rig.names and j in motion.skeleton.names}
    if not mapping:
        raise GestureError("none of the model joints is mapped onto a bone of the armature. "
                           "Use 'Detect Mapping' in the Gesture panel or fill in the bone mapping.")
    resampled = motion.resample(job.scene_fps, frames=job.frame_count)
    keep_root = job.root_motion == "KEEP" and motion.skeleton.names[0] in mapping
    out = rt.retarget_motion(resampled, target, mapping, root_motion=keep_root)
    channels = {}
    # unmapped bones between mapped ones are keyed at rest: the retarget assumes their rest pose,
    # and a stale pose left by an earlier Action must not bend the chain
    for k in between_bones(job.rig, set(mapping.values())):
        mode = job.rotation_modes[k]
        channels[job.rig.names[k]] = {rotation_path(mode): rt.bone_channels(np.zeros((job.frame_count, 3)), mode)}
    for bone in mapping.values():
        k = job.rig.names.index(bone)
        mode = job.rotation_modes[k]
        entry = {rotation_path(mode): rt.bone_channels(out.rotations[:, k + 1], mode)}
        if keep_root and bone == mapping.get(motion.skeleton.names[0]):
            loc = rt.bone_location(out, k + 1, job.rig.object_scale)
            if loc is not None:
                entry["location"] = loc
        channels[bone] = entry
    return channels


def between_bones(rig: rt.ArmatureRest, mapped: set) -> list:
    """Indices of unmapped bones with a mapped ancestor and a mapped descendant."""
    count = len(rig.names)
    is_mapped = [n in mapped for n in rig.names]
    has_mapped_ancestor = [False] * count
    for k in range(count):  # parents first
        p = int(rig.parents[k])
        has_mapped_ancestor[k] = p >= 0 and (is_mapped[p] or has_mapped_ancestor[p])
    has_mapped_descendant = [False] * count
    for k in reversed(range(count)):
        p = int(rig.parents[k])
        if p >= 0 and (is_mapped[k] or has_mapped_descendant[k]):
            has_mapped_descendant[p] = True
    return [k for k in range(count) if not is_mapped[k] and has_mapped_ancestor[k] and has_mapped_descendant[k]]


def run_job(job: Job, progress=None, should_cancel=None) -> list:
    """Generate every take and convert it; raises GestureError / Cancelled. No bpy."""
    report = progress or (lambda fraction, message: None)
    if job.frame_count < 1:
        raise GestureError("the sound strip shows no frames: extend it on the timeline.")
    report(0.02, "loading the generator")
    generator = load_generator_hook(job.generator, job.checkpoint)
    style = model_style(job, generator.skeleton) if job.generator == "flow" else None

    def inner(fraction, message):
        report(0.05 + 0.85 * float(fraction), message)

    kwargs = dict(seed=int(job.seed), takes=max(1, int(job.takes)), style=style,
                  progress=inner, should_cancel=should_cancel)
    if job.steps:
        kwargs["steps"] = int(job.steps)
    if job.temperature is not None:
        kwargs["temperature"] = float(job.temperature)
    if style is not None:
        kwargs["style_strength"] = float(job.style_strength)
    motions = generator.generate(job.audio, **kwargs)
    expected = n_frames(len(job.audio), generator.fps)
    target = rt.armature_skeleton(job.rig)
    results = []
    for number, motion in enumerate(motions):
        if motion.num_frames != expected:
            raise GestureError(f"the generator returned {motion.num_frames} frames for {expected} expected; "
                               "the checkpoint does not match this add-on version.")
        if not np.isfinite(motion.rotations).all() or not np.isfinite(motion.root_positions).all():
            raise GestureError("the generator produced non-finite values; the checkpoint is damaged. "
                               "Choose the bundled checkpoint or retrain.")
        report(0.9 + 0.1 * number / len(motions), f"retargeting take {number + 1}")
        results.append(TakeResult(take_channels(job, motion, target), motion))
    report(1.0, "done")
    return results


def results_to_arrays(results) -> dict:
    """Results -> flat arrays for the worker-process exchange."""
    import json

    arrays, index = {}, []
    for t, result in enumerate(results):
        for bone, entry in result.channels.items():
            for path, values in entry.items():
                key = f"c{len(index)}"
                arrays[key] = values
                index.append([t, bone, path, key])
        m = result.model_motion
        arrays[f"m{t}_rot"] = m.rotations
        arrays[f"m{t}_root"] = m.root_positions
        index.append([t, "__model__", json.dumps({"skeleton": m.skeleton.to_dict(), "fps": m.fps}), ""])
    arrays["index"] = np.frombuffer(json.dumps(index).encode(), dtype=np.uint8)
    return arrays


def results_from_arrays(arrays) -> list:
    import json

    index = json.loads(bytes(arrays["index"]).decode())
    takes = {}
    for t, bone, path, key in index:
        entry = takes.setdefault(t, [{}, None])
        if bone == "__model__":
            meta = json.loads(path)
            entry[1] = Motion(Skeleton.from_dict(meta["skeleton"]), arrays[f"m{t}_rot"], arrays[f"m{t}_root"],
                              meta["fps"])
        else:
            entry[0].setdefault(bone, {})[path] = np.asarray(arrays[key])
    return [TakeResult(channels, motion) for _t, (channels, motion) in sorted(takes.items())]
