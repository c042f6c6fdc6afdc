"""`python -m core train-perceptual`: train the gesture perceptual-loss autoencoder (flow).

    python -m core train-perceptual --data ../shared/data --out checkpoints/flow/perceptual.safetensors
"""
import argparse
import time

import torch

from .. import validation as check
from ..errors import GestureError
from ..paths import DEFAULT_DATA
from ..models.perceptual import DEFAULT_PATH, save_perceptual
from ..training.flow import flow_training_data
from ..training.perceptual import train_perceptual_net


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", default=str(DEFAULT_DATA),
                        help="dataset folder (the shared data with zeggs_upper9/)")
    parser.add_argument("--out", default=str(DEFAULT_PATH), help="output .safetensors")
    parser.add_argument("--steps", type=check.cli_int(1), default=2000)
    parser.add_argument("--window", type=check.cli_int(4), default=64, help="frames per window (multiple of 4)")
    parser.add_argument("--stride", type=check.cli_int(1), default=8)
    parser.add_argument("--batch-size", type=check.cli_int(1), default=64)
    parser.add_argument("--lr", type=check.cli_float(0.0, 10.0, minimum_inclusive=False), default=1e-3)
    parser.add_argument("--seed", type=check.cli_int(0, check.MAX_SEED), default=0)
    parser.add_argument("--threads", type=check.cli_int(1, 1024), default=1)
    parser.add_argument("--root-encoding", choices=("offset", "velocity"), default="velocity",
                        help="pose encoding of the hips x/z (must match the flow it serves)")


def run(args) -> int:
    check.output_file(args.out, "--out", create_folder=True)
    torch.set_num_threads(args.threads)
    if args.window % 4:
        raise GestureError(f"--window must be a multiple of 4 (got {args.window})")
    started = time.time()
    data = flow_training_data(args.data, window=args.window, stride=args.stride, lookahead=0,
                              root_encoding=args.root_encoding)
    net, history = train_perceptual_net(data["train"]["pose"], data["val"]["pose"], steps=args.steps,
                                        batch_size=args.batch_size, lr=args.lr, seed=args.seed)
    extra = {"encoding": data["encoding"], "active": data["active"], "window": args.window,
             "steps": args.steps, "seconds": round(time.time() - started, 1),
             "train_windows": int(data["train"]["pose"].shape[0]),
             "history": [list(h) for h in history],
             "command": "python -m core train-perceptual " + " ".join(
                 f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items() if k != "command")}
    save_perceptual(args.out, net, extra)
    print(f"saved {args.out}: final train L1 {history[-1][1]:.4f}, val L1 {history[-1][2]}")
    return 0
