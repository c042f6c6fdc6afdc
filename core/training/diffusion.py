"""Training glue of the diffusion generator for `python -m core train --generator diffusion`:
its command-line options and the windows, model and checkpoint config core.training.fit needs."""
from dataclasses import asdict

import numpy as np
import torch

from ..checkpoint import LICENCE
from .dataset import windows as make_windows
from ..models.diffusion import ATTENTIONS, PREDICTIONS, DiffMotionV2, DiffusionConfig
from .. import validation as check
from ..errors import GestureError


def add_training_arguments(parser) -> None:
    """Options of `python -m core train --generator diffusion` (prefixed: the parser is shared)."""
    defaults = DiffusionConfig(pose_dim=0, speech_dim=0)
    parser.add_argument("--diffusion-hidden", type=check.cli_int(1), default=defaults.hidden)
    parser.add_argument("--diffusion-blocks", type=check.cli_int(1), default=defaults.blocks, help="M adaLN blocks")
    parser.add_argument("--diffusion-heads", type=check.cli_int(1), default=defaults.heads)
    parser.add_argument("--diffusion-window", type=check.cli_int(2), default=defaults.window,
                        help="frames per training window (also the sampling window)")
    parser.add_argument("--diffusion-stride", type=check.cli_int(1), default=10, help="frames between training windows")
    parser.add_argument("--diffusion-context", type=check.cli_int(1), default=defaults.context_frames,
                        help="speech frames seen by the downsampling Conv1D (odd)")
    parser.add_argument("--diffusion-mlp-ratio", type=check.cli_float(0.0, minimum_inclusive=False), default=defaults.mlp_ratio)
    parser.add_argument("--diffusion-dropout", type=check.cli_float(0.0, 0.99), default=defaults.dropout)
    parser.add_argument("--diffusion-speech-dropout", type=check.cli_float(0.0, 0.99), default=defaults.speech_dropout,
                        help="fraction of windows trained without speech (enables --speech-adherence)")
    parser.add_argument("--diffusion-velocity-weight", type=check.cli_float(0.0, 100.0), default=defaults.velocity_weight,
                        help="weight of a velocity loss on the predicted clean poses (less jitter)")
    parser.add_argument("--diffusion-acceleration-weight", type=check.cli_float(0.0, 100.0),
                        default=defaults.acceleration_weight,
                        help="weight of the same loss on their acceleration (--diffusion-prediction sample)")
    parser.add_argument("--diffusion-spectrum-weight", type=check.cli_float(0.0, 100.0), default=defaults.spectrum_weight,
                        help="weight of an L1 loss between the magnitude spectra of the predicted and the real "
                             "velocity over each window (--diffusion-prediction sample)")
    parser.add_argument("--diffusion-attention", choices=ATTENTIONS, default=defaults.attention,
                        help="each frame attends to the frames before it (the paper) or to the whole window")
    parser.add_argument("--diffusion-speech-blur", type=check.cli_float(0.0, 50.0), default=defaults.speech_blur,
                        help="sigma (motion frames) of a fixed Gaussian low-pass over the speech features")
    parser.add_argument("--diffusion-prediction", choices=PREDICTIONS, default=defaults.prediction,
                        help="what the network predicts: the noise (DDPM) or the clean poses (MDM)")
    parser.add_argument("--diffusion-speech-adherence", type=check.cli_float(0.0, 10.0), default=1.0,
                        help="guidance scale stored as the checkpoint default")
    parser.add_argument("--diffusion-default-steps", type=check.cli_int(1), default=20,
                        help="fast-sampler steps stored as the checkpoint default")
    parser.add_argument("--diffusion-smoothing", type=check.cli_float(0.0, 100.0), default=1.5,
                        help="Gaussian sigma (frames) over time applied to sampled poses (0 = off)")


def _clip_summary(clips):
    return {"clips": [c.name for c in clips], "frames": int(sum(c.motion.num_frames for c in clips)),
            "seconds": round(float(sum(c.motion.duration for c in clips)), 1)}


def build_diffusion_for_training(args, dataset):
    """-> (model, train windows, val windows, checkpoint config) for core.training.fit."""
    window = args.diffusion_window
    encoding, features = dataset.fit_encoding(getattr(args, "root_encoding", "velocity")), dataset.features
    parts = {}
    for split, clips, stride in (("train", dataset.train, args.diffusion_stride),
                                 ("val", dataset.val, max(1, window // 2))):
        if not clips:
            parts[split] = None
            continue
        w = make_windows(clips, window, stride, encoding)
        parts[split] = {"pose": torch.as_tensor(np.asarray(w["pose"]), dtype=torch.float32).contiguous(),
                        "speech": torch.as_tensor(np.asarray(w["speech"]), dtype=torch.float32).contiguous()}
    if parts["train"] is None or parts["train"]["pose"].shape[0] == 0:
        raise GestureError(f"no training windows of {window} frames in {args.data}; use a smaller "
                           "--diffusion-window or a folder with longer takes")
    for option in ("acceleration", "spectrum"):
        if getattr(args, f"diffusion_{option}_weight", 0.0) and getattr(args, "diffusion_prediction", "noise") != "sample":
            raise GestureError(f"--diffusion-{option}-weight needs --diffusion-prediction sample")
    speech = parts["train"]["speech"].reshape(-1, parts["train"]["speech"].shape[-1])
    cfg = DiffusionConfig(pose_dim=int(parts["train"]["pose"].shape[-1]), speech_dim=int(speech.shape[-1]),
                          subframes=features.subframes, hidden=args.diffusion_hidden,
                          blocks=args.diffusion_blocks, heads=args.diffusion_heads, window=window,
                          context_frames=args.diffusion_context, dropout=args.diffusion_dropout,
                          mlp_ratio=getattr(args, "diffusion_mlp_ratio", DiffusionConfig.mlp_ratio),
                          speech_dropout=getattr(args, "diffusion_speech_dropout", 0.0),
                          velocity_weight=getattr(args, "diffusion_velocity_weight", 0.0),
                          acceleration_weight=getattr(args, "diffusion_acceleration_weight", 0.0),
                          spectrum_weight=getattr(args, "diffusion_spectrum_weight", 0.0),
                          attention=getattr(args, "diffusion_attention", "causal"),
                          speech_blur=getattr(args, "diffusion_speech_blur", 0.0),
                          prediction=getattr(args, "diffusion_prediction", "noise"))
    model = DiffMotionV2(cfg)
    with torch.no_grad():
        model.condition_encoder.speech_mean.copy_(speech.mean(0))
        model.condition_encoder.speech_std.copy_(speech.std(0).clamp_min(1e-4))
    config = {"kind": "diffusion", "model": asdict(cfg), "encoding": encoding.to_dict(),
              "features": features.to_dict(), "fps": float(args.fps),
              "default_steps": args.diffusion_default_steps, "default_sampler": "dpmpp",
              "smoothing_frames": float(getattr(args, "diffusion_smoothing", 0.0)),
              "default_speech_adherence": float(getattr(args, "diffusion_speech_adherence", 1.0)),
              "schedule": f"DDPM linear beta {cfg.beta_start:g}..{cfg.beta_end:g}, N={cfg.diffusion_steps}",
              "data": {"root": str(args.data), "train": _clip_summary(dataset.train),
                       "val": _clip_summary(dataset.val),
                       "train_windows": int(parts["train"]["pose"].shape[0]),
                       "val_windows": 0 if parts["val"] is None else int(parts["val"]["pose"].shape[0])},
              "licence": LICENCE}
    return model, parts["train"], parts["val"], config
