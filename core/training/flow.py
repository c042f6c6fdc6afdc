"""Training glue of the flow generator for `python -m core train --generator flow`: training
windows (also the perceptual autoencoder's), its command-line options, the ActNorm-initialised
model and the checkpoint config core.training.fit needs."""
import numpy as np
import torch
from torch import nn

from ..checkpoint import LICENCE
from .dataset import load_dataset, windows as make_windows
from .. import validation as check
from ..errors import GestureError
from ..models.flow import FlowConfig, GestureFlow
from ..models.perceptual import DEFAULT_PATH, load_perceptual


def flow_training_data(root, window: int = 80, stride: int = 10, lookahead: int = 20, fps: float = 20.0,
                       active_threshold: float = 1e-3, dataset=None, root_encoding: str = "velocity"):
    """Windows for the flow: pose (N, window, C_active) and audio (N, window + lookahead, A), both
    normalised, plus what a checkpoint needs to decode (encoding, active channels, neutral pose,
    audio statistics). `lookahead=0` gives pose windows only (the perceptual autoencoder)."""
    data = dataset if dataset is not None else load_dataset(root, fps=fps)
    encoding = data.fit_encoding(root_encoding)
    parts = {}
    for split, clips in (("train", data.train), ("val", data.val)):
        if not clips:
            parts[split] = None
            continue
        w = make_windows(clips, window + lookahead, stride, encoding)
        pose = torch.as_tensor(np.asarray(w["pose"]), dtype=torch.float32)
        speech = np.asarray(w["speech"], dtype=np.float32)
        audio = speech.reshape(speech.shape[0], window + lookahead, -1)  # k sub-frames per frame
        parts[split] = {"pose": pose[:, :window], "audio": torch.from_numpy(np.ascontiguousarray(audio))}
    if parts["train"] is None:
        raise GestureError(f"no training clips found under {root}")
    train = parts["train"]
    std = train["pose"].reshape(-1, train["pose"].shape[-1]).std(0)
    active = [int(i) for i in torch.nonzero(std > active_threshold).flatten()]
    all_poses = train["pose"].reshape(-1, train["pose"].shape[-1])
    # neutral start pose: the training frame closest to the mean pose (a real pose, not an average
    # that no one ever held)
    mean = all_poses.mean(0)
    neutral = all_poses[torch.argmin(((all_poses[:, active] - mean[active]) ** 2).sum(1))]
    audio_flat = train["audio"].reshape(-1, train["audio"].shape[-1])
    audio_mean, audio_std = audio_flat.mean(0), audio_flat.std(0).clamp_min(1e-4)
    out = {"encoding": encoding.to_dict(), "active": active, "neutral": neutral.tolist(),
           "full_pose_dim": int(train["pose"].shape[-1]), "features": data.features.to_dict(),
           "audio_mean": audio_mean.tolist(), "audio_std": audio_std.tolist(), "fps": fps,
           "lookahead": lookahead}
    for split in ("train", "val"):
        if parts[split] is None:
            out[split] = {"pose": torch.zeros(0, window, len(active)), "audio": torch.zeros(0)}
            continue
        out[split] = {"pose": parts[split]["pose"][..., active].contiguous()}
        if lookahead:
            out[split]["audio"] = ((parts[split]["audio"] - audio_mean) / audio_std).contiguous()
    return out


class FlowTrainingModel(nn.Module):
    """What core.training.fit drives: training_loss(batch) on {"pose", "audio"} windows."""

    def __init__(self, model: GestureFlow):
        super().__init__()
        self.model = model

    def training_loss(self, batch):
        return self.model.loss(batch["pose"], batch["audio"])

    def state_dict(self, *args, **kwargs):  # ship the flow's own keys (no "model." prefix)
        return self.model.state_dict(*args, **kwargs)

    def load_state_dict(self, state, strict=True, **kwargs):
        return self.model.load_state_dict(state, strict=strict, **kwargs)


