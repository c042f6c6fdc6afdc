"""Helpers shared by `train-fgd` and `evaluate`: dataset location, positions, machine description."""
from __future__ import annotations

import os
import platform
import shlex
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
DEFAULT_DATA = (REPO / ".." / "shared" / "data").resolve()


def positions_of(motion) -> np.ndarray:
    """Global joint positions (T, J, 3) in metres of a Motion (forward kinematics)."""
    from ..skeleton import fk

    positions, _ = fk(motion)
    return np.asarray(positions, dtype=np.float64)


def machine_description() -> str:
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    cores = os.cpu_count()
    return (f"{cpu}, {cores} logical CPU cores visible, torch {torch.__version__} "
            f"({torch.get_num_threads()} thread(s)), Python {platform.python_version()}, {platform.system()}")


def command_line() -> str:
    argv = list(sys.argv)
    if argv and argv[0].endswith("__main__.py"):
        argv = ["python", "-m", "core"] + argv[1:]
    return " ".join(shlex.quote(a) for a in argv)


def relative(path) -> str:
    path = Path(path).resolve()
    try:
        return str(path.relative_to(REPO))
    except ValueError:
        pass
    try:
        return "../" + str(path.relative_to(REPO.parent))
    except ValueError:
        return str(path)
