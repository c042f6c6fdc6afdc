"""`python -m core <command>`: one module per command, each with add_arguments() and run()."""
import argparse
import importlib
import os
import sys

from ..errors import ArgumentError, GestureError

# command name -> (module in core.commands, one-line help); modules are imported only when their
# command runs, so `python -m core info` does not pay for torch.
COMMANDS = {
    "info": ("info", "summarise a BVH file, a motion array or a dataset folder"),
    "generate": ("generate", "turn speech (WAV/FLAC/OGG/MP3) into a BVH of gestures"),
    "batch": ("batch", "many speech files (a CSV manifest) -> gestures on a Dask cluster, resumable"),
    "train": ("train", "train a generator (diffusion or flow) on a dataset"),
    "benchmark": ("benchmark", "time each stage of generation on this machine"),
    "evaluate": ("evaluate", "objective evaluation (FGD, beat alignment, ...) -> docs/reports/EVALUATION.md"),
    "train-fgd": ("train_fgd", "train the FGD feature autoencoder"),
    "train-perceptual": ("train_perceptual", "train the gesture perceptual-loss autoencoder (flow)"),
    "style-eval": ("style_eval", "measure style transfer (both generators) on Bandai references -> docs/reports/STYLE_TRANSFER.md"),
}


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad option is an ArgumentError (one line on stderr, exit code 2) instead of
    the usage text and SystemExit."""

    def error(self, message):
        raise ArgumentError(f"{message} (see python -m {self.prog.removeprefix('python -m ')} --help)")


class Terminated(BaseException):
    """SIGTERM, raised like KeyboardInterrupt so that files being written are cleaned up."""


def _raise_terminated(signum, frame):
    raise Terminated()


def main(argv=None) -> int:
    """Run one command. Exit codes: 0 done, 2 a GestureError (bad input: one line on stderr),
    130 Ctrl-C, 143 SIGTERM, 1 an unexpected internal error (one line; GESTURE_TRACEBACK=1 shows
    the traceback). Outputs are written atomically (core.atomic), so an interrupt leaves the old
    files in place."""
    import signal
    import threading

    previous_handler = None
    if threading.current_thread() is threading.main_thread():
        previous_handler = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        return _run(argv)
    except GestureError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted (Ctrl-C); existing output files were left as they were", file=sys.stderr)
        return 130
    except Terminated:
        print("interrupted (SIGTERM); existing output files were left as they were", file=sys.stderr)
        return 143
    except MemoryError:
        print("error: out of memory; use shorter input or fewer takes", file=sys.stderr)
        return 2
    except Exception as error:   # a bug, not bad input: still one line for the user
        if os.environ.get("GESTURE_TRACEBACK"):
            raise
        print(f"error: internal error ({type(error).__name__}: {error}). Please report it with the "
              "command line; GESTURE_TRACEBACK=1 shows the details", file=sys.stderr)
        return 1
    finally:
        if previous_handler is not None:
            signal.signal(signal.SIGTERM, previous_handler)


def _run(argv) -> int:
    parser = argparse.ArgumentParser(prog="python -m core", description=__doc__)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_module, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in COMMANDS:
        parser.parse_args(argv or ["--help"])
        return 2
    name = argv[0]
    module = importlib.import_module(f".{COMMANDS[name][0]}", __package__)
    command_parser = _Parser(prog=f"python -m core {name}", description=COMMANDS[name][1])
    module.add_arguments(command_parser)
    args = command_parser.parse_args(argv[1:])
    return int(module.run(args) or 0)
