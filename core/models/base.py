"""What every generator shares: loading from a checkpoint and the pose channels it samples."""
from ..checkpoint import load_checkpoint
from ..errors import CheckpointError, GestureError


class CheckpointGenerator:
    """The one loading path of every generator: `from_checkpoint(path)` checks the checkpoint's
    kind, rebuilds the untrained network from config["model"], loads the weights and
    calls `cls(model, PoseEncoding, FeatureConfig, config)`.

    A generator samples normalised pose vectors from speech features (`speech_features`,
    `sample`) and turns one take's vectors into a Motion (`decode`); what happens between the
    two (smoothing, rhythm, style) is core.pipeline's."""

    kind: str
    model_class: type      # the network, built as model_class(config_class.from_dict(sizes))
    config_class: type
    required_config: tuple = ()   # config keys the generator needs beyond model/encoding/features/fps
    # the sampling options its `sample` takes besides seed and takes (core.pipeline checks them)
    sampling_options: tuple = ("temperature",)
    max_steps: int | None = None  # the most sampler steps there are (None: the generator has none)
    smoothing_frames: float = 0.0  # config["smoothing_frames"]: sigma of the output smoothing; 0 = off
    smoothing_joints = None        # config["smoothing_joints"]: the joints it covers (None: every channel)
    # the encoding's kept channels the model samples (None: all) and a full normalised vector
    # that fills the others
    active: list | None = None
    neutral = None

    @classmethod
    def build_model(cls, sizes: dict):
        return cls.model_class(cls.config_class.from_dict(sizes))

    @classmethod
    def from_checkpoint(cls, path):
        from ..speech.features import FeatureConfig
        from .representation import PoseEncoding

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

    def channel_names(self) -> list:
        """Names of the pose vector's channels as the generator samples them."""
        names = [n for n, kept in zip(self.encoding.channel_names(), self.encoding.mask) if kept]
        return names if self.active is None else [names[i] for i in self.active]

    def rhythm_features(self, features):
        """speech_features in the form core.pipeline.rhythm reads its VAD and loudness columns
        from, or None (the rhythm then runs its own VAD)."""
        return None

    def output_smoothing(self, sampler=None) -> float:
        """sigma (frames) of the output smoothing for a sampler (the checkpoint's)."""
        return self.smoothing_frames

    def smoothed_channels(self):
        """Indices of the sampled channels the output smoothing covers: the channels of the
        checkpoint's smoothing_joints, or None for all of them."""
        if self.smoothing_joints is None:
            return None
        joints = set(self.smoothing_joints)
        return [k for k, name in enumerate(self.channel_names()) if name.rsplit("_", 1)[0] in joints]

    def decode(self, poses):
        """One take's normalised pose vectors (T, C), a torch tensor -> Motion on the model skeleton."""
        if self.active is None:
            return self.encoding.decode(poses.numpy())
        full = self.neutral.repeat(poses.shape[0], 1)
        full[:, self.active] = poses
        return self.encoding.decode(full.numpy())
