"""The generator interface core.pipeline uses, and loading the shipped generators."""
from typing import Callable, Protocol

import numpy as np

from ..paths import CHECKPOINT_DIR
from ..errors import GestureError

GENERATORS = ("diffusion", "flow")
DEFAULT_CHECKPOINTS = {
    "diffusion": CHECKPOINT_DIR / "diffusion" / "model.safetensors",
    "flow": CHECKPOINT_DIR / "flow" / "model.safetensors",
}


class Generator(Protocol):
    """What core.pipeline needs of a generator; core.models.base.CheckpointGenerator has it all."""
    kind: str                    # "diffusion" | "flow": for messages, never for branching
    skeleton: object             # core Skeleton of the generated joints
    encoding: object             # core.models.representation.PoseEncoding
    feature_config: object       # core.speech.features.FeatureConfig
    config: dict                 # the checkpoint's config (defaults of the pipeline's steps)
    fps: float
    sampling_options: tuple      # which of core.pipeline.generate.SAMPLING_OPTIONS `sample` takes
    max_steps: int | None        # the most sampler steps (None: no steps)
    smoothing_frames: float      # the checkpoint's output smoothing (sigma in frames)
    active: list | None          # the encoding's kept channels the model samples (None: all)
    neutral: object              # a full normalised pose vector filling the others (with active)

    def speech_features(self, audio16k: np.ndarray): ...
    def frames(self, features) -> int: ...
    def rhythm_features(self, features): ...
    def sample(self, features, *, seed: int = 0, takes: int = 1,
               progress: Callable[[float, str], None] | None = None,
               should_cancel: Callable[[], bool] | None = None, **sampling): ...
    def output_smoothing(self, sampler=None) -> float: ...
    def smoothed_channels(self) -> list | None: ...   # the sampled channels it covers (None: all)
    def channel_names(self) -> list: ...
    def decode(self, poses): ...


def load_generator(kind: str, checkpoint=None) -> Generator:
    kind = kind.lower()
    if kind not in GENERATORS:
        raise GestureError(f"unknown generator {kind!r}: choose one of {', '.join(GENERATORS)}")
    path = checkpoint or DEFAULT_CHECKPOINTS[kind]
    if kind == "diffusion":
        from .diffusion import DiffusionGenerator
        return DiffusionGenerator.from_checkpoint(path)
    from .flow import FlowGenerator
    return FlowGenerator.from_checkpoint(path)
