"""Checkpoints as safetensors with the config as JSON metadata: loading never runs code."""
import json
from pathlib import Path

import numpy as np

from .atomic import atomic_set
from .errors import CheckpointError, GestureError

ARM_ROOTS = ("RightArm", "LeftArm")   # model skeleton joints whose chains calibrate_gestures scales
# the terms every model trained on the shared data inherits (stored in each checkpoint's config)
LICENCE = ("non-commercial: trained on ZEGGS data (c) 2022 Ubisoft, CC BY-NC-ND 4.0; the weights "
           "inherit its terms")


def save_checkpoint(path, state_dict: dict, config: dict) -> None:
    from safetensors.torch import save_file

    path = Path(path)
    tensors = {k: v.detach().cpu().contiguous() for k, v in state_dict.items()}
    # weights and their readable config are replaced together, never one without the other
    with atomic_set([path, path.parent / (path.stem + ".config.json")]) as (weights, readable):
        save_file(tensors, str(weights), metadata={"config": json.dumps(config)})
        readable.write_text(json.dumps(config, indent=2) + "\n")


def load_checkpoint(path):
    """Return (state_dict, config). Raises CheckpointError with the path on any problem."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}. Pass an existing .safetensors file "
                              "or leave the checkpoint empty to use the bundled model.")
    try:
        tensors = {}
        with safe_open(str(path), framework="pt") as handle:
            metadata = handle.metadata() or {}
            for key in handle.keys():
                tensors[key] = handle.get_tensor(key)
        config = json.loads(metadata["config"])
    except Exception as error:  # safetensors raises several unrelated types on corrupt files
        raise CheckpointError(f"cannot read checkpoint {path}: {error}. The file is damaged or "
                              "not a gesture-addon checkpoint.") from error
    return tensors, config


class CheckpointGenerator:
    """The one loading path of every generator: `from_checkpoint(path)` checks the checkpoint's
    kind, rebuilds the untrained network from config["model"], loads the weights and
    calls `cls(model, PoseEncoding, FeatureConfig, config)`."""

    kind: str
    model_class: type      # the network, built as model_class(config_class.from_dict(sizes))
    config_class: type
    required_config: tuple = ()   # config keys the generator needs beyond model/encoding/features/fps

    @classmethod
    def build_model(cls, sizes: dict):
        return cls.model_class(cls.config_class.from_dict(sizes))

    @classmethod
    def from_checkpoint(cls, path):
        from .speech.features import FeatureConfig
        from .models.representation import PoseEncoding

        state, config = load_checkpoint(path)
        if not isinstance(config, dict) or config.get("kind") != cls.kind:
            kind = config.get("kind", "unknown") if isinstance(config, dict) else "unknown"
            raise CheckpointError(f"{path} is a {kind!r} checkpoint, not a "
                                  f"{cls.kind} one; pass --generator matching the checkpoint")
        missing = [key for key in ("model", "encoding", "features", "fps", *cls.required_config)
                   if key not in config]
        if missing:
            raise CheckpointError(f"{path}: the checkpoint's config lacks {', '.join(missing)}; it was not "
                                  "written by this project's train command (retrain, or use the bundled model)")
        try:
            model = cls.build_model(config["model"])
            model.load_state_dict(state)
            return cls(model, PoseEncoding.from_dict(config["encoding"]),
                       FeatureConfig.from_dict(config["features"]), config)
        except GestureError:
            raise
        except Exception as error:   # wrong types or sizes in the config, weights of another model
            raise CheckpointError(f"{path} does not match the {cls.kind} model in this version "
                                  f"({type(error).__name__}: {error}); retrain, or use the bundled model") from error

    smoothing_frames: float = 0.0  # config["smoothing_frames"]; 0 = off

    def rhythm_map(self, audio16k, frames: int, pause_calm=None, emphasis=None, features=None):
        """The speech rhythm's map from the speech's pauses and loudness (core.pipeline.rhythm.RhythmMap), or
        None when both are 0. None settings: the checkpoint config's defaults, else core.pipeline.rhythm's. Unnormalised
        `features` of this checkpoint (with VAD and prosody columns) save a second VAD pass."""
        from .pipeline import rhythm

        config = getattr(self, "config", {})
        calm = config.get("default_pause_calm", rhythm.DEFAULT_PAUSE_CALM) if pause_calm is None else pause_calm
        gain = config.get("default_emphasis", rhythm.DEFAULT_EMPHASIS) if emphasis is None else emphasis
        if float(calm) == 0 and float(gain) == 0:
            return None
        speech = None if features is None else rhythm.rhythm_from_features(
            features, self.feature_config, self.fps, frames)
        speech = speech or rhythm.rhythm_from_audio(audio16k, self.fps, frames)
        return speech.map(calm, gain, self.fps)

    def channel_names(self) -> list:
        """Names of the pose vector's channels as the generator samples them."""
        return [n for n, kept in zip(self.encoding.channel_names(), self.encoding.mask) if kept]

    def calibrate_gestures(self, poses):
        """poses (takes, T, C) torch tensor with the arms' gestures around their slow component
        scaled by the config's `gesture_gain` (default 1: unchanged; the torso and hips keep the
        model's motion). Not in the papers: a briefly trained flow under-disperses (wrist speed
        0.55x real on the actor's held-out speech); the gain is measured on that speech, see the
        checkpoint's TRAINING.md."""
        gain = float(getattr(self, "config", {}).get("gesture_gain", 1.0))
        if gain == 1.0:
            return poses
        skeleton = self.encoding.skeleton
        arm_names = set()
        for joint, name in enumerate(skeleton.names):   # the upper arms and everything below them
            j = joint
            while j >= 0 and skeleton.names[j] not in ARM_ROOTS:
                j = int(skeleton.parents[j])
            if j >= 0:
                arm_names.add(name)
        per_channel = np.array([gain if n.rsplit("_", 1)[0] in arm_names else 1.0 for n in self.channel_names()])
        from .pipeline.rhythm import RhythmMap
        return self.apply_rhythm(poses, RhythmMap(np.broadcast_to(per_channel, poses.shape[-2:]), None))

    def apply_rhythm(self, poses, rhythm):
        """poses (takes, T, C) torch tensor, normalised pose vectors; rhythm from rhythm_map."""
        import torch
        from .pipeline.rhythm import apply_rhythm

        if rhythm is None:
            return poses
        return torch.from_numpy(apply_rhythm(poses.numpy(), rhythm.gain, self.fps, rhythm.clock).astype(np.float32))

    def smooth(self, poses, smoothing_frames: float | None = None):
        """Gaussian filter over time (sigma in frames; default the checkpoint's) on pose vectors
        (..., T, C), a torch tensor. Not in the papers: briefly trained models leave
        high-frequency jitter (measured per checkpoint, see its TRAINING.md)."""
        import torch

        sigma = self.smoothing_frames if smoothing_frames is None else float(smoothing_frames)
        if sigma <= 0:
            return poses
        from scipy.ndimage import gaussian_filter1d
        return torch.from_numpy(gaussian_filter1d(poses.numpy(), sigma, axis=-2, mode="nearest"))
