"""The shared training loop for every generator (diffusion, flow).

    fit(model, train_windows, val_windows, train_config, out_dir, checkpoint_config) -> FitResult

- `model`: an nn.Module with `training_loss(batch: dict[str, Tensor]) -> (loss, logs: dict)`;
  `loss` is a scalar tensor, `logs` maps names to floats (or 0-d tensors) for the console.
  Randomness inside `training_loss` must come from torch's global RNG (seeded here per rank).
- `train_windows` / `val_windows`: dict of tensors with the same first dimension N
  (e.g. `core.training.dataset.windows(...)` -> pose=(N, L, C), speech=(N, L*k, D)). A batch is the same
  dict indexed by a set of rows, moved to the training device.
- `train_config`: `TrainConfig` (steps, batch size, learning rate, warm-up, EMA, intervals,
  time budget, seed).
- `out_dir`: gets `model.safetensors` (+ `model.config.json`: the inference weights, EMA if
  enabled, with `checkpoint_config` and a "training" summary in the config), `resume.safetensors`
  (model + EMA + optimiser + RNG; `fit` continues from it when present) and `train_log.csv`.
- `checkpoint_config`: JSON-serialisable dict the generator needs to rebuild itself (model sizes,
  pose encoding, feature config); stored as-is in every saved checkpoint.

Launch under `torchrun --nproc_per_node=P` to train with DistributedDataParallel: gloo on CPU,
nccl on GPU. Each rank draws different rows of the same per-epoch permutation; rank 0 writes.

The learning rate (`_lr_at`) and the EMA (`_update_ema`) are plain functions of the step rather
than torch's `LambdaLR` / `AveragedModel`: LambdaLR computes `lr * (step + 1) / warmup` as
`lr * ((step + 1) / warmup)`, which rounds differently on some steps, so retraining would no
longer reproduce the shipped checkpoints' bits;
AveragedModel's built-in EMA uses lerp (other rounding again), keeps a deep copy of the module
and a counter that resume would have to store, while the EMA here is the state dict that
`model.safetensors` ships.
"""
from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
import torch.distributed as dist
from torch import nn

from ..checkpoint import load_checkpoint, save_checkpoint
from ..errors import GestureError

LOG_COLUMNS = ["step", "seconds", "samples_seen", "lr", "train_loss", "val_loss"]


@dataclass
class TrainConfig:
    steps: int = 5000
    batch_size: int = 32
    lr: float = 2e-4
    weight_decay: float = 0.0
    warmup_steps: int = 500
    min_lr_ratio: float = 0.1          # cosine decay ends at lr * min_lr_ratio
    grad_clip: float = 1.0
    ema_decay: float | None = 0.999    # None: ship the raw weights
    log_every: int = 50
    val_every: int = 250
    checkpoint_every: int = 500        # steps; also on the time budget and at the end
    checkpoint_every_minutes: float | None = 5.0
    max_minutes: float | None = None   # stop (and save) after this much wall-clock time
    seed: int = 0
    val_batch_size: int = 64
    val_seed: int = 1234               # validation loss uses fixed noise, so curves are comparable
    num_threads: int | None = None     # torch intra-op threads on CPU (None: leave torch's default)
    device: str | None = None          # None: cuda if available, else cpu

    @classmethod
    def from_dict(cls, values: dict) -> "TrainConfig":
        known = {f for f in cls.__dataclass_fields__}
        return cls(**{k: v for k, v in values.items() if k in known})


@dataclass
class FitResult:
    steps: int
    train_loss: float
    val_loss: float | None
    seconds: float
    samples_seen: int
    val_history: list = field(default_factory=list)   # [(step, val_loss)]
    model_path: Path | None = None


class _LossModule(nn.Module):
    """DDP hooks gradients on forward(); the models expose training_loss() instead."""

    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, batch):
        return self.model.training_loss(batch)


