"""The generator interface every front end (CLI, add-on, evaluation) uses."""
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
    kind: str
    fps: float

    def generate(self, audio16k: np.ndarray, *, seed: int = 0, takes: int = 1,
                 steps: int | None = None, temperature: float | None = None,
                 style=None, style_strength: float = 1.0,
                 progress: Callable[[float, str], None] | None = None,
                 should_cancel: Callable[[], bool] | None = None) -> list: ...
    # DiffusionGenerator.generate also takes speech_adherence (classifier-free guidance scale)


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
