"""`python -m core train-fgd`: train the FGD feature autoencoders (one per window length) on the
training clips' global joint positions and ship them in checkpoints/fgd/."""
from __future__ import annotations

import csv
import datetime
import time
from pathlib import Path

from ..checkpoint import save_checkpoint
from .. import validation as check
from ..atomic import atomic_write, write_text
from ..errors import DatasetError
from ..paths import DEFAULT_DATA
from ..evaluation.common import command_line, machine_description, positions_of, relative
from ..evaluation.fgd import FGD_DIR, LATENT, WINDOWS, checkpoint_path, make_windows, train_autoencoder


def add_arguments(parser) -> None:
    parser.add_argument("--data", default=str(DEFAULT_DATA), help="dataset root (default: ../shared/data)")
    parser.add_argument("--out", default=str(FGD_DIR), help="output folder (default: checkpoints/fgd)")
    parser.add_argument("--windows", type=check.cli_int(2), nargs="+", default=list(WINDOWS),
                        help="window lengths in frames at 20 fps (default: 30 60 90)")
    parser.add_argument("--steps", type=check.cli_int(1), default=3000, help="optimisation steps per window (default 3000)")
    parser.add_argument("--batch", type=check.cli_int(1), default=64)
    parser.add_argument("--lr", type=check.cli_float(0.0, 10.0, minimum_inclusive=False), default=5e-4)
    parser.add_argument("--seed", type=check.cli_int(0, check.MAX_SEED), default=0)
    parser.add_argument("--threads", type=check.cli_int(1, 1024), default=1, help="torch CPU threads (default 1)")


def run(args) -> int:
    import torch

    from ..training.dataset import load_dataset

    torch.set_num_threads(max(1, args.threads))
    out = check.output_folder(args.out, "--out", inputs=[args.data])
    print(f"loading dataset {args.data} ...", flush=True)
    data = load_dataset(args.data, fps=20)
    if not data.train:
        raise DatasetError(f"no training clips in {args.data}")
    train_pos = [positions_of(c.motion) for c in data.train]
    val_pos = [positions_of(c.motion) for c in data.val]
    fps = float(data.train[0].motion.fps)
    n_train = sum(len(p) for p in train_pos)
    n_val = sum(len(p) for p in val_pos)
    print(f"train: {len(train_pos)} clips, {n_train} frames; val: {len(val_pos)} clips, {n_val} frames", flush=True)

    names = list(data.train[0].motion.skeleton.names)
    facing = [names.index("RightArm"), names.index("LeftArm")] if {"RightArm", "LeftArm"} <= set(names) else None
    print(f"heading removed with the joints {facing} (RightArm, LeftArm)" if facing else
          "no RightArm/LeftArm joints: heading is not removed", flush=True)
    rows, summary = [], []
    started = time.time()
    for window in args.windows:
        history, row = _train_window(window, train_pos, val_pos, facing, fps, data, args, out)
        rows.extend(history)
        summary.append(row)
    _write_log(out / "train_log.csv", rows)
    markdown = _training_markdown(args, data, train_pos, n_train, n_val, summary, time.time() - started)
    write_text(out / "TRAINING.md", markdown)
    print(f"wrote {relative(out)}", flush=True)
    return 0


