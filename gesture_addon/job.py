"""The bpy-free half of Generate: a Job (plain arrays read from the scene once) -> per-bone channel
arrays for every take. Runs in Blender's main thread (headless), in a worker thread (UI, torch in
process) or in a worker process on another interpreter (see runner.py / worker.py).

No bpy here: only numpy and the add-on's core.
"""
from __future__ import annotations

import functools
import threading
from dataclasses import dataclass, field, replace

import numpy as np

from . import rig_channels as rc
from ..core.rig import retarget as rt
from ..core.speech.audio import SAMPLE_RATE, n_frames, visible_audio
from ..core.errors import GestureError, RetargetError

ROTATION_PATH = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}


def _checkpoint_identity(path) -> tuple:
    """What says a checkpoint changed: the weights' and the config's paths, sizes and times."""
    from pathlib import Path

    path = Path(path)
    files = [path, path.with_name(path.name.replace(".safetensors", ".config.json"))]
    return tuple((str(f), f.stat().st_size, f.stat().st_mtime_ns) if f.is_file() else (str(f),) for f in files)


_loaded = {}  # the last generator loaded: {(kind, checkpoint identity): generator}


def _cache_key(kind, checkpoint):
    from ..core.models.generator import DEFAULT_CHECKPOINTS

    path = checkpoint or DEFAULT_CHECKPOINTS.get(kind)
    return (kind, _checkpoint_identity(path)) if path else None


def generator_loaded(kind, checkpoint) -> bool:
    """Whether this process holds the generator for `kind` / `checkpoint` (unchanged) already."""
    return _cache_key(kind, checkpoint) in _loaded


def _load_generator(kind, checkpoint):
    """The generator for `kind` and `checkpoint`, kept loaded between Generates (the same process
    loads it again only when the checkpoint file changes)."""
    from ..core.models.generator import DEFAULT_CHECKPOINTS, load_generator

    bundled = DEFAULT_CHECKPOINTS.get(kind)
    if not checkpoint and bundled is not None and not bundled.is_file():
        raise GestureError(f"the bundled {kind} model is missing from this installation ({bundled}); "
                           "choose a checkpoint file in the Gesture panel or reinstall the extension.")
    key = _cache_key(kind, checkpoint)
    if key is None:
        return load_generator(kind, None)  # an unknown kind: its clear error
    with _loading:   # a Generate during the preloading waits for its model instead of loading another
        if key not in _loaded:
            generator = load_generator(kind, checkpoint or None)
            _loaded.clear()  # one model in memory at a time
            _loaded[key] = generator
        return _loaded[key]


_loading = threading.Lock()


# Tests replace this with a test double; the add-on always loads a real checkpoint.
load_generator_hook = _load_generator

# a second of quiet speech-like noise: the warm-up Generate of the preloading
WARM_UP_SECONDS = 1.0


def warm_up(generator):
    """One short generation on noise: everything a Generate imports or loads on first use (the
    VAD's weights, Praat, scipy, the body model, the retargeting) is then in memory."""
    from ..core.pipeline.generate import generate_takes
    from ..core.rig.transfer import body_on_rig  # noqa: F401 - imported for the first Generate
    from ..core.speech.audio import SAMPLE_RATE

    noise = np.random.default_rng(0).normal(0.0, 0.05, int(WARM_UP_SECONDS * SAMPLE_RATE)).astype(np.float32)
    generate_takes(generator, noise, seed=0)


