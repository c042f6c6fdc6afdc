"""How many torch CPU threads generation uses: decided here, for the CLI and the add-on.

One thread is the default for both generators. Measured (docs/reports/BENCHMARK.md, "Threads"): on the
2-core machine shared with other jobs, two threads were 4-13x slower than one for diffusion and
6-17x slower for the flow (intra-op threads wait for each other whenever another process holds a
core, and these networks are small: thousands of short operations). One thread is never the slow
choice by much where the CPU is free, and it is the fast one wherever it is not.
"""
import contextlib

DEFAULT_THREADS = 1


def generation_threads(requested=None) -> int:
    """The thread count to use: `requested` if given (validated by the caller), else the default."""
    return DEFAULT_THREADS if requested is None else int(requested)


@contextlib.contextmanager
def torch_threads(requested=None):
    """Run the block with generation_threads(requested) torch threads, then restore the previous
    count (torch's setting is global to the process: the add-on shares it with Blender)."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(generation_threads(requested))
    try:
        yield
    finally:
        torch.set_num_threads(previous)