def _distributed_setup(device_pref):
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if device_pref:
        device = torch.device(device_pref)
    elif torch.cuda.is_available():
        device = torch.device("cuda", local_rank if world > 1 else 0)
    else:
        device = torch.device("cpu")
    created = world > 1 and not dist.is_initialized()
    if created:
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    return world, rank, device, created


def _num_rows(windows: dict) -> int:
    sizes = {k: int(v.shape[0]) for k, v in windows.items()}
    if not sizes or len(set(sizes.values())) != 1:
        raise GestureError(f"training windows must share their first dimension, got {sizes}")
    if next(iter(sizes.values())) == 0:
        raise GestureError("no training windows: the dataset is shorter than one window; "
                           "use a shorter --window or more data")
    return next(iter(sizes.values()))


def _batch_rows(step, n_rows, batch_size, world, rank, seed):
    """Rows for this rank at this step: a pure function of step, so resuming needs no state."""
    per_step = batch_size * world
    steps_per_epoch = max(1, n_rows // per_step)
    epoch, within = divmod(step, steps_per_epoch)
    generator = torch.Generator().manual_seed(seed * 1_000_003 + epoch)
    order = torch.randperm(n_rows, generator=generator)
    if n_rows < per_step:  # tiny datasets: repeat the permutation
        order = order.repeat(math.ceil(per_step / n_rows))
    start = within * per_step + rank * batch_size
    return order[start:start + batch_size]


def _take(windows, rows, device):
    return {k: v[rows].to(device, non_blocking=True) for k, v in windows.items()}


def _lr_at(step, cfg: TrainConfig):
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    progress = min(1.0, (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps))
    cosine = 0.5 * (1 + math.cos(math.pi * progress))
    return cfg.lr * (cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * cosine)


def _float(value):
    return float(value.detach()) if torch.is_tensor(value) else float(value)


@torch.no_grad()
def validation_loss(model, val_windows, cfg: TrainConfig, device) -> float | None:
    """Mean training loss over all validation rows with fixed noise (same seed every time)."""
    if not val_windows:
        return None
    n = _num_rows(val_windows)
    was_training = model.training
    model.eval()
    total, count = 0.0, 0
    devices = [device] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=devices):
        torch.manual_seed(cfg.val_seed)
        for start in range(0, n, cfg.val_batch_size):
            rows = torch.arange(start, min(n, start + cfg.val_batch_size))
            loss, _ = model.training_loss(_take(val_windows, rows, device))
            total += float(loss) * len(rows)
            count += len(rows)
    model.train(was_training)
    return total / count


def _optimizer_tensors(optimizer):
    """AdamW state as flat tensors + JSON (safetensors only stores tensors; never pickle)."""
    state = optimizer.state_dict()
    tensors, scalars = {}, {}
    for index, values in state["state"].items():
        for name, value in values.items():
            if torch.is_tensor(value):
                tensors[f"optim.{index}.{name}"] = value
            else:
                scalars[f"{index}.{name}"] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def _load_optimizer(optimizer, tensors, meta):
    state = {}
    for key, value in tensors.items():
        if key.startswith("optim."):
            _, index, name = key.split(".", 2)
            state.setdefault(int(index), {})[name] = value
    for key, value in meta["scalars"].items():
        index, name = key.split(".", 1)
        state.setdefault(int(index), {})[name] = value
    optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


def _save(out_dir, model, ema, optimizer, checkpoint_config, summary, cfg):
    weights = ema if ema is not None else model.state_dict()
    config = dict(checkpoint_config)
    config["training"] = summary
    save_checkpoint(out_dir / "model.safetensors", weights, config)
    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
    if ema is not None:
        tensors.update({f"ema.{k}": v for k, v in ema.items()})
    optim_tensors, optim_meta = _optimizer_tensors(optimizer)
    tensors.update(optim_tensors)
    tensors["rng.cpu"] = torch.get_rng_state()
    if torch.cuda.is_available():
        tensors["rng.cuda"] = torch.cuda.get_rng_state()
    resume_config = {"summary": summary, "optimizer": optim_meta, "train_config": asdict(cfg),
                     "checkpoint_config": checkpoint_config}
    save_checkpoint(out_dir / "resume.safetensors", tensors, resume_config)


