"""Argument checks shared by the commands and the Python API: every value is checked up front,
before any long work, and refused with an ArgumentError (a GestureError) that names the option
and says what to give instead.

`name` is how the caller spells the option ("--seed" on the command line, "seed" in Python), so
one check serves both.
"""
import math
import numbers
import os
from pathlib import Path

import numpy as np

from .errors import ArgumentError, AudioError, OutputError

# torch.Generator.manual_seed keeps 32 bits of larger seeds in practice (2**32 gives the stream of
# 0), so this is the range in which different seeds give different takes in both generators
MAX_SEED = 2 ** 32 - 1
MAX_TAKES = 100          # a batch this large already needs several GB for long speech
# classifier-free guidance scale of the diffusion generator (1 = the plain model)
SPEECH_ADHERENCE_RANGE = (0.0, 10.0)
# speech rhythm on the motion (core.pipeline.rhythm): 1 = hold still through pauses; emphasis is the
# exponent on relative loudness (2 already doubles the gestures on speech 3.5 dB above its level)
PAUSE_CALM_RANGE = (0.0, 1.0)
EMPHASIS_RANGE = (0.0, 2.0)
STYLE_STRENGTH_RANGE = (0.0, 1.0)   # 0 = the plain output, 1 = the reference's statistics
ENERGY_RANGE = (0.0, 2.0)           # gesture amplitude over time: 0.2 a calm aside, 1 unchanged, 2 emphatic
MAX_FPS = 1000.0
MIN_FPS = 1.0
MAX_TEMPERATURE = 10.0   # noise scale; far beyond anything trained (1.0)
# more channels than this on one axis of a 2-D array means that axis is time, not channels
MAX_CHANNELS = 16


def integer(name, value, minimum=None, maximum=None, hint="") -> int:
    """`value` as an int; bool, float (even 2.0), strings and out-of-range values are refused."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ArgumentError(f"{name} must be a whole number, got {value!r} ({type(value).__name__}){hint}")
    value = int(value)
    _check_range(name, value, minimum, maximum, hint)
    return value


def number(name, value, minimum=None, maximum=None, hint="", minimum_inclusive=True) -> float:
    """`value` as a finite float within [minimum, maximum] (or (minimum, ...] when
    minimum_inclusive is False); NaN, inf, bool and non-numbers are refused."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ArgumentError(f"{name} must be a number, got {value!r} ({type(value).__name__}){hint}")
    value = float(value)
    if not math.isfinite(value):
        raise ArgumentError(f"{name} must be a finite number, got {value}{hint}")
    if minimum is not None and not minimum_inclusive and value <= minimum:
        raise ArgumentError(f"{name} must be greater than {minimum:g}, got {value:g}{hint}")
    _check_range(name, value, minimum if minimum_inclusive else None, maximum, hint)
    return value


def _check_range(name, value, minimum, maximum, hint):
    if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
        if minimum is not None and maximum is not None:
            wanted = f"between {_show(minimum)} and {_show(maximum)}"
        elif minimum is not None:
            wanted = f"at least {_show(minimum)}"
        else:
            wanted = f"at most {_show(maximum)}"
        raise ArgumentError(f"{name} must be {wanted}, got {_show(value)}{hint}")


def _show(value) -> str:
    return str(value) if isinstance(value, int) else f"{value:g}"


# ----------------------------------------------------------------------------- generation options

def seed_and_takes(seed, takes, seed_name="seed", takes_name="takes") -> tuple[int, int]:
    """Take k uses seed + k - 1, so the whole range must stay reproducible."""
    takes = integer(takes_name, takes, 1, MAX_TAKES)
    seed = integer(seed_name, seed, 0, MAX_SEED - takes + 1,
                   hint="" if takes == 1 else f" (take {takes} uses seed + {takes - 1})")
    return seed, takes


def steps(value, maximum, name="steps"):
    """None (the checkpoint's default) or a whole number of sampler steps in 1..maximum."""
    if value is None:
        return None
    return integer(name, value, 1, maximum, hint=f" (the model has {maximum} diffusion steps)"
                   if isinstance(value, numbers.Integral) and value > maximum else "")