def _train_window(window, train_pos, val_pos, facing, fps, data, args, out):
    """Train and save the autoencoder of one window length -> (loss history, summary row)."""
    tw = make_windows(train_pos, window, facing_joints=facing)
    vw = make_windows(val_pos, window, facing_joints=facing) if val_pos else None
    print(f"[window {window}] {len(tw)} training windows, {0 if vw is None else len(vw)} validation windows",
          flush=True)
    t0 = time.time()

    def log(row):
        val = f", val {row['val_loss']:.4f}" if "val_loss" in row else ""
        print(f"[window {window}] step {row['step']}/{args.steps} epoch {row['epoch']}: "
              f"train {row['train_loss']:.4f}{val}", flush=True)

    model, config, history = train_autoencoder(tw, window, steps=args.steps, batch=args.batch, lr=args.lr,
                                               seed=args.seed, val_windows=vw, log=log, fps=fps,
                                               facing_joints=facing)
    seconds = time.time() - t0
    cfg = config.to_dict()
    cfg.update({
        "kind": "fgd_autoencoder", "input": "global joint positions (m), root x/z and heading (RightArm->LeftArm "
        "line) of the window's first frame removed, z-normalised per channel", "joints": list(data.train[0].motion.skeleton.names),
        "train_clips": [c.name for c in data.train], "val_clips": [c.name for c in data.val],
        "train_windows": int(len(tw)), "stride": window // 2, "steps": args.steps, "batch": args.batch,
        "lr": args.lr, "betas": [0.5, 0.999], "seed": args.seed, "loss": "L1 + L1 on frame differences",
        "final_train_loss": history[-1]["train_loss"], "final_val_loss": history[-1].get("val_loss"),
        "seconds": round(seconds, 1), "command": command_line("train-fgd", args),
    })
    save_checkpoint(checkpoint_path(window, out), model.state_dict(), cfg)
    return history, (window, len(tw), 0 if vw is None else len(vw), history[-1]["train_loss"],
                     history[-1].get("val_loss"), seconds)


def _write_log(path, rows) -> None:
    with atomic_write(path, newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=["window", "step", "epoch", "train_loss", "val_loss"])
        writer.writeheader()
        for row in rows:
            writer.writerow(row)


def _training_markdown(args, data, train_pos, n_train, n_val, summary, seconds) -> str:
    lines = [
        "# FGD feature autoencoders",
        "",
        "Frozen feature extractors for the Fréchet Gesture Distance of `python -m core evaluate`, "
        "trained by:",
        "",
        "```",
        command_line("train-fgd", args),
        "```",
        "",
        f"- Trained {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC on: {machine_description()}; "
        f"total {seconds:.0f} s.",
        f"- Data: `{relative(args.data)}` via `core.training.dataset.load_dataset(fps=20)`; training clips "
        f"{', '.join(c.name for c in data.train)} ({n_train} frames); the validation clips "
        f"({', '.join(c.name for c in data.val) or 'none'}, {n_val} frames) are used only for the loss "
        "column below, never for training.",
        f"- Input: the {train_pos[0].shape[1]} joints' global positions (metres) from forward kinematics, root x/z "
        "at each window's first frame subtracted and the heading of that frame (the RightArm-to-LeftArm line) "
        "rotated to face +z (invariance to where the character stands and faces), z-normalised with the "
        "training windows' per-channel mean/std (stored in each checkpoint).",
        f"- Recipe (GENEA 2020 / Yoon et al. 2020): Conv1D encoder (4 conv layers k=3, BatchNorm, LeakyReLU) + "
        f"fully connected layers to a {LATENT}-d latent, mirrored decoder; loss L1 on poses + L1 on frame "
        f"differences; Adam lr {args.lr}, betas (0.5, 0.999), batch {args.batch}; windows with stride n/2.",
        f"- Deviation: GENEA trained 10 epochs on Trinity (hours of motion); our training set is a few minutes, "
        f"so each autoencoder runs a fixed {args.steps} steps (many epochs) instead.",
        "- Features are always taken in `eval()` mode (BatchNorm uses its running statistics).",
        "",
        "| window (frames @ 20 fps) | training windows | validation windows | final train loss | final val loss | seconds |",
        "|---|---|---|---|---|---|",
    ]
    for window, ntw, nvw, tl, vl, sec in summary:
        lines.append(f"| {window} | {ntw} | {nvw} | {tl:.4f} | {'-' if vl is None else f'{vl:.4f}'} | {sec:.0f} |")
    lines += ["", "Files: `ae_w<window>.safetensors` (+ `.config.json`), `train_log.csv` (loss every 100 steps).", ""]
    return "\n".join(lines)
