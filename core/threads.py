"""How many torch CPU threads generation uses: decided here, for the CLI and the add-on.

One thread is the default for both generators: these small networks run thousands of short
operations, and intra-op threads wait for each other whenever another process holds a core, so one
thread is never much slower where the CPU is free and is the fast choice wherever it is not
(docs/reports/BENCHMARK.md, "Threads").
"""
import contextlib

DEFAULT_THREADS = 1


def generation_threads(requested=None) -> int:
    """The thread count to use: `requested` if given (validated by the caller), else the default."""
    return DEFAULT_THREADS if requested is None else int(requested)


@contextlib.contextmanager
def torch_threads(requested=None):
    """Run the block with generation_threads(requested) torch threads, and as many BLAS threads
    for numpy, then restore the previous counts (torch's setting is global to the process: the
    add-on shares it with Blender)."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(generation_threads(requested))
    try:
        with blas_threads(generation_threads(requested)):
            yield
    finally:
        torch.set_num_threads(previous)


@contextlib.contextmanager
def blas_threads(count: int):
    """numpy's BLAS with `count` threads in the block: its float32 products sum in another order
    with other thread counts, so the same seed gives the same bits on any machine and in a Dask
    worker. A no-op where threadpoolctl is missing (Blender's Python)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        yield
        return
    with threadpool_limits(limits=int(count), user_api="blas"):
        yield