def add_training_arguments(parser) -> None:
    """Options of `python -m core train --generator flow` (prefixed: the parser is shared)."""
    defaults = FlowConfig()
    parser.add_argument("--flow-window", type=check.cli_int(2), default=80, help="pose frames per training window")
    parser.add_argument("--flow-stride", type=check.cli_int(1), default=10, help="frames between window starts")
    parser.add_argument("--flow-steps", type=check.cli_int(1), default=defaults.steps, help="K flow steps")
    parser.add_argument("--flow-hidden", type=check.cli_int(1), default=defaults.hidden, help="GRU size per coupling")
    parser.add_argument("--flow-history", type=check.cli_int(1), default=defaults.history, help="tau past poses")
    parser.add_argument("--flow-lookahead", type=check.cli_int(0), default=defaults.lookahead, help="future audio frames")
    parser.add_argument("--flow-lambda-recon", type=check.cli_float(0.0), default=defaults.lambda_recon)
    parser.add_argument("--flow-lambda-perceptual", type=check.cli_float(0.0), default=defaults.lambda_perceptual)
    parser.add_argument("--perceptual", default=None,
                        help="perceptual-loss network (default checkpoints/flow/perceptual.safetensors)")


def build_flow_for_training(args, dataset):
    """-> (model, train windows, val windows, checkpoint config) for core.training.fit."""
    overrides = {"steps": args.flow_steps, "hidden": args.flow_hidden, "history": args.flow_history,
                 "lookahead": args.flow_lookahead, "lambda_recon": args.flow_lambda_recon,
                 "lambda_perceptual": args.flow_lambda_perceptual}
    return prepare_flow_training(dataset, window=args.flow_window, stride=args.flow_stride,
                                 perceptual_path=args.perceptual, model_overrides=overrides,
                                 fps=args.fps, root_encoding=getattr(args, "root_encoding", "velocity"))


def prepare_flow_training(dataset, *, window: int = 80, stride: int = 10, perceptual_path=None,
                          model_overrides: dict | None = None, fps: float = 20.0,
                          root_encoding: str = "velocity"):
    """-> (training model, train windows, val windows, checkpoint config) for core.training.fit.

    The perceptual network is loaded frozen from `perceptual_path` (default: the shipped one next
    to the flow checkpoint); it must have been trained on the same active channels."""
    overrides = dict(model_overrides or {})
    lookahead = int(overrides.get("lookahead", FlowConfig.lookahead))
    data = flow_training_data(None, window=window, stride=stride, lookahead=lookahead, fps=fps, dataset=dataset,
                              root_encoding=root_encoding)
    config = FlowConfig(**{**overrides, "pose_dim": len(data["active"]),
                           "audio_dim": int(data["train"]["audio"].shape[-1]), "lookahead": lookahead})
    perceptual = None
    if config.lambda_perceptual > 0:
        path = perceptual_path or DEFAULT_PATH
        perceptual, p_config = load_perceptual(path)
        if p_config.get("active") != data["active"] or p_config["net"]["pose_dim"] != config.pose_dim:
            raise GestureError(f"the perceptual network {path} was trained on other pose channels; "
                               "retrain it with `python -m core train-perceptual` on this dataset")
        if window - config.history < 4:
            raise GestureError("--window must exceed the pose history by at least 4 frames")
    model = GestureFlow(config, perceptual)
    # ActNorm's data-dependent initialisation on a real batch before the optimiser (and the EMA
    # copy in core.training) see the parameters
    with torch.no_grad():
        rows = torch.randperm(data["train"]["pose"].shape[0], generator=torch.Generator().manual_seed(0))[:256]
        model.train()
        model.flow_forward(data["train"]["pose"][rows, config.history:],
                           model.conditioning(data["train"]["pose"][rows], data["train"]["audio"][rows]))
    checkpoint_config = {"kind": "flow", "model": config.to_dict(), "encoding": data["encoding"],
                         "features": data["features"], "fps": data["fps"], "active": data["active"],
                         "full_pose_dim": data["full_pose_dim"], "neutral": data["neutral"],
                         "audio_mean": data["audio_mean"], "audio_std": data["audio_std"],
                         "window": window, "stride": stride, "default_temperature": 0.8,
                         "licence": LICENCE}
    val = data["val"] if data["val"]["pose"].shape[0] else None
    return FlowTrainingModel(model), data["train"], val, checkpoint_config
