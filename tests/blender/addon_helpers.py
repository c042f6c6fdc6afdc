"""Helpers for the add-on tests: enable the working tree as a real extension
(bl_ext.<repo>.gesture_addon), build rigs, sound strips and audio files."""
import importlib
import os
import shutil
import sys
import tempfile
from pathlib import Path

import bpy
import numpy as np

REPO = Path(__file__).resolve().parents[2]
DIFFUSION_CHECKPOINT = REPO / "checkpoints" / "diffusion" / "model.safetensors"


def needs_diffusion_checkpoint():
    """A module's pytestmark: its tests skip where the bundled diffusion checkpoint is missing."""
    import pytest

    return pytest.mark.skipif(not DIFFUSION_CHECKPOINT.is_file(), reason="needs the bundled diffusion checkpoint")


def _shared_path():
    """tests/conftest.py's shared_path (imported by file: two conftest modules share the name)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("gesture_tests_conftest", REPO / "tests" / "conftest.py")
    module = sys.modules.get(spec.name)
    if module is None:
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        sys.modules[spec.name] = module
    return module.shared_path


def shared_path(*parts):
    return _shared_path()(*parts)
REPO_MODULE = "gesture_dev"
PACKAGE = f"bl_ext.{REPO_MODULE}.gesture_addon"
_COPIED = ("__init__.py", "blender_manifest.toml", "core", "gesture_addon", "operators", "ui")


def _ignore(_dir, names):
    return [n for n in names if n == "__pycache__" or n.endswith(".pyc")]


_EXTENSION_FOLDERS = []   # the private extension repositories' folders, removed when the process exits


def enable_addon():
    """Copy the add-on's files into a private extension repository and enable it. Returns the module."""
    if PACKAGE in sys.modules and PACKAGE in bpy.context.preferences.addons:
        return sys.modules[PACKAGE]
    _EXTENSION_FOLDERS.append(tempfile.TemporaryDirectory(prefix="gesture-ext-"))
    root = Path(_EXTENSION_FOLDERS[-1].name)
    target = root / "gesture_addon"
    target.mkdir()
    for name in _COPIED:
        source = REPO / name
        if source.is_dir():
            shutil.copytree(source, target / name, ignore=_ignore)
        else:
            shutil.copy2(source, target / name)
    if (REPO / "checkpoints").is_dir():
        os.symlink(REPO / "checkpoints", target / "checkpoints")
    repos = bpy.context.preferences.extensions.repos
    if REPO_MODULE not in {r.module for r in repos}:
        repo = repos.new(name="Gesture dev", module=REPO_MODULE, custom_directory=str(root))
        repo.use_custom_directory = True
    bpy.ops.preferences.addon_enable(module=PACKAGE)
    return importlib.import_module(PACKAGE)


def disable_addon():
    bpy.ops.preferences.addon_disable(module=PACKAGE)


