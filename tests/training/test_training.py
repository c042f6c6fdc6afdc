"""The shared training loop: loss goes down, checkpoints resume, logs are written, DDP on CPU."""
import csv
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from torch import nn

from core.checkpoint import load_checkpoint
from core.training import TrainConfig, fit
from core.training.loop import _batch_rows

REPO = Path(__file__).resolve().parents[2]


class NoisyRegression(nn.Module):
    """Tiny model with the training_loss() contract; randomness from torch's global RNG."""

    def __init__(self):
        super().__init__()
        self.linear = nn.Linear(4, 2)

    def training_loss(self, batch):
        noise = 0.01 * torch.randn_like(batch["y"])
        loss = ((self.linear(batch["x"]) - batch["y"] - noise) ** 2).mean()
        return loss, {"mse": loss.detach()}


def regression_windows(n, seed):
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 4, generator=generator)
    w = torch.tensor([[1.0, -2.0], [0.5, 0.0], [0.0, 1.0], [-1.0, 0.3]])
    return {"x": x, "y": x @ w}


def tiny_config(**overrides):
    values = dict(steps=60, batch_size=8, lr=0.05, warmup_steps=5, log_every=10, val_every=20,
                  checkpoint_every=20, checkpoint_every_minutes=None, ema_decay=None, seed=3)
    values.update(overrides)
    return TrainConfig(**values)


def read_log(path):
    with open(path) as handle:
        return list(csv.DictReader(handle))


def test_fit_lowers_validation_loss_and_writes_log_and_checkpoint(tmp_path):
    torch.manual_seed(0)
    model = NoisyRegression()
    result = fit(model, regression_windows(64, 1), regression_windows(16, 2), tiny_config(),
                 tmp_path, {"kind": "toy"}, log=lambda _: None)
    assert result.steps == 60
    first, last = result.val_history[0][1], result.val_history[-1][1]
    assert last < 0.5 * first
    rows = read_log(tmp_path / "train_log.csv")
    assert [int(r["step"]) for r in rows] == [10, 20, 30, 40, 50, 60]
    assert rows[-1]["val_loss"] != ""
    state, config = load_checkpoint(tmp_path / "model.safetensors")
    assert config["kind"] == "toy" and config["training"]["step"] == 60
    assert torch.equal(state["linear.weight"], model.linear.weight.detach())


class Interrupt(Exception):
    pass


def test_interrupted_run_resumes_to_the_same_weights(tmp_path):
    torch.manual_seed(0)
    straight = NoisyRegression()
    fit(straight, regression_windows(64, 1), None, tiny_config(), tmp_path / "a", {}, log=lambda _: None)

    def stop_at_step_50(line):
        if line.startswith("step 50/"):
            raise Interrupt  # after the step-40 checkpoint, before the step-60 one

    torch.manual_seed(0)
    with pytest.raises(Interrupt):
        fit(NoisyRegression(), regression_windows(64, 1), None, tiny_config(), tmp_path / "b", {},
            log=stop_at_step_50)
    resumed = NoisyRegression()  # fresh init: everything must come from resume.safetensors
    torch.manual_seed(99)
    fit(resumed, regression_windows(64, 1), None, tiny_config(), tmp_path / "b", {}, log=lambda _: None)
    assert torch.equal(resumed.linear.weight, straight.linear.weight)
    rows = read_log(tmp_path / "b" / "train_log.csv")
    assert [int(r["step"]) for r in rows] == [10, 20, 30, 40, 50, 60]


def test_ema_weights_are_what_is_saved(tmp_path):
    torch.manual_seed(0)
    model = NoisyRegression()
    fit(model, regression_windows(64, 1), None, tiny_config(ema_decay=0.9), tmp_path, {}, log=lambda _: None)
    state, _ = load_checkpoint(tmp_path / "model.safetensors")
    resume, _ = load_checkpoint(tmp_path / "resume.safetensors")
    assert torch.equal(state["linear.weight"], resume["ema.linear.weight"])
    assert not torch.equal(resume["ema.linear.weight"], resume["model.linear.weight"])


def test_ranks_draw_disjoint_rows_within_a_step():
    a = _batch_rows(5, 100, 8, world=2, rank=0, seed=0)
    b = _batch_rows(5, 100, 8, world=2, rank=1, seed=0)
    assert len(set(a.tolist()) | set(b.tolist())) == 16
    assert torch.equal(a, _batch_rows(5, 100, 8, world=2, rank=0, seed=0))


DDP_SCRIPT = textwrap.dedent("""
    import json, os, sys
    import torch
    sys.path.insert(0, {repo!r})
    sys.path.insert(0, {tests!r})
    torch.set_num_threads(1)
    from test_training import NoisyRegression, regression_windows, tiny_config
    from core.training import fit
    torch.manual_seed(0)
    model = NoisyRegression()
    result = fit(model, regression_windows(64, 1), regression_windows(16, 2), tiny_config(),
                 {out!r}, {{}}, log=lambda _: None)
    if int(os.environ["RANK"]) == 0:
        json.dump({{"steps": result.steps, "val": result.val_history,
                   "shape": list(model.linear.weight.shape)}}, open({result!r}, "w"))
""")


def test_two_process_ddp_on_cpu_with_gloo(tmp_path):
    script = tmp_path / "ddp_fit.py"
    result_path = tmp_path / "result.json"
    script.write_text(DDP_SCRIPT.format(repo=str(REPO), tests=str(Path(__file__).resolve().parent),
                                        out=str(tmp_path / "run"), result=str(result_path)))
    env = dict(os.environ, OMP_NUM_THREADS="1")
    for attempt in range(2):
        completed = subprocess.run(
            [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", str(script)],
            env=env, capture_output=True, text=True, timeout=300)
        # another job on this machine can take the rendezvous port between its choice and its use
        if completed.returncode == 0 or "address already in use" not in completed.stderr.lower():
            break
    assert completed.returncode == 0, completed.stderr[-3000:]
    result = json.loads(result_path.read_text())
    assert result["steps"] == 60 and result["shape"] == [2, 4]
    assert result["val"][-1][1] < 0.5 * result["val"][0][1]
    assert (tmp_path / "run" / "model.safetensors").is_file()
