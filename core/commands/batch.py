"""`python -m core batch MANIFEST --out DIR [--scheduler ADDRESS | --workers N]`: many lines of
speech -> gestures on a Dask cluster (docs/BATCH.md).

MANIFEST is a CSV file with a header: `audio` (required), `name` (default: the audio's stem) and
an option of the generate command as a column (seed, generator, style, style_strength, fps,
...; dashes or underscores), parsed and checked by the generate command's own parser; paths are
relative to the manifest. Each line writes DIR/<name>.bvh, the same bytes as `python -m core
generate` with the same options (takes after the first: <name>_take2.bvh, ...). With --blend, each
line runs the add-on's batch entry on the scene instead and writes DIR/<name>.blend and .fbx.

The client (this process) reads the inputs, sends each line to a worker with its speech and
other input files (style reference, ...) as bytes, and writes what comes back atomically: a worker that dies leaves no
file in DIR, and Dask runs its lines again on another worker. DIR/.gesture-batch.json records
the hashes of each line's inputs (speech, options, checkpoint, style reference, scene) and
outputs; a rerun skips a line whose inputs and outputs are unchanged. Exit status 0 when every
line is done or skipped, 3 when any line failed (the others still run), 2 for a bad manifest.
"""
import csv
import hashlib
import json
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .. import validation as check
from ..atomic import atomic_set, write_text
from ..errors import ArgumentError, GestureError
from ..paths import REPO

RECORD = ".gesture-batch.json"
RECORD_VERSION = 1
FAILED_STATUS = 3
NAME_COLUMNS = ("audio", "name")
# every option of the generate command is one of these (tests/commands/test_batch.py checks it): a plain
# value; a file sent to the worker with the line (content hashed); a file opened by path on the
# worker (a checkpoint: large, shared by many lines; content hashed); not a column (the batch's own)
VALUE_COLUMNS = ("generator", "seed", "steps", "sampler", "speech_adherence", "pause_calm", "emphasis", "takes",
                 "fps", "temperature", "style_strength", "style_fps", "threads", "precision", "upper_body", "regenerate")
FILE_COLUMNS = ("style", "keys", "previous")
PATH_COLUMNS = ("checkpoint",)
NOT_COLUMNS = ("audio", "out", "quiet", "help")
VALUE_OR_FILE_COLUMNS = ("energy",)   # a number, or a file sent with the line
# what a Blender line takes; the scene's Speech Gestures settings decide everything else
BLEND_COLUMNS = ("generator", "seed", "takes", "checkpoint", "style_action")
TRUE, FALSE = ("1", "true", "yes", "y", "on"), ("0", "false", "no", "n", "off")


