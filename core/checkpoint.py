"""Checkpoints as safetensors with the config as JSON metadata: loading never runs code."""
import json
from pathlib import Path

from .atomic import atomic_set
from .errors import CheckpointError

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
