"""Where the time of one generation goes, stage by stage: the benchmark's profile of a whole
`python -m core generate` process and of the add-on's Generate (scripts/benchmark_addon.py).

The stages are the pipeline's own functions, wrapped with a clock for one run (nothing in the
pipeline knows about it). Imports come first, in their own stages, so this module imports nothing
heavy itself: `python -m core.commands.stages generate ARGS...` prints the stages of that command
as one JSON line on stdout.
"""
import functools
import importlib
import json
import sys
import time

STARTED = time.perf_counter()


class Stages:
    """{label: seconds} summed over the calls of wrapped functions (`seconds`), and the same without
    the time of the wrapped calls inside them (`own`: the stages add up to the whole)."""

    def __init__(self):
        self.seconds, self.own = {}, {}
        self._undo = []
        self._inside = []   # the time of wrapped calls made by each running wrapped call

    def add(self, label, seconds, own=None):
        self.seconds[label] = self.seconds.get(label, 0.0) + seconds
        self.own[label] = self.own.get(label, 0.0) + (seconds if own is None else own)

    def imports(self, label, *modules):
        started = time.perf_counter()
        for name in modules:
            importlib.import_module(name)
        self.add(label, time.perf_counter() - started)

    def wrap(self, owner, name, label):
        """Time every call of owner.name (a module's function or a class's method) as `label`."""
        function = getattr(owner, name)

        @functools.wraps(function)
        def timed(*args, **kwargs):
            started = time.perf_counter()
            self._inside.append(0.0)
            try:
                return function(*args, **kwargs)
            finally:
                seconds = time.perf_counter() - started
                self.add(label, seconds, seconds - self._inside.pop())
                if self._inside:
                    self._inside[-1] += seconds

        setattr(owner, name, timed)
        self._undo.append((owner, name, function))

    def restore(self):
        for owner, name, function in reversed(self._undo):
            setattr(owner, name, function)
        self._undo.clear()


def wrap_pipeline(stages, package="core"):
    """The pipeline's stages (core or the add-on's copy of it, `package`)."""
    def module(name):
        return importlib.import_module(f"{package}.{name}")

    diffusion, flow = module("models.diffusion"), module("models.flow")
    stages.wrap(module("models.generator"), "load_generator", "model load")
    for generator in (diffusion.DiffusionGenerator, flow.FlowGenerator):
        stages.wrap(generator, "speech_features", "speech features")
        stages.wrap(generator, "sample", "sampling")
    stages.wrap(module("speech.vad"), "speech_activity", "voice activity (Silero)")
    stages.wrap(module("speech.prosody"), "pitch_track", "pitch (Praat)")
    stages.wrap(module("pipeline.generate"), "rhythm_map", "speech rhythm")
    stages.wrap(module("pipeline.style_guidance"), "styled", "style correction")
    stages.wrap(module("pipeline.generate"), "whole_body", "body model")
    stages.wrap(module("pipeline.generate"), "generate_takes", "pipeline")
    stages.wrap(module("rig.legs"), "plant_feet", "leg IK")
    stages.wrap(module("motion.motion").Motion, "resample", "resampling")


def profile_cli(argv):
    """The stages of `python -m core <argv>` in this process: {label: own seconds}, which add up to
    the whole process ("other": reading the speech, checking options, what no stage names)."""
    stages = Stages()
    stages.add("Python start", STARTED - _process_start())
    stages.imports("import numpy", "numpy")
    stages.imports("import torch", "torch")
    stages.imports("import core and scipy", "core.speech.features", "core.models.diffusion", "core.models.flow",
                   "core.pipeline.generate", "core.pipeline.style_guidance", "core.rig.legs", "core.motion.bvh",
                   "core.commands.generate")
    wrap_pipeline(stages)
    stages.wrap(importlib.import_module("core.motion.bvh"), "write_bvh_takes", "write BVH")
    from core.commands import cli

    code = cli.main(list(argv))
    whole = time.perf_counter() - _process_start()
    stages.add("other", whole - sum(stages.own.values()))
    if code:
        raise SystemExit(code)
    return stages.own


def _process_start() -> float:
    """This process's start on the perf_counter clock (Linux: /proc/self/stat's start time)."""
    try:
        with open("/proc/self/stat") as handle:
            ticks = int(handle.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/uptime") as handle:
            uptime = float(handle.read().split()[0])
        import os

        return time.perf_counter() - (uptime - ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return STARTED


if __name__ == "__main__":
    seconds = profile_cli(sys.argv[1:])
    sys.stdout.flush()
    print("STAGES " + json.dumps(seconds))