class Preloader:
    """Imports torch and loads a generator in a daemon thread before the first Generate asks for
    it (the add-on starts it when it is enabled and when the panel is first drawn, never under
    `blender -b`). A failure is kept in `error` for the panel; Generate then loads the model
    itself and reports what goes wrong."""

    def __init__(self):
        self._lock = threading.Lock()
        self._thread = None
        self._key = None
        self.error = None

    def asked(self, kind: str, checkpoint: str) -> bool:
        """Whether `kind` / `checkpoint` is loaded, or was preloaded already (a failure is not retried)."""
        return (kind, checkpoint) == self._key or generator_loaded(kind, checkpoint)

    def start(self, kind: str = "diffusion", checkpoint: str = "") -> bool:
        """Begin loading `kind` / `checkpoint` unless it is loaded or loading; never waits (draw()
        calls it). True when a thread was started."""
        with self._lock:
            if self.asked(kind, checkpoint):
                return False
            if self._thread is not None and self._thread.is_alive():
                return False   # one at a time: the panel asks again on its next draw
            self._key, self.error = (kind, checkpoint), None
            self._thread = threading.Thread(target=self._main, args=(kind, checkpoint), daemon=True,
                                            name="gesture preload")
            self._thread.start()
            return True

    def _main(self, kind, checkpoint):
        try:
            warm_up(load_generator_hook(kind, checkpoint))
        except Exception as error:  # noqa: BLE001 - shown by the panel; Generate reports its own
            self.error = str(error) if isinstance(error, GestureError) else f"{type(error).__name__}: {error}"

    @property
    def loading(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def join(self, timeout=None):
        thread = self._thread
        if thread is not None:
            thread.join(timeout)


preloader = Preloader()


@dataclass
class StyleSource:
    """Pose-bone channels of an Action as plain arrays: {bone index: (T, k)} rotation values in each
    bone's rotation mode, optional locations, sampled at `fps`."""
    rig: rc.ArmatureRest
    modes: list
    values: dict
    locations: dict
    fps: float

    def motion(self):
        basis = np.zeros((next(iter(self.values.values())).shape[0], len(self.rig.names), 3))
        for k, values in self.values.items():
            basis[:, int(k)] = rc.channels_to_expmap(values, self.modes[int(k)])
        return rc.armature_motion(self.rig, basis, self.fps, {int(k): v for k, v in self.locations.items()} or None)


def job_audio(job) -> np.ndarray:
    if job.audio is not None:
        return job.audio
    from ..core.speech.audio import load_audio
    from ..core.errors import AudioError

    try:
        return visible_audio(load_audio(job.encoded), job.encoded_first, job.encoded_count)
    except AudioError as error:
        raise GestureError(f"cannot read the speech: {error}") from error


@dataclass
class Job:
    audio: np.ndarray | None          # float32 mono 16 kHz: exactly the strip's visible audio
    frame_start: int                  # first visible scene frame (keys start here)
    frame_count: int                  # visible scene frames (keys on frame_start .. +count-1)
    scene_fps: float
    rig: rc.ArmatureRest
    rotation_modes: list              # one per bone of `rig`
    mapping: dict                     # {model joint: bone name}
    generator: str = "diffusion"      # "diffusion" | "flow"
    checkpoint: str = ""
    seed: int = 0
    takes: int = 1
    steps: int | None = None
    temperature: float | None = None
    speech_adherence: float | None = None  # diffusion: classifier-free guidance (None: checkpoint default)
    pause_calm: float | None = None   # core.pipeline.rhythm (None: the checkpoint's default)
    emphasis: float | None = None
    style: StyleSource | None = None  # the style reference Action as read from the scene
    style_mapping: dict = field(default_factory=dict)  # {style bone: model joint}
    constants: dict = field(default_factory=dict)  # {bone: {data path: value}} held for the take
                                      # (e.g. Rigify's '["IK_FK"]' = 1.0 so the FK controls drive the arms)
    encoded: bytes | None = None      # the sound file's bytes when Blender cannot decode (no soundfile)
    encoded_first: int = 0            # first 16 kHz sample of the visible audio in the decoded file
    encoded_count: int = 0
    style_strength: float = 1.0
    body_parts: str = "ALL"
    root_motion: str = "IN_PLACE"
    legs: str = "PLANTED"             # "PLANTED" | "FOLLOW" | "UNTOUCHED" (core.rig.transfer)
    head: bool = True                 # neck and head from core.rig.body
    hands: bool = True                # fingers from core.rig.body
    ik_controls: list = field(default_factory=list)  # the rig's own leg IK controls, keyed at rest
                                      # (a generated Rigify rig: its IK holds the planted feet)
    settle_frames: tuple = (0.0, 0.0)  # frames at the start / end where the NLA strip blends with
                                      # the rig's own pose: the hips hold it there (core.rig.legs.settle_hips)
    # directing (core.pipeline.directing): the rig's own keyed poses {bone: {frame: channel values
    # in the bone's rotation mode}} (frames from frame_start), the energy on each frame, and a
    # range (first, stop) to regenerate in the take `previous` {bone: {path: (frame_count, k)}},
    # each channel group joined to it over its own frames `join` {bone: {path: (first, stop)}}
    keys: dict = field(default_factory=dict)
    energy: np.ndarray | None = None
    regenerate: tuple = ()
    previous: dict = field(default_factory=dict)
    join: dict = field(default_factory=dict)

    def window(self, first: int, stop: int) -> "Job":
        """This job over its frames [first, stop) only, as if the strip began at `first`: the
        speech cut to them and every frame-indexed field moved (a regenerated range samples the
        frames it may change, not the whole strip). The hips settle only at the strip's own ends."""
        first, stop = max(0, int(first)), min(self.frame_count, int(stop))
        offset = int(round(first / self.scene_fps * SAMPLE_RATE))
        count = int(round((stop - first) / self.scene_fps * SAMPLE_RATE))
        audio = None if self.audio is None else visible_audio(self.audio, offset, count)
        return replace(
            self, audio=audio, frame_start=self.frame_start + first, frame_count=stop - first,
            encoded_first=self.encoded_first + offset if self.encoded is not None else self.encoded_first,
            encoded_count=count if self.encoded is not None else self.encoded_count,
            keys={bone: {f - first: v for f, v in poses.items() if first <= f < stop} for bone, poses in self.keys.items()},
            energy=None if self.energy is None else np.asarray(self.energy)[first:stop],
            settle_frames=(self.settle_frames[0] if first == 0 else 0.0,
                           self.settle_frames[1] if stop == self.frame_count else 0.0),
            regenerate=tuple(f - first for f in self.regenerate),
            previous={bone: {path: v[first:stop] for path, v in entry.items()} for bone, entry in self.previous.items()},
            join={bone: {path: (a - first, b - first) for path, (a, b) in entry.items()} for bone, entry in self.join.items()})

    # --- exchange with a worker process: arrays + JSON, no pickle --------------------------
    def to_arrays(self) -> dict:
        import json

        meta = {k: getattr(self, k) for k in ("frame_start", "frame_count", "scene_fps", "rotation_modes",
                                              "mapping", "generator", "checkpoint", "seed", "takes", "steps",
                                              "temperature", "speech_adherence", "pause_calm", "emphasis", "style_mapping", "style_strength",
                                              "body_parts", "root_motion", "constants", "legs", "head",
                                              "hands", "ik_controls", "settle_frames", "regenerate", "join")}
        meta["keys"] = {bone: {str(f): [float(x) for x in v] for f, v in poses.items()} for bone, poses in self.keys.items()}
        meta["previous"] = [[bone, path] for bone, entry in self.previous.items() for path in entry]
        meta["rig_names"] = self.rig.names
        meta.update(encoded_first=self.encoded_first, encoded_count=self.encoded_count)
        arrays = {"rig_parents": self.rig.parents,
                  "rig_matrix_local": self.rig.matrix_local, "rig_matrix_world": self.rig.matrix_world}
        if self.audio is not None:
            arrays["audio"] = self.audio
        if self.energy is not None:
            arrays["energy"] = np.asarray(self.energy, dtype=np.float64)
        for number, (bone, path) in enumerate(meta["previous"]):
            arrays[f"previous{number}"] = self.previous[bone][path]
        if self.encoded is not None:
            arrays["encoded"] = np.frombuffer(self.encoded, dtype=np.uint8)
        if self.style is not None:
            st = self.style
            meta["style"] = {"names": st.rig.names, "modes": st.modes, "fps": st.fps,
                             "values": sorted(int(k) for k in st.values),
                             "locations": sorted(int(k) for k in st.locations)}
            arrays["style_parents"] = st.rig.parents
            arrays["style_matrix_local"] = st.rig.matrix_local
            arrays["style_matrix_world"] = st.rig.matrix_world
            for k, v in st.values.items():
                arrays[f"style_v{int(k)}"] = v
            for k, v in st.locations.items():
                arrays[f"style_l{int(k)}"] = v
        arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        return arrays

    @classmethod
    def from_arrays(cls, arrays) -> "Job":
        import json

        meta = json.loads(bytes(arrays["meta"]).decode())
        rig = rc.ArmatureRest(meta.pop("rig_names"), arrays["rig_parents"], arrays["rig_matrix_local"],
                              arrays["rig_matrix_world"])
        style = None
        sm = meta.pop("style", None)
        if sm:
            style_rig = rc.ArmatureRest(sm["names"], arrays["style_parents"], arrays["style_matrix_local"],
                                        arrays["style_matrix_world"])
            style = StyleSource(style_rig, sm["modes"], {k: arrays[f"style_v{k}"] for k in sm["values"]},
                                {k: arrays[f"style_l{k}"] for k in sm["locations"]}, sm["fps"])
        audio = np.asarray(arrays["audio"], dtype=np.float32) if "audio" in arrays else None
        encoded = bytes(arrays["encoded"]) if "encoded" in arrays else None
        meta["keys"] = {bone: {int(f): v for f, v in poses.items()} for bone, poses in meta["keys"].items()}
        previous = {}
        for number, (bone, path) in enumerate(meta.pop("previous")):
            previous.setdefault(bone, {})[path] = np.asarray(arrays[f"previous{number}"])
        meta["regenerate"] = tuple(meta["regenerate"])
        meta["join"] = {bone: {path: tuple(w) for path, w in entry.items()} for bone, entry in meta["join"].items()}
        energy = np.asarray(arrays["energy"]) if "energy" in arrays else None
        return cls(audio=audio, encoded=encoded, rig=rig, style=style, energy=energy, previous=previous, **meta)


@dataclass
class TakeResult:
    channels: dict      # {bone name: {data path: (frame_count, k) float array}}
    model_motion: object  # core Motion: the generator's output (None when made in a worker process)
    statistics: dict | None = None        # core.pipeline.style statistics of the take (model skeleton)
    plain_statistics: dict | None = None  # those of the same take without the style (= statistics
                                          # when it had none): what the style changed
    seed: int = 0                         # the seed that makes this take alone (its label)
    window: tuple = ()                    # a regenerated range: the frames (first, stop) that changed


def rotation_path(mode: str) -> str:
    return ROTATION_PATH.get(mode, "rotation_euler")


def model_style(job: Job, skeleton, fps: float):
    """The style Action's motion retargeted onto the model skeleton at the model fps."""
    return None if job.style is None else style_motion(job.style, job.style_mapping, skeleton, fps)


def style_motion(source: StyleSource, mapping: dict, skeleton, fps: float):
    """A reference Action's channels -> its Motion on the model skeleton at `fps`."""
    try:
        motion = source.motion()
        if abs(motion.fps - fps) > 1e-9:
            motion = motion.resample(fps)
        return rt.retarget_motion(motion, skeleton, mapping or None)
    except RetargetError as error:
        raise GestureError(f"the style reference cannot be read onto the model skeleton: {error}") from error


def reference_statistics(source: StyleSource, mapping: dict) -> dict:
    """core.pipeline.style statistics of a reference Action as the generators measure it (on the model
    skeleton at their rate). numpy only: the panel computes it without torch."""
    from ..core.pipeline import style
    from ..core.motion.zeggs import zeggs_upper9_skeleton

    skeleton = zeggs_upper9_skeleton()
    return style.reference_statistics(style_motion(source, mapping, skeleton, style.STATISTICS_FPS),
                                      skeleton, style.STATISTICS_FPS)


def take_statistics(motion) -> dict | None:
    """core.pipeline.style statistics of a generated take; None for a motion without the model's arms."""
    from ..core.pipeline.style import style_statistics

    try:
        return style_statistics(motion)
    except GestureError:
        return None


def take_channels(job: Job, full, target=None) -> dict:
    """One take's whole body (core.pipeline.generate.Take.body) -> channel arrays for the rig's
    bones, transferred by core.rig.transfer."""
    from ..core.motion.motion import catmull_rom
    from ..core.rig.transfer import body_on_rig

    target = target or rc.armature_skeleton(job.rig)
    mapping = {j: b for j, b in job.mapping.items() if b in job.rig.names and j in full.skeleton.names}
    if not mapping:
        raise GestureError("none of the model joints is mapped onto a bone of the armature. "
                           "Use 'Detect Mapping' in the Gesture panel or fill in the bone mapping.")
    # the joints no bone maps (fingertips, toes, end sites) go first: about a third of the whole
    # body's joints, none of which the transfer reads
    model = full.pruned(mapping)
    # the transfer runs at the generator's rate (its frames carry all of the motion, a third fewer
    # than a 30 fps scene's), then the keyed channels are resampled to the scene's frames
    step = model.fps / job.scene_fps
    result = body_on_rig(model, target, mapping, legs=job.legs,
                         head=job.head, hands=job.hands, root=job.root_motion,
                         drive_hips=job.body_parts == "ALL", ik_legs=bool(job.ik_controls),
                         settle=tuple(float(f) * step for f in job.settle_frames))
    names = job.rig.names
    times = result.pose.sample_times(job.scene_fps, job.frame_count)
    # the local quaternions on the scene's frames: a cubic through the sign-continuous ones, a little
    # shorter than unit between the generator's frames (Blender and the conversions normalise them)
    quaternions = catmull_rom(result.quaternions, times)
    quaternions = directed_rotations(job, quaternions, [names[j - 1] for j in result.rotated])

    def at_rest(k):
        mode = job.rotation_modes[k]
        return {rotation_path(mode): np.repeat(_rest_channels(mode), job.frame_count, axis=0)}

    channels = {}
    # unmapped bones between keyed ones are keyed at rest: the transfer assumes their rest pose,
    # and a stale pose left by an earlier Action must not bend the chain
    keyed = {names[j - 1] for j in result.rotated}
    for k in between_bones(job.rig, keyed, ancestors=job.body_parts == "ALL"):
        channels[names[k]] = at_rest(k)
    by_mode = {}   # the bones of one rotation mode converted together: {mode: columns of `rotated`}
    for k, j in enumerate(result.rotated):
        by_mode.setdefault(job.rotation_modes[j - 1], []).append(k)
    for mode, columns in by_mode.items():
        converted = rc.quaternion_channels(quaternions[:, columns], mode)
        for c, k in enumerate(columns):
            channels[names[result.rotated[k] - 1]] = {rotation_path(mode): converted[:, c]}
    for j in result.located:
        location = rc.bone_location(result.pose, j, job.rig.object_scale)
        if location is not None:   # linear in the motion's translations: resampled after
            channels[names[j - 1]]["location"] = directed_values(job, names[j - 1], "location",
                                                                 catmull_rom(location, times))
    for bone in job.ik_controls if job.legs == "PLANTED" and job.body_parts == "ALL" else ():
        channels[bone] = {**at_rest(names.index(bone)), "location": np.zeros((job.frame_count, 3))}
    for bone, values in job.constants.items():
        for path, value in values.items():
            channels.setdefault(bone, {})[path] = np.full((job.frame_count, 1), float(value))
    return channels


@functools.lru_cache(maxsize=None)
def _rest_channels(mode: str) -> np.ndarray:
    """(1, k) channel values of the rest pose in rotation `mode` (the same for every bone)."""
    values = rc.bone_channels(np.zeros((1, 3)), mode)
    values.flags.writeable = False
    return values


def between_bones(rig: rc.ArmatureRest, mapped: set, ancestors: bool = False) -> list:
    """Indices of unmapped bones with a mapped descendant and a mapped ancestor (or any unmapped
    ancestor of a mapped bone when `ancestors`: e.g. a root control above the hips)."""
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
    return [k for k in range(count) if not is_mapped[k] and has_mapped_descendant[k]
            and (ancestors or has_mapped_ancestor[k])]


def run_job(job: Job, progress=None, should_cancel=None) -> list:
    """Generate every take (core.pipeline) and convert it; raises GestureError / Cancelled. No bpy."""
    from ..core.pipeline.generate import generate_takes

    report = progress or (lambda fraction, message: None)
    if job.frame_count < 1:
        raise GestureError("the sound strip shows no frames: extend it on the timeline.")
    report(0.02, "using the loaded generator" if generator_loaded(job.generator, job.checkpoint)
           else "loading the generator")
    audio = job_audio(job)
    generator = load_generator_hook(job.generator, job.checkpoint)
    style = model_style(job, generator.skeleton, generator.fps)

    def inner(fraction, message):
        report(0.05 + 0.85 * float(fraction), message)

    # the panel's settings of options this generator lacks stay out; 0 steps is the checkpoint's
    panel = dict(steps=int(job.steps) if job.steps else None, temperature=job.temperature,
                 speech_adherence=job.speech_adherence, pause_calm=job.pause_calm, emphasis=job.emphasis)
    options = {name: value if name == "steps" else float(value) for name, value in panel.items()
               if value is not None and (name in generator.sampling_options or name in ("pause_calm", "emphasis"))}
    style_report = {}
    if style is not None:
        options.update(style=style, style_strength=float(job.style_strength), style_report=style_report)
    if job.energy is not None:
        from ..core.pipeline.directing import Energy
        options["energy"] = Energy.per_frame(job.energy, job.scene_fps)
    takes = generate_takes(generator, audio, seed=int(job.seed), takes=max(1, int(job.takes)), joints=job.mapping,
                           progress=inner, should_cancel=should_cancel, **options)
    expected = n_frames(len(audio), generator.fps)
    target = rc.armature_skeleton(job.rig)
    results = []
    for number, take in enumerate(takes):
        motion = take.motion
        if motion.num_frames != expected:
            raise GestureError(f"the generator returned {motion.num_frames} frames for {expected} expected; "
                               "the checkpoint does not match this add-on version.")
        if not np.isfinite(motion.rotations).all() or not np.isfinite(motion.root_positions).all():
            raise GestureError("the generator produced non-finite values; the checkpoint is damaged. "
                               "Choose the bundled checkpoint or retrain.")
        report(0.9 + 0.1 * number / len(takes), f"retargeting take {number + 1}")
        statistics = take_statistics(motion)
        plain = style_report["plain"][number] if number < len(style_report.get("plain", ())) else statistics
        window = join_window(job) if job.regenerate else ()
        results.append(TakeResult(take_channels(job, take.body, target), motion, statistics, plain, take.seed, window))
    report(1.0, "done")
    return results


def results_to_arrays(results) -> dict:
    """Results -> flat arrays for the worker-process exchange (the channels only)."""
    import json

    arrays, index = {}, []
    for t, result in enumerate(results):
        for bone, entry in result.channels.items():
            for path, values in entry.items():
                key = f"c{len(index)}"
                arrays[key] = values
                index.append([t, bone, path, key])
    statistics = [[r.statistics, r.plain_statistics, r.seed, list(r.window)] for r in results]
    arrays["index"] = np.frombuffer(json.dumps([len(results), index, statistics]).encode(), dtype=np.uint8)
    return arrays


def results_from_arrays(arrays) -> list:
    """Inverse of results_to_arrays; numpy only (model_motion is None: it stays in the worker)."""
    import json

    count, index, statistics = json.loads(bytes(arrays["index"]).decode())
    takes = [{} for _ in range(count)]
    for t, bone, path, key in index:
        takes[t].setdefault(bone, {})[path] = np.asarray(arrays[key])
    return [TakeResult(channels, None, *stats[:3], tuple(stats[3]) if len(stats) > 3 else ())
            for channels, stats in zip(takes, statistics)]


# --- directing: keyed poses, a regenerated range (core.pipeline.directing) ------------------------

def join_window(job, bone=None, path=None) -> tuple:
    """(first, stop): the take frames a regenerated range changes (on `bone`'s `path`: its own
    join, job.join; all of them: the widest)."""
    from ..core.pipeline.directing import join_window as window

    if bone is not None and path in job.join.get(bone, {}):
        return tuple(job.join[bone][path])
    if bone is None and job.join:
        windows = [w for entry in job.join.values() for w in entry.values()]
        return min(w[0] for w in windows), max(w[1] for w in windows)
    return window(job.frame_count, *job.regenerate, job.scene_fps)


def _bone_quaternions(job, bone, values):
    """(T, 4) xyzw local rotations of `bone` from channel values in its rotation mode."""
    mode = job.rotation_modes[job.rig.names.index(bone)]
    return rc.channels_to_quat(np.atleast_2d(np.asarray(values, dtype=np.float64)), mode)


def directed_rotations(job, quaternions, bones) -> np.ndarray:
    """A take's local rotations (T, n, 4) of `bones`, joined into job.previous around a
    regenerated range (job.regenerate), then passing through the rig's keyed poses (job.keys;
    inside the changed frames only, their ends held, when a range is regenerated)."""
    from ..core.pipeline import directing

    q = np.array(quaternions, dtype=np.float64, copy=True)
    windows = {}   # column: the join window of each bone a regenerated range joins
    if job.regenerate:   # the bones joined over the same frames, at once
        joined = {}
        for c, bone in enumerate(bones):
            path = rotation_path(job.rotation_modes[job.rig.names.index(bone)])
            old = job.previous.get(bone, {}).get(path)
            if old is not None:   # else a bone the take does not key: the range leaves it alone
                windows[c] = join_window(job, bone, path)
                joined.setdefault(windows[c], []).append((c, _bone_quaternions(job, bone, old)))
        for window, members in joined.items():
            columns = [c for c, _old in members]
            q[:, columns] = directing.join_rotations(np.stack([old for _c, old in members], axis=1), q[:, columns],
                                                     *job.regenerate, job.scene_fps, window)
    for c, bone in enumerate(bones):
        if job.regenerate and c not in windows:
            continue
        window = windows.get(c)
        poses = {int(f): v for f, v in job.keys.get(bone, {}).items()
                 if window is None or window[0] < int(f) < window[1] - 1}
        if poses:
            frames = sorted(poses)
            keys = {0: dict(zip(frames, _bone_quaternions(job, bone, [poses[f] for f in frames])))}
            q[:, c:c + 1] = directing.follow_keys(q[:, c:c + 1], keys, job.scene_fps,
                                                  anchors=() if window is None else (window[0], window[1] - 1))
    return q


def directed_values(job, bone, path, values) -> np.ndarray:
    """A channel that adds (a location) joined into job.previous around a regenerated range."""
    old = job.previous.get(bone, {}).get(path) if job.regenerate else None
    if old is None:
        return values
    from ..core.pipeline.directing import join_values

    return join_values(old, values, *job.regenerate, job.scene_fps, join_window(job, bone, path))