def add_arguments(parser):
    parser.add_argument("manifest", help="CSV with a header: audio (required), name, and generate's options as columns")
    parser.add_argument("--out", required=True, help="output folder (created if missing)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (docs/BATCH.md)")
    where.add_argument("--workers", type=check.cli_int(1, 1024), default=None,
                       help="without --scheduler: worker processes of a local Dask cluster (default: this "
                            "machine's cores, at most one per line to run)")
    parser.add_argument("--report", default=None, help="write the per-line report as JSON here")
    parser.add_argument("--blend", default=None, metavar="SCENE.blend",
                        help="run the add-on's batch entry on this scene per line: DIR/<name>.blend and .fbx")
    parser.add_argument("--armature", default=None, help="with --blend: the armature to animate")
    parser.add_argument("--blender", default=None, metavar="PATH",
                        help="with --blend: a Blender executable (default: the worker's Python with the bpy module)")
    parser.add_argument("--force", action="store_true", help="redo every line, even those already done")
    parser.add_argument("--wait", type=check.cli_float(0.0), default=300.0,
                        help="seconds to wait for a first worker to join --scheduler (default 300)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


@dataclass
class Line:
    number: int                 # the line number in the manifest (the header is line 1)
    name: str
    kind: str                   # "bvh" | "blend"
    outputs: list               # file names in DIR
    audio: Path = None
    audio_label: str = ""       # the speech file as the manifest gives it
    options: list = field(default_factory=list)   # generate's arguments but --audio, --out and the sent files
    files: dict = field(default_factory=dict)     # option -> (path, as the manifest gives it): sent with the line
    batch: list = field(default_factory=list)     # the add-on batch entry's arguments (Blender lines)
    scene: str = None           # Blender lines: the scene and the Blender executable (None: bpy module)
    blender: str = None
    inputs: dict = field(default_factory=dict)    # what the record's hash covers
    error: str = None
    status: str = "pending"
    worker: str = None
    seconds: float = 0.0
    attempts: list = field(default_factory=list)   # the workers that started the line, in order

    def key(self) -> str:
        return hashlib.sha256(json.dumps(self.inputs, sort_keys=True).encode()).hexdigest()


_hashes = {}   # (path, size, mtime) -> sha256: a checkpoint or scene shared by many lines is read once


def _file_hash(path) -> str:
    path = Path(path).resolve()
    stat = path.stat()
    identity = (str(path), stat.st_size, stat.st_mtime_ns)
    if identity not in _hashes:
        digest = hashlib.sha256()
        with open(path, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
        _hashes[identity] = digest.hexdigest()
    return _hashes[identity]


def _generate_parser():
    from . import generate
    from .cli import _Parser

    parser = _Parser(prog="python -m core generate")
    generate.add_arguments(parser)
    return parser


def _columns(parser, header, blend: bool) -> dict:
    """column as written -> its normalised name; unknown columns are refused with the list."""
    options = {action.dest: action for action in parser._actions if action.option_strings}
    takes = set(VALUE_COLUMNS) | set(FILE_COLUMNS) | set(PATH_COLUMNS) | set(VALUE_OR_FILE_COLUMNS)
    allowed = set(NAME_COLUMNS) | (set(BLEND_COLUMNS) if blend else set(options) & takes)
    columns = {}
    for column in header:
        name = (column or "").strip().lower().replace("-", "_")
        if name not in allowed:
            hint = ("with --blend the scene's Speech Gestures settings decide the rest" if blend and name in options
                    else "columns: " + ", ".join(sorted(allowed)))
            raise ArgumentError(f"the manifest has a column {column!r} that the batch does not take ({hint})")
        if name in columns.values():
            raise ArgumentError(f"the manifest has the column {name!r} twice")
        columns[column] = name
    if "audio" not in columns.values():
        raise ArgumentError("the manifest has no 'audio' column; its header must name one (audio,name,seed,...)")
    return columns


def _path(value: str, folder: Path) -> Path:
    path = Path(os.path.expanduser(value.strip()))
    return path if path.is_absolute() else folder / path


def _check_name(name: str) -> str:
    if not name or name in (".", "..") or name.startswith(".") or re.search(r"[/\\\x00]", name):
        raise ArgumentError(f"name {name!r} cannot be a file name in --out (no slashes, not empty, "
                            "not starting with a dot)")
    return name


def read_manifest(path, out_dir: Path, blend=None) -> list:
    """Every line of the manifest as a Line: its error set where the line cannot run."""
    from . import generate

    manifest = check.input_file(path, "MANIFEST")
    folder = manifest.resolve().parent
    parser = _generate_parser()
    try:
        with open(manifest, newline="", encoding="utf-8-sig") as handle:
            rows = list(csv.reader(handle))
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise ArgumentError(f"cannot read the manifest {manifest}: {error}") from error
    rows = [row for row in rows if any(cell.strip() for cell in row)]
    if not rows:
        raise ArgumentError(f"the manifest {manifest} is empty; it needs a header (audio,...) and a line per speech file")
    header, rows = rows[0], rows[1:]
    columns = _columns(parser, header, blend is not None)
    actions = {action.dest: action for action in parser._actions if action.option_strings}
    lines = []
    for number, row in enumerate(rows, start=2):
        if len(row) > len(header):
            cells, extra = dict(zip(header, row)), row[len(header):]
        else:
            cells, extra = dict(zip(header, row + [""] * (len(header) - len(row)))), []
        cells = {columns[column]: value.strip() for column, value in cells.items()}
        audio = cells.get("audio", "")
        name = cells.get("name") or (Path(audio).stem if audio else f"line{number}")
        line = Line(number=number, name=name, kind="blend" if blend else "bvh", outputs=[f"{name}.bvh"],
                    audio_label=audio)
        lines.append(line)
        try:
            _check_name(name)
            if extra and any(cell.strip() for cell in extra):
                raise ArgumentError(f"{len(row)} cells for {len(header)} columns")
            if not audio:
                raise ArgumentError("no audio file")
            line.audio = check.input_file(_path(audio, folder), "audio")
            if blend:
                _blend_line(line, cells, folder, parser, blend)
            else:
                _bvh_line(line, cells, folder, parser, actions, out_dir, generate)
        except GestureError as error:
            line.error = str(error)
        except OSError as error:
            line.error = f"cannot read an input: {error}"
    _check_outputs(lines, out_dir, blend)
    return lines


def _bvh_line(line, cells, folder, parser, actions, out_dir, generate):
    for column, value in cells.items():
        if column in NAME_COLUMNS or value == "":
            continue
        option = generate.option_name(column)
        action = actions[column]
        if column in FILE_COLUMNS or (column in VALUE_OR_FILE_COLUMNS and not _is_number(value)):
            line.files[option] = (check.input_file(_path(value, folder), column), value)
        elif action.nargs == 0:   # a flag: true / false
            if value.lower() not in TRUE + FALSE:
                raise ArgumentError(f"column {column}: give true or false, not {value!r}")
            if value.lower() in TRUE:
                line.options.append(option)
        elif column in PATH_COLUMNS:
            line.options += [option, str(check.input_file(_path(value, folder), column).resolve())]
        elif isinstance(action.nargs, int) or action.nargs in ("+", "*"):   # several values in one cell
            line.options += [option, *value.split()]
        else:
            line.options += [option, value]
    argv = ["--audio", str(line.audio), "--out", str(out_dir / f"{line.name}.bvh"), *line.options]
    for option, (path, _label) in line.files.items():
        argv += [option, str(path)]
    args = parser.parse_args(argv)
    generate.check_options(args)
    line.outputs = [path.name for path in generate.take_paths(Path(f"{line.name}.bvh"), args.takes)]
    files = {generate.option_name(c) for c in FILE_COLUMNS + PATH_COLUMNS} | set(line.files)
    options = {k: v for k, v in sorted(vars(args).items())
               if k not in NOT_COLUMNS and generate.option_name(k) not in files}
    line.inputs = {"kind": "bvh", "options": options,
                   "files": {option: _file_hash(path) for option, (path, _label) in line.files.items()},
                   "checkpoint": _file_hash(_checkpoint(args.generator, args.checkpoint)),
                   "body": None if args.upper_body else _file_hash(_body_model())}


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _blend_line(line, cells, folder, parser, blend):
    options = []
    for column in ("generator", "seed", "takes", "checkpoint"):
        value = cells.get(column, "")
        if value:
            if column == "checkpoint":
                value = str(check.input_file(_path(value, folder), "checkpoint").resolve())
            options += ["--" + column, value]
    # the generate command's own checks of these options (a placeholder for its --out)
    args = parser.parse_args(["--audio", str(line.audio), "--out", f"{line.name}.bvh", *options])
    if cells.get("style_action"):
        options += ["--style-action", cells["style_action"]]
    line.batch = ["--armature", blend["armature"], *options]
    line.scene, line.blender = str(blend["scene"]), blend["blender"]
    line.outputs = [f"{line.name}.blend", f"{line.name}.fbx"]
    kinds = [args.generator] if cells.get("generator") else ["diffusion", "flow"]
    line.inputs = {"kind": "blend", "options": line.batch, "scene": _file_hash(blend["scene"]),
                   "blender": blend["blender"] or "bpy module",
                   "checkpoint": [_file_hash(_checkpoint(kind, args.checkpoint)) for kind in kinds],
                   "body": _file_hash(_body_model())}


def _checkpoint(kind, checkpoint):
    from ..models.generator import DEFAULT_CHECKPOINTS

    return Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINTS[kind]


def _body_model():
    from ..paths import CHECKPOINT_DIR

    return CHECKPOINT_DIR / "body" / "body_model.json"


def _check_outputs(lines, out_dir, blend):
    """Two lines may not write the same file, and no output may be one of the inputs."""
    inputs = [p for line in lines for p in [line.audio] + [path for path, _ in line.files.values()] if p is not None]
    inputs += [Path(line.options[i + 1]) for line in lines for i, o in enumerate(line.options) if o == "--checkpoint"]
    inputs += [blend["scene"]] if blend else []
    for line in lines:
        for name in line.outputs:
            clash = next((p for p in inputs if check.same_file(out_dir / name, p)), None)
            if clash is not None:
                raise ArgumentError(f"manifest line {line.number} would write {out_dir / name}, which is an input "
                                    f"({clash}); choose another --out or name")
    owners = {}
    for line in lines:
        for name in line.outputs:
            owners.setdefault(name, []).append(line)
    clashes = [(name, owners_) for name, owners_ in owners.items() if len(owners_) > 1]
    if clashes:
        name, owners_ = clashes[0]
        raise ArgumentError(f"manifest lines {', '.join(str(line.number) for line in owners_)} all write {name}; "
                            "give each line its own name (the name column)")


# ----------------------------------------------------------------------------- the record

def _load_record(out_dir: Path) -> dict:
    path = out_dir / RECORD
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError:
        return {}
    except (OSError, ValueError):
        print(f"note: {path} is unreadable; every line runs again", file=sys.stderr)
        return {}
    if not isinstance(record, dict) or record.get("version") != RECORD_VERSION:
        return {}
    return record.get("lines", {})


def _save_record(out_dir: Path, lines: dict) -> None:
    write_text(out_dir / RECORD, json.dumps({"version": RECORD_VERSION, "lines": lines}, indent=1, sort_keys=True))


def _output_state(path: Path, digest=None) -> dict:
    stat = path.stat()
    return {"sha256": digest or _file_hash(path), "size": stat.st_size, "mtime_ns": stat.st_mtime_ns}


def _is_current(line: Line, record: dict, out_dir: Path) -> bool:
    entry = record.get(line.name)
    if not entry or entry.get("inputs") != line.key() or sorted(entry.get("outputs", {})) != sorted(line.outputs):
        return False
    for name, state in entry["outputs"].items():
        path = out_dir / name
        if not path.is_file():
            return False
        stat = path.stat()
        if (stat.st_size, stat.st_mtime_ns) != (state.get("size"), state.get("mtime_ns")) and \
                _file_hash(path) != state.get("sha256"):
            return False
    return True


def _remove_stale_temporaries(out_dir: Path, names) -> None:
    """Temporary files core.atomic left beside these outputs when a batch process was killed."""
    for name in names:
        target = Path(name)
        for path in out_dir.glob(f".{glob_escape(target.stem)}.*.tmp{glob_escape(target.suffix)}"):
            if re.fullmatch(rf"\.{re.escape(target.stem)}\.[A-Za-z0-9_]+\.tmp{re.escape(target.suffix)}", path.name):
                path.unlink(missing_ok=True)


def glob_escape(text: str) -> str:
    return re.sub(r"([*?\[])", r"[\1]", text)


def _write_outputs(out_dir: Path, files: dict) -> dict:
    """The line's files replaced together, atomically: {file name: its state for the record}."""
    names = list(files)
    digests = {name: hashlib.sha256(files[name]).hexdigest() for name in names}
    with atomic_set([out_dir / name for name in names]) as temporaries:
        for temporary, name in zip(temporaries, names):
            temporary.write_bytes(files[name])
    return {name: _output_state(out_dir / name, digests[name]) for name in names}


# ----------------------------------------------------------------------------- progress

class Progress:
    """One line on stderr: a bar, lines done and failed, and the time left at the rate so far
    (a line per finished batch line when stderr is not a terminal). Lines that failed before
    running (bad options) count as finished but not in the rate."""

    def __init__(self, lines: list, quiet: bool):
        self.skipped = sum(line.status == "skipped" for line in lines)
        self.failed = self.early = sum(line.status == "failed" for line in lines)
        self.total = len(lines) - self.skipped
        self.done = 0
        self.quiet = quiet
        self.workers = {}   # worker -> lines run, generators loaded, memory (for the report)
        self.start = time.perf_counter()
        self.terminal = sys.stderr.isatty()

    def text(self) -> str:
        finished = self.done + self.failed
        width = 24
        filled = int(round(width * finished / self.total)) if self.total else width
        if finished > self.early and finished < self.total:
            left = (time.perf_counter() - self.start) / (finished - self.early) * (self.total - finished)
            eta = f"ETA {int(left // 60)}:{int(left % 60):02d}"
        else:
            eta = "ETA --:--" if finished < self.total else f"in {time.perf_counter() - self.start:.1f} s"
        skipped = f", {self.skipped} skipped" if self.skipped else ""
        return (f"[{'#' * filled}{'.' * (width - filled)}] {finished}/{self.total} lines: {self.done} done, "
                f"{self.failed} failed{skipped}, {eta}")

    def show(self, message: str = "") -> None:
        if self.quiet:
            return
        if self.terminal:
            if message:
                print(f"\r\033[K{message}", file=sys.stderr)
            print(f"\r\033[K{self.text()}", end="", file=sys.stderr, flush=True)
        else:
            if message:
                print(message, file=sys.stderr)
            print(self.text(), file=sys.stderr, flush=True)

    def close(self) -> None:
        if not self.quiet and self.terminal:
            print(file=sys.stderr)


# ----------------------------------------------------------------------------- the cluster

def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _start(args, lines_to_run: int):
    """(client, local cluster or None)."""
    import logging

    from distributed import Client, LocalCluster

    if args.scheduler:
        try:
            client = Client(args.scheduler, timeout="30s")
        except (OSError, TimeoutError) as error:
            raise ArgumentError(f"cannot reach the Dask scheduler at {args.scheduler}: {error}. Start one with "
                                "`dask scheduler` (docs/BATCH.md) or leave --scheduler out for a local cluster") from error
        try:
            client.wait_for_workers(1, timeout=args.wait)
        except TimeoutError:
            client.close()
            raise ArgumentError(f"no worker joined the scheduler at {args.scheduler} in {args.wait:g} s; "
                                "start one with `dask worker ADDRESS` (docs/BATCH.md)") from None
        return client, None
    workers = max(1, min(args.workers or _cores(), lines_to_run))
    # one thread per worker process: torch uses one thread per line (core.threads), processes scale
    # the scheduler's HTTP server on a free local port (its default, 8787, may be another cluster's)
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
    return Client(cluster), cluster


def _run_on_cluster(client, lines, out_dir, record, progress):
    """Submit the lines a few per worker thread at a time (their speech travels with them) and
    write each result as it comes; a line whose workers kept dying fails with KilledWorker."""
    import pickle

    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    from . import batch_remote

    package = __package__.rpartition(".")[0]
    queue = list(lines)
    running = {}
    completed = as_completed()
    saved = time.monotonic()
    # each worker announces the lines it starts: a line started twice lost its first worker
    topic = f"gesture-batch-{os.urandom(6).hex()}"
    by_name = {line.name: line for line in lines}
    notes = []

    def started(event):
        line = by_name.get(event[1].get("line"))
        if line is not None:
            line.attempts.append(event[1].get("worker"))
            if len(line.attempts) > 1:
                notes.append(f"line {line.number} ({line.name}) runs again on {line.attempts[-1]}: "
                             f"{line.attempts[-2]} was lost while running it")

    client.subscribe_topic(topic, started)

    def submit():
        window = max(4, 2 * sum(client.nthreads().values()))
        while queue and len(running) < window:
            line = queue.pop(0)
            task = dict(_task(line), topic=topic)
            future = client.submit(pickle.loads, batch_remote.call(package, str(REPO), task), pure=False,
                                   key=f"gesture-line-{line.number}-{os.urandom(4).hex()}")
            running[future.key] = line
            completed.add(future)

    def finished(line, result):
        nonlocal saved
        line.worker, line.seconds = result.get("worker"), float(result.get("seconds") or 0.0)
        if result["status"] == "done":
            try:
                old = record.get(line.name, {}).get("outputs", {})
                record[line.name] = {"inputs": line.key(), "outputs": _write_outputs(out_dir, result["files"])}
                for name in set(old) - set(record[line.name]["outputs"]):   # takes the line no longer has
                    (out_dir / name).unlink(missing_ok=True)
                line.status = "done"
                progress.done += 1
            except OSError as error:
                result.update(status="failed", error=f"cannot write the output: {error}")
        if result["status"] != "done":
            line.status, line.error = "failed", result.get("error") or "failed"
            progress.failed += 1
        workers = progress.workers.setdefault(line.worker or "?", {"lines": 0})
        workers["lines"] += 1
        if "loads" in result:
            workers["checkpoint_loads"] = result["loads"]
            workers.update(result.get("memory") or {})
        if time.monotonic() - saved > 1.0:   # the record every second: an interrupted run keeps its lines
            _save_record(out_dir, record)
            saved = time.monotonic()
        while notes:
            progress.show(notes.pop(0))
        progress.show(f"line {line.number} ({line.name}) failed: {line.error}" if line.status == "failed" else "")

    submit()
    for future in completed:
        line = running.pop(future.key)
        try:
            result = future.result()
        except KilledWorker as error:
            result = {"status": "failed", "error": f"the workers running it died ({error}); "
                                                   "too little memory for this speech on a worker?"}
        except ModuleNotFoundError as error:
            result = {"status": "failed", "error": f"the worker cannot import the project ({error}): start it "
                                                   "in a checkout at the client's path or with PYTHONPATH set to one"}
        except Exception as error:   # the worker's own failure, carried back by Dask
            result = {"status": "failed", "error": f"{type(error).__name__}: {error}"}
        future.release()
        finished(line, result)
        submit()
    client.unsubscribe_topic(topic)
    for line in lines:   # workers that started lines they did not finish (the lost ones) are named too
        for worker in line.attempts:
            entry = progress.workers.setdefault(worker, {"lines": 0})
            entry["started"] = entry.get("started", 0) + 1


def _task(line: Line) -> dict:
    """What a worker needs for the line; the speech and the other input files travel as bytes,
    and the record's hashes are those of the bytes sent."""
    audio = line.audio.read_bytes()
    line.inputs["audio"] = hashlib.sha256(audio).hexdigest()
    task = {"name": line.name, "kind": line.kind, "audio": audio, "audio_name": line.audio.name,
            "audio_label": line.audio_label, "options": line.options, "files": []}
    for option, (path, label) in line.files.items():
        data = path.read_bytes()
        line.inputs["files"][option] = hashlib.sha256(data).hexdigest()
        task["files"].append({"option": option, "name": path.name, "data": data, "label": label})
    if line.kind == "blend":
        task.update(blend=line.scene, batch=line.batch, blender=line.blender)
    return task


# ----------------------------------------------------------------------------- the command

def run(args) -> int:
    start = time.perf_counter()
    blend = None
    if args.blend is None:
        for option, value in (("--armature", args.armature), ("--blender", args.blender)):
            if value is not None:
                raise ArgumentError(f"{option} needs --blend SCENE.blend")
    else:
        if not args.armature:
            raise ArgumentError("--blend needs --armature NAME (the armature to animate)")
        scene = check.input_file(args.blend, "--blend", suffixes=(".blend",)).resolve()
        # the executable is the workers' (a bare name is looked up on their PATH), so not checked here
        blender = args.blender
        if blender and os.sep in blender:
            blender = os.path.abspath(os.path.expanduser(blender))
        blend = {"scene": scene, "armature": args.armature, "blender": blender}
    out_dir = check.output_folder(args.out, "--out").resolve()
    report = None
    if args.report:
        report = check.output_file(args.report, "--report", inputs=[args.manifest], create_folder=True)
    lines = read_manifest(args.manifest, out_dir, blend)
    record = _load_record(out_dir)
    _remove_stale_temporaries(out_dir, [RECORD] + [name for line in lines for name in line.outputs])

    pending = []
    for line in lines:
        if line.error is not None:
            line.status = "failed"
            continue
        try:
            line.inputs["audio"] = _file_hash(line.audio)
        except OSError as error:
            line.status, line.error = "failed", f"cannot read {line.audio_label}: {error.strerror or error}"
            continue
        if not args.force and _is_current(line, record, out_dir):
            line.status = "skipped"
        else:
            pending.append(line)
    progress = Progress(lines, args.quiet)
    for line in lines:
        if line.status == "failed":
            progress.show(f"line {line.number} ({line.name}) failed: {line.error}")
    try:
        if pending:
            client, cluster = _start(args, len(pending))
            try:
                if not args.quiet:
                    where = args.scheduler or f"a local cluster of {len(client.nthreads())} worker processes"
                    progress.show(f"{len(pending)} line(s) to run on {where}")
                _run_on_cluster(client, pending, out_dir, record, progress)
            finally:
                client.close()
                if cluster is not None:
                    cluster.close()
    finally:
        progress.close()
        _save_record(out_dir, record)
    counts = {status: sum(line.status == status for line in lines) for status in ("done", "skipped", "failed")}
    if report is not None:
        rows = [{"name": line.name, "status": line.status, "worker": line.worker, "seconds": round(line.seconds, 3),
                 "error": line.error, "attempts": line.attempts} for line in lines]
        write_text(report, json.dumps({"lines": rows, "workers": progress.workers}, indent=1) + "\n")
    print(f"{len(lines)} line(s): {counts['done']} done, {counts['skipped']} skipped, {counts['failed']} failed "
          f"in {time.perf_counter() - start:.1f} s -> {out_dir}" + (f" (report: {report})" if report else ""))
    return FAILED_STATUS if counts["failed"] else 0