def _resume(resume_path, model, ema, optimizer, device, rank):
    """Load model, EMA, optimiser and RNG state from resume.safetensors ->
    (ema, (step, samples seen, seconds trained, val history))."""
    tensors, meta = load_checkpoint(resume_path)
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    if ema is not None and any(k.startswith("ema.") for k in tensors):
        ema = {k[4:]: v.to(device) for k, v in tensors.items() if k.startswith("ema.")}
    _load_optimizer(optimizer, tensors, meta["optimizer"])
    summary = meta["summary"]
    if rank == 0 and "rng.cpu" in tensors:
        torch.set_rng_state(tensors["rng.cpu"])
    return ema, (summary["step"], summary["samples_seen"], summary["seconds"],
                 [tuple(x) for x in summary.get("val_history", [])])


def _open_log(out_dir: Path, start_step: int):
    """train_log.csv opened for writing, keeping the rows up to the step we resume from."""
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / "train_log.csv"
    kept = []
    if start_step > 0 and log_path.is_file():  # drop rows logged after the checkpoint we resume
        with open(log_path, newline="") as handle:
            kept = [row for row in csv.DictReader(handle) if int(row["step"]) <= start_step]
    log_file = open(log_path, "w", newline="")
    writer = csv.writer(log_file)
    writer.writerow(LOG_COLUMNS)
    writer.writerows([[row.get(c, "") for c in LOG_COLUMNS] for row in kept])
    return log_file, writer


def _optimizer_step(trainer, model, optimizer, batch, lr, step, cfg: TrainConfig):
    """One AdamW step at learning rate lr -> (loss, logs)."""
    for group in optimizer.param_groups:
        group["lr"] = lr
    loss, logs = trainer(batch)
    if not torch.isfinite(loss):
        raise GestureError(f"training diverged at step {step} (loss {float(loss)}); "
                           "lower --lr or check the data")
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if cfg.grad_clip:
        nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
    optimizer.step()
    return loss, logs


@torch.no_grad()
def _update_ema(ema: dict, model: nn.Module, step: int, ema_decay: float) -> None:
    # warm-up of the decay: with a fixed 0.999 a short run's EMA would still be mostly the
    # initial weights (0.999^800 = 0.45)
    decay = min(ema_decay, (1 + step) / (10 + step))
    for k, v in model.state_dict().items():
        if v.dtype.is_floating_point:
            ema[k].mul_(decay).add_(v.detach(), alpha=1 - decay)
        else:
            ema[k].copy_(v)