def temperature(value, name="temperature"):
    if value is None:
        return None
    return number(name, value, 0.0, MAX_TEMPERATURE, hint=" (1 = as trained)")


def style_strength(value, name="style strength"):
    return number(name, value, *STYLE_STRENGTH_RANGE, hint=" (0 = no style, 1 = the reference's)")


def generation_options(audio16k, max_steps=None, **options):
    """The Python API's checks, shared by both generators (core.models.generator.Generator.generate):
    the speech array (see audio_array) and any of seed, takes, steps (when max_steps is given),
    temperature, style_strength, threads, pause_calm, emphasis (None = the checkpoint's default).
    Returns (mono float32 speech, the checked options)."""
    checked = dict(options)
    checked["seed"], checked["takes"] = seed_and_takes(options.get("seed", 0), options.get("takes", 1))
    if max_steps is not None and "steps" in options:
        checked["steps"] = steps(options["steps"], max_steps)
    for key, check in (("temperature", temperature), ("style_strength", style_strength), ("threads", threads),
                       ("pause_calm", pause_calm), ("emphasis", emphasis)):
        if key in options:
            checked[key] = check(options[key], key.replace("_", " "))
    return audio_array(audio16k, "the speech array"), checked


def pause_calm(value, name="pause calm"):
    return None if value is None else number(name, value, *PAUSE_CALM_RANGE)


def emphasis(value, name="emphasis"):
    return None if value is None else number(name, value, *EMPHASIS_RANGE)


def threads(value, name="threads"):
    if value is None:
        return None
    return integer(name, value, 1, 1024)


# ----------------------------------------------------------------------------- audio arrays

def audio_array(audio, name="the audio array") -> np.ndarray:
    """A speech array from the Python API -> float32 mono, as load_audio returns it.

    Integer PCM is scaled to [-1, 1) (int16 / 32768, unsigned 8-bit around 128, as in WAV files);
    two-dimensional arrays are mixed to mono by averaging the channels, whichever axis they are on
    ((N, 2) or (2, N)); an array whose channel axis cannot be told apart is refused, as are
    scalars, empty arrays, other dimensions, complex or non-numeric values and NaN/inf."""
    if isinstance(audio, (str, bytes, Path)):
        raise AudioError(f"{name} is a {type(audio).__name__}, not samples; read files with "
                         "core.speech.audio.load_audio(path) and pass its result")
    try:
        array = np.asarray(audio)
    except Exception as error:   # ragged lists and objects numpy cannot convert
        raise AudioError(f"{name} cannot be read as an array of samples ({error})") from error
    if array.dtype == np.bool_ or not (np.issubdtype(array.dtype, np.integer)
                                       or np.issubdtype(array.dtype, np.floating)):
        raise AudioError(f"{name} must hold real numbers (float or integer PCM), got dtype {array.dtype}")
    if array.ndim == 0:
        raise AudioError(f"{name} is a single number; pass a 1-D array of 16 kHz samples")
    if array.ndim > 2:
        raise AudioError(f"{name} has shape {array.shape}; pass 1-D mono samples or a 2-D "
                         "(samples, channels) array")
    if array.size == 0:
        raise AudioError(f"{name} is empty; pass an array with speech in it")
    if array.ndim == 2:
        array = _mix_to_mono(array, name)
    if np.issubdtype(array.dtype, np.integer):
        array = _scale_pcm(array)
    mono = np.ascontiguousarray(array, dtype=np.float32)
    if not np.isfinite(mono).all():
        raise AudioError(f"{name} contains NaN or infinite samples")
    return mono


def _mix_to_mono(array, name):
    rows, columns = array.shape
    if columns == 1 or (columns <= MAX_CHANNELS < rows):
        axis = 1                          # (samples, channels), the soundfile layout
    elif rows == 1 or (rows <= MAX_CHANNELS < columns):
        axis = 0                          # (channels, samples), the torchaudio / librosa layout
    else:
        raise AudioError(f"{name} has shape {array.shape}: cannot tell samples from channels. Pass "
                         f"a 1-D mono array or (samples, channels) with at most {MAX_CHANNELS} channels")
    if np.issubdtype(array.dtype, np.integer):
        array = _scale_pcm(array)
    return array.astype(np.float64).mean(axis=axis)