def write_wav(path, seconds=3.0, rate=16000, events=(), seed=0):
    """Speech-like noise bursts plus optional loud clicks at `events` (seconds)."""
    import soundfile as sf

    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * rate)) / rate
    envelope = 0.5 + 0.5 * np.sin(2 * np.pi * 3.0 * t) ** 2
    audio = 0.05 * rng.standard_normal(len(t)) * envelope
    for event in events:
        k = int(event * rate)
        audio[k:k + rate // 50] = 0.9
    sf.write(str(path), audio.astype(np.float32), rate)
    return Path(path)


def add_sound_strip(scene, path, frame_start=1, name="speech", channel=1):
    from importlib import import_module

    compat = import_module(f"{PACKAGE}.gesture_addon.compat")
    return compat.new_sound_strip(scene, name, str(path), channel, frame_start)


def needs_audaspace():
    import pytest

    if not bpy.app.build_options.audaspace:
        pytest.skip("this Blender build has no Audaspace: sound strips cannot be created (4.2 wheel)")


class EnergyGenerator:
    """Test double of core.models.generator.Generator (tests only): deterministic motion on the model
    skeleton whose RightForeArm bends with the speech energy of each model frame, so that audio
    events can be located in the keys; core.pipeline does the rest, as for the real generators
    (no smoothing; the speech rhythm as the panel sets it). Honours seed, takes, style
    (a pose offset) and should_cancel; `calls` records each sample."""
    kind = "diffusion"
    fps = 20.0
    sampling_options = ("temperature", "steps", "sampler", "speech_adherence")
    max_steps = 500
    smoothing_frames = 0.0
    active = None
    neutral = None

    def __init__(self, core_package):
        self.core = core_package
        self.skeleton = importlib.import_module(f"{core_package}.motion.zeggs").zeggs_upper9_skeleton()
        representation = importlib.import_module(f"{core_package}.models.representation")
        dim = 3 + 3 * self.skeleton.num_joints
        self.encoding = representation.PoseEncoding(self.skeleton, self.fps, np.zeros(dim), np.ones(dim),
                                                    np.ones(dim, dtype=bool), root="offset")
        self.config = {"default_pause_calm": 0.0, "default_emphasis": 0.0}
        self.feature_config = None
        self.calls = []

    def speech_features(self, audio16k):
        import torch

        n = importlib.import_module(f"{self.core}.speech.audio").n_frames(len(audio16k), self.fps)
        hop = 16000 / self.fps
        energy = np.array([np.sqrt(np.mean(np.square(audio16k[int(t * hop):int((t + 1) * hop)]) + 1e-12))
                           for t in range(n)])
        return torch.from_numpy(energy[:, None])

    def frames(self, features):
        return len(features)

    def rhythm_features(self, features):
        return None

    def output_smoothing(self, sampler=None):
        return 0.0

    def smoothed_channels(self):
        return None

    def channel_names(self):
        return self.encoding.channel_names()

    def decode(self, poses):
        """[root x, root z, root height, exp-maps]: the encoding's layout at mean 0, std 1."""
        poses = poses.numpy().astype(np.float64)
        root = poses[:, [0, 2, 1]]
        rotations = poses[:, 3:].reshape(len(poses), self.skeleton.num_joints, 3)
        return importlib.import_module(f"{self.core}.motion.motion").Motion(self.skeleton, rotations, root, self.fps)

    def sample(self, features, *, seed=0, takes=1, progress=None, should_cancel=None, **options):
        import torch

        errors = importlib.import_module(f"{self.core}.errors")
        self.calls.append(dict(seed=seed, takes=takes, frames=len(features), **options))
        energy = features[:, 0].numpy()
        n, joints = len(energy), self.skeleton.num_joints
        out = []
        for take in range(takes):
            if should_cancel is not None and should_cancel():
                raise errors.Cancelled("cancelled")
            rng = np.random.default_rng(100 * (seed + take))
            t = np.arange(n) / self.fps
            freq = rng.uniform(0.3, 1.2, (1, joints, 3))
            phase = rng.uniform(0, 2 * np.pi, (1, joints, 3))
            rotations = 0.2 * np.sin(2 * np.pi * freq * t[:, None, None] + phase)
            rotations[:, 4, 2] += 1.5 * energy / (energy.max() + 1e-9)   # RightForeArm follows the voice
            root = np.stack([0.05 * np.sin(t), 0.88 + 0.01 * np.sin(3 * t), 0.02 * np.cos(t)], axis=1)
            out.append(torch.from_numpy(np.concatenate([root[:, [0, 2, 1]], rotations.reshape(n, -1)], axis=1)))
            if progress is not None:
                progress((take + 1) / takes, f"take {take + 1}")
        return torch.stack(out)


def use_double(monkeypatch, module):
    generator = EnergyGenerator(f"{module.__name__}.core")
    jobs = importlib.import_module(f"{module.__name__}.gesture_addon.job")
    monkeypatch.setattr(jobs, "load_generator_hook", lambda kind, checkpoint: generator)
    return generator


def make_job(module, obj, seconds=2.0, fps=24.0, takes=1, body_parts="ALL", root_motion="IN_PLACE"):
    """A job.Job for `obj` as Generate would read it, with noise for speech, keys from frame 5."""
    get = lambda name: importlib.import_module(f"{module.__name__}.gesture_addon.{name}")  # noqa: E731
    jobs, rig, generate = get("job"), get("rig"), get("generate")
    rest = rig.export_rest(obj)
    audio = (0.1 * np.random.default_rng(0).standard_normal(int(seconds * 16000))).astype(np.float32)
    return jobs.Job(audio=audio, frame_start=5, frame_count=int(round(seconds * fps)), scene_fps=fps, rig=rest,
                    rotation_modes=rig.rotation_modes(obj, rest.names),
                    mapping=rig.mapping_for(obj, generate.model_skeleton()), takes=takes,
                    body_parts=body_parts, root_motion=root_motion)


def rigify_metarig():
    if "rigify" not in bpy.context.preferences.addons:
        bpy.ops.preferences.addon_enable(module="rigify")
    bpy.ops.object.armature_human_metarig_add()
    return bpy.context.active_object


def import_bvh(path, **kwargs):
    bpy.ops.import_anim.bvh(filepath=str(path), **kwargs)
    return bpy.context.active_object


def scene_state(scene):
    """Everything Generate could change, for 'the scene exactly as before' checks."""
    state = {"actions": sorted(a.name for a in bpy.data.actions),
             "settings": {k: str(getattr(scene.gesture, k)) for k in scene.gesture.bl_rna.properties.keys()
                          if k not in ("rna_type", "running", "progress", "status")},
             "fps": (scene.render.fps, scene.render.fps_base), "frame": scene.frame_current}
    for obj in scene.objects:
        anim = obj.animation_data
        state[obj.name] = (anim.action.name if anim and anim.action else None,
                           [t.name for t in anim.nla_tracks] if anim else None,
                           [b.rotation_mode for b in obj.pose.bones] if obj.pose else None)
    return state


def generated_action(obj):
    """The Action of the generated take that plays on `obj` (the latest Generate's)."""
    from importlib import import_module

    return import_module(f"{PACKAGE}.gesture_addon.keyframes").playing_take(obj)


def generated_curves(obj):
    from importlib import import_module

    return import_module(f"{PACKAGE}.gesture_addon.compat").action_fcurves(generated_action(obj))


def played(curve, first, last):
    """The F-curve's values on every frame first..last (what plays, whatever the keys)."""
    return np.array([curve.evaluate(float(f)) for f in range(int(first), int(last) + 1)])


def metres_per_unit(rig):
    """1 for rigs built in metres, 0.01 for rigs in centimetres: from the rest height of a human."""
    points = [rig.matrix_world @ p for b in rig.data.bones for p in (b.head_local, b.tail_local)]
    height = max(np.ptp([tuple(p) for p in points], axis=0))
    return 10.0 ** np.round(np.log10(1.7 / height))