def fit(model: nn.Module, train_windows: dict, val_windows: dict | None, train_config: TrainConfig,
        out_dir, checkpoint_config: dict, log=print) -> FitResult:
    cfg = train_config
    out_dir = Path(out_dir)
    world, rank, device, created_group = _distributed_setup(cfg.device)
    is_main = rank == 0
    if cfg.num_threads:
        torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed * 100 + rank)
    n_rows = _num_rows(train_windows)
    json.dumps(checkpoint_config)  # fail now, not after an hour, if it cannot be saved

    model.to(device)
    model.train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    ema = ({k: v.detach().clone() for k, v in model.state_dict().items()}
           if cfg.ema_decay else None)
    start_step, samples_seen, elapsed_before = 0, 0, 0.0
    val_history: list = []
    resume_path = out_dir / "resume.safetensors"
    if resume_path.is_file():
        ema, (start_step, samples_seen, elapsed_before, val_history) = _resume(
            resume_path, model, ema, optimizer, device, rank)
        if is_main:
            log(f"resuming from {resume_path} at step {start_step}")

    trainer = _LossModule(model)
    if world > 1:
        trainer = nn.parallel.DistributedDataParallel(
            trainer, device_ids=[device.index] if device.type == "cuda" else None)

    if is_main:
        log_file, writer = _open_log(out_dir, start_step)
        log(f"training on {device} x{world}: {n_rows} windows, batch {cfg.batch_size}/rank, "
            f"{sum(p.numel() for p in model.parameters()):,} parameters, steps {start_step}->{cfg.steps}")

    t0 = time.time()
    last_save = t0
    running, running_n = 0.0, 0
    train_loss = float("nan")
    val_loss = val_history[-1][1] if val_history else None
    step = start_step

    def summary_now():
        return {"step": step, "samples_seen": samples_seen, "seconds": round(elapsed_before + time.time() - t0, 1),
                "train_loss": train_loss, "val_loss": val_loss, "val_history": val_history,
                "world_size": world, "device": str(device), "train_config": asdict(cfg)}

    while step < cfg.steps:
        rows = _batch_rows(step, n_rows, cfg.batch_size, world, rank, cfg.seed)
        batch = _take(train_windows, rows, device)
        lr = _lr_at(step, cfg)
        loss, logs = _optimizer_step(trainer, model, optimizer, batch, lr, step, cfg)
        if ema is not None:
            _update_ema(ema, model, step, cfg.ema_decay)
        step += 1
        samples_seen += len(rows) * world
        running += float(loss.detach())
        running_n += 1

        elapsed = time.time() - t0
        out_of_time = cfg.max_minutes is not None and (elapsed_before + elapsed) / 60 >= cfg.max_minutes
        if world > 1:  # every rank must stop at the same step
            flag = torch.tensor([1.0 if out_of_time else 0.0], device=device)
            dist.all_reduce(flag)
            out_of_time = bool(flag.item() > 0)
        last = step >= cfg.steps or out_of_time

        if step % cfg.log_every == 0 or last:
            train_loss = running / max(1, running_n)
            if world > 1:
                mean = torch.tensor([train_loss], device=device)
                dist.all_reduce(mean)
                train_loss = float(mean) / world
            running, running_n = 0.0, 0
            do_val = step % cfg.val_every == 0 or last
            if do_val and is_main:
                val_loss = validation_loss(model, val_windows, cfg, device)
                if val_loss is not None:
                    val_history.append((step, val_loss))
            if is_main:
                writer.writerow([step, round(elapsed_before + elapsed, 1), samples_seen, f"{lr:.3g}",
                                 f"{train_loss:.5f}", "" if not do_val or val_loss is None else f"{val_loss:.5f}"])
                log_file.flush()
                extra = " ".join(f"{k} {_float(v):.4g}" for k, v in logs.items())
                val_text = f" val {val_loss:.4f}" if do_val and val_loss is not None else ""
                log(f"step {step}/{cfg.steps} loss {train_loss:.4f}{val_text} lr {lr:.2e} "
                    f"{step - start_step and (step - start_step) / max(elapsed, 1e-9):.2f} it/s {extra}")
        timed_save = (cfg.checkpoint_every_minutes is not None
                      and time.time() - last_save >= cfg.checkpoint_every_minutes * 60)
        if is_main and (step % cfg.checkpoint_every == 0 or timed_save or last):
            _save(out_dir, model, ema, optimizer, checkpoint_config, summary_now(), cfg)
            last_save = time.time()
        if last:
            break

    if is_main:
        log_file.close()
    if world > 1:
        dist.barrier()
    if created_group:
        # a process that exits with the group's threads alive aborts now and then ("terminate
        # called without an active exception"), failing the whole torchrun
        dist.destroy_process_group()
    result = FitResult(steps=step, train_loss=train_loss, val_loss=val_loss,
                       seconds=elapsed_before + time.time() - t0, samples_seen=samples_seen,
                       val_history=val_history, model_path=out_dir / "model.safetensors")
    if ema is not None:  # leave the model in the state that was shipped
        model.load_state_dict(ema)
    return result
