"""The function a Dask worker is sent for each line of `python -m core batch`.

The scheduler and the workers unpickle the task graph, and a `dask worker` started outside the
checkout cannot import core, so the task is pickle.loads of a payload (call()) that, unpickled
on the worker, calls run_line, itself pickled by value. run_line makes the checkout importable,
then hands the line to core.commands.batch_worker, which is imported once per worker process and
so keeps its loaded generators between lines.
"""


class _Call:
    """Pickles as "call function(*arguments)", so unpickling it runs the call."""

    def __init__(self, function, arguments):
        self.function, self.arguments = function, arguments

    def __reduce__(self):
        return self.function, self.arguments


def call(package: str, repo: str, line: dict) -> bytes:
    """The payload for client.submit(pickle.loads, payload): run_line(package, repo, line)."""
    import sys

    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    return cloudpickle.dumps(_Call(run_line, (package, repo, line)))


def run_line(package: str, repo: str, line: dict) -> dict:
    """package: the name core is imported as on the client ("core"); repo: the client's checkout,
    used where the worker cannot import the package (the same path on every machine)."""
    import importlib
    import importlib.util
    import sys

    module = f"{package}.commands.batch_worker"
    try:
        found = importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        found = False
    if not found:
        sys.path.insert(0, repo)
        importlib.invalidate_caches()
    return importlib.import_module(module).run_line(line)
