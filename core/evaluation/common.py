"""Helpers shared by the evaluation commands: progress lines, positions, machine description, paths in reports."""
from __future__ import annotations

import os
import platform
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from ..paths import REPO


def progress(text: str) -> None:
    """A time-stamped progress line on stdout (long evaluation runs)."""
    print(f"[{time.strftime('%H:%M:%S')}] {text}", flush=True)


def positions_of(motion) -> np.ndarray:
    """Global joint positions (T, J, 3) in metres of a Motion (forward kinematics)."""
    from ..motion.skeleton import fk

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


def command_line(name: str | None = None, args=None) -> str:
    """The command as typed (`python -m core ...`); when called in-process (sys.argv belongs to
    another program), rebuilt from the parsed arguments."""
    argv = list(sys.argv)
    if name is None or argv[1:2] == [name]:
        if argv and Path(argv[0]).name == "__main__.py" and Path(argv[0]).parent.name == "core":
            argv = ["python", "-m", "core"] + argv[1:]
        return " ".join(shlex.quote(a) for a in argv)
    parts = ["python", "-m", "core", name]
    for key, value in sorted(vars(args or {}).items()):
        flag = "--" + key.replace("_", "-")
        if isinstance(value, bool):
            parts += [flag] if value else []
        elif isinstance(value, (list, tuple)):
            parts += [flag] + [str(v) for v in value]
        elif value is not None:
            parts += [flag, str(value)]
    return " ".join(shlex.quote(a) for a in parts)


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