def _scale_pcm(array):
    info = np.iinfo(array.dtype)
    if info.min == 0:                     # unsigned: 8-bit WAV is centred on 128
        middle = (int(info.max) + 1) // 2
        return (array.astype(np.float64) - middle) / middle
    return array.astype(np.float64) / (int(info.max) + 1)


# ----------------------------------------------------------------------------- files

def same_file(a, b) -> bool:
    a, b = Path(a), Path(b)
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return os.path.abspath(a) == os.path.abspath(b)


def output_file(path, name="--out", inputs=(), create_folder=False) -> Path:
    """Check that `path` can be written before any long work: not a folder, not one of `inputs`
    (a speech file, a style reference, a checkpoint), its folder exists (or is created when
    create_folder) and is writable, an existing file there is writable."""
    if path is None or str(path) == "":
        raise OutputError(f"{name} is empty; give the file to write")
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{name} {path} is a folder; give a file name inside it")
    for source in inputs:
        if source is not None and same_file(path, source):
            raise OutputError(f"{name} {path} is also an input ({source}); writing it would destroy "
                              "the input. Choose another output file")
    folder = path.parent
    if not folder.exists():
        if not create_folder:
            raise OutputError(f"the folder of {name} does not exist: {folder}. Create it or choose another {name}")
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise OutputError(f"cannot create the folder {folder} for {name}: {error.strerror or error}") from error
    if not folder.is_dir():
        raise OutputError(f"{folder} (the folder of {name}) is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write to the folder {folder} ({name}); choose a folder you can write to")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"{name} {path} exists and is read-only; choose another file or make it writable")
    return path


def output_folder(path, name="--out", inputs=()) -> Path:
    """A folder that will receive several outputs: created if missing, must be writable and must
    not be (or be inside) an input folder listed in `inputs`."""
    if path is None or str(path) == "":
        raise OutputError(f"{name} is empty; give the folder to write into")
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{name} {path} is a file; give a folder (it is created if missing)")
    for source in inputs:
        if source is not None and same_file(path, source):
            raise OutputError(f"{name} {path} is also an input; choose another folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise OutputError(f"cannot create the folder {path} for {name}: {error.strerror or error}") from error
    if not os.access(path, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write to the folder {path} ({name}); choose a folder you can write to")
    return path


def input_file(path, name, suffixes=None) -> Path:
    if path is None or str(path) == "":
        raise ArgumentError(f"{name} is empty; give an existing file")
    path = Path(path)
    if not path.exists():
        raise ArgumentError(f"{name} {path} does not exist; give an existing file")
    if path.is_dir():
        raise ArgumentError(f"{name} {path} is a folder; give a file")
    if suffixes and path.suffix.lower() not in suffixes:
        raise ArgumentError(f"{name} {path} should be one of {', '.join(suffixes)}")
    return path


# ----------------------------------------------------------------------------- command-line types

def cli_int(minimum=None, maximum=None):
    """argparse `type=` for a whole number in [minimum, maximum]; the same messages as integer()."""
    def parse(text):
        import argparse
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
        try:
            return integer("value", value, minimum, maximum)
        except ArgumentError as error:
            raise argparse.ArgumentTypeError(str(error).removeprefix("value ")) from None
    parse.__name__ = "whole number"
    return parse


def cli_float(minimum=None, maximum=None, minimum_inclusive=True):
    """argparse `type=` for a finite number in its range (NaN and inf are refused)."""
    def parse(text):
        import argparse
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        try:
            return number("value", value, minimum, maximum, minimum_inclusive=minimum_inclusive)
        except ArgumentError as error:
            raise argparse.ArgumentTypeError(str(error).removeprefix("value ")) from None
    parse.__name__ = "number"
    return parse
