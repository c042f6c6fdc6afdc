"""Throughput of `python -m core batch` and its acceptance run: `.venv/bin/python scripts/benchmark_batch.py`.

1. Cuts clips of --seconds of unseen speech from ../shared/data/voices (one speaker per line
   while there are enough, then the same speakers half a second later; seeds 11, 12, ...) into a
   temporary folder (or --keep DIR), with manifests.
2. Throughput on --throughput-lines lines: the batch on a local cluster of 1 and of 2 worker
   processes, each run into a fresh folder (best of --repeats), against one `python -m core
   generate` process per line one after another (how a batch ran before; on the first --lines
   lines); memory per worker from the report (peak RSS).
3. Acceptance: a scheduler and 2 workers started as a user would (`.venv/bin/dask scheduler`,
   `.venv/bin/dask worker`, outside the checkout), the batch against them, and one worker killed
   (SIGKILL to its nanny and process) once the first output exists. Then every line must be done
   with a valid BVH, sampled outputs byte-identical to `core generate`, the report must name at
   least 2 workers, the folder must hold nothing but the outputs and the record, and the same
   command again must skip every line (timed).

Rewrites docs/reports/BATCH.md with this run (a command, not a test: timings depend on the
machine and on what else runs on it, so the load average is printed beside them).
"""
import argparse
import csv
import json
import os
import platform
import shlex
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
VOICES = REPO.parent / "shared" / "data" / "voices"
DASK = Path(sys.executable).parent / "dask"


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "load average: %.2f, %.2f, %.2f" % os.getloadavg()


def machine() -> str:
    model = "unknown CPU"
    try:
        model = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2 ** 30
    import dask
    import torch

    return (f"{model}, {os.cpu_count()} cores, {memory:.0f} GiB, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}, torch {torch.__version__}, dask {dask.__version__}")


def make_lines(folder: Path, count: int, seconds: float, manifest="lines.csv") -> list:
    import soundfile as sf

    sources = [p for p in sorted(VOICES.glob("*.wav")) if sf.info(str(p)).duration >= seconds]
    if not sources:
        sys.exit(f"error: no speech of at least {seconds:g} s in {VOICES}")
    lines = []
    for k in range(count):
        source = sources[k % len(sources)]
        audio, rate = sf.read(str(source), dtype="float32")
        offset = int(rate * (k // len(sources)) * 0.5)   # a second round starts half a second later
        path = folder / f"{source.stem}_{k}.wav"
        sf.write(str(path), audio[offset:offset + int(seconds * rate)], rate)
        lines.append({"audio": path, "name": path.stem, "seed": 11 + k})
    with open(folder / manifest, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["audio", "name", "seed"])
        for line in lines:
            writer.writerow([line["audio"].name, line["name"], line["seed"]])
    return lines


def batch(manifest: Path, out: Path, *where) -> tuple:
    """(wall seconds, report, completed process) of one batch run."""
    report = out.with_suffix(".report.json")
    command = [sys.executable, "-m", "core", "batch", str(manifest), "--out", str(out),
               "--report", str(report), "--quiet", *where]
    start = time.perf_counter()
    completed = subprocess.run(command, cwd=REPO, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if completed.returncode != 0:
        sys.exit(f"error: {shlex.join(command)} exited {completed.returncode}: {completed.stderr[-2000:]}")
    return seconds, json.loads(report.read_text()), completed


def generate(line, out: Path) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "core", "generate", "--audio", str(line["audio"]), "--out", str(out),
                    "--seed", str(line["seed"]), "--quiet"], cwd=REPO, check=True, capture_output=True)
    return time.perf_counter() - start


def throughput(folder: Path, manifest: Path, lines: list, repeats: int) -> list:
    """lines: those the one-process-per-line baseline runs."""
    rows = []
    for workers in (1, 2):
        runs = []
        for k in range(repeats):
            out = folder / f"local{workers}_{k}"
            print(f"batch, local cluster of {workers} worker(s), run {k + 1}: {uptime()}", flush=True)
            seconds, report, _ = batch(manifest, out, "--workers", str(workers))
            runs.append((seconds, report, uptime()))
        best = min(runs, key=lambda run: run[0])
        memory = [w.get("peak_rss_mib") for w in best[1]["workers"].values() if w.get("peak_rss_mib")]
        times = sorted(line["seconds"] for line in best[1]["lines"])
        rows.append({"what": f"`core batch --workers {workers}` (local cluster)", "seconds": best[0],
                     "line": times[len(times) // 2],
                     "lines": len(best[1]["lines"]),
                     "all": [run[0] for run in runs], "memory": memory, "load": best[2]})
    runs = []
    for k in range(repeats):
        print(f"one `core generate` process per line, run {k + 1}: {uptime()}", flush=True)
        seconds = sum(generate(line, folder / f"one_{k}_{line['name']}.bvh") for line in lines)
        runs.append((seconds, uptime()))
    best = min(runs, key=lambda run: run[0])
    rows.append({"what": "one `core generate` process per line, one after another", "seconds": best[0],
                 "line": best[0] / len(lines),
                 "lines": len(lines),
                 "all": [run[0] for run in runs], "memory": [], "load": best[1]})
    return rows


def _executed(dask_worker) -> int:
    return dask_worker.state.executed_count


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def acceptance(folder: Path, lines: list) -> dict:
    from distributed import Client

    from core.motion.bvh import read_bvh
    from core.speech.audio import n_frames

    cluster = folder / "cluster"
    cluster.mkdir()
    address = f"tcp://127.0.0.1:{free_port()}"
    processes = []

    def start(command, name):
        log = open(cluster / f"{name}.log", "w")
        processes.append(subprocess.Popen(command, cwd=cluster, stdout=log, stderr=subprocess.STDOUT,
                                          start_new_session=True))
        return processes[-1]

    commands = [[str(DASK), "scheduler", "--host", "127.0.0.1", "--port", address.rsplit(":", 1)[1],
                 "--no-dashboard", "--dashboard-address", "127.0.0.1:0"]]
    commands += [[str(DASK), "worker", address, "--nthreads", "1", "--no-dashboard", "--name", f"worker{k}"]
                 for k in range(2)]
    result = {"commands": [shlex.join(c).replace(str(REPO) + "/", "") for c in commands]}
    try:
        start(commands[0], "scheduler")
        workers = [start(c, f"worker{k}") for k, c in enumerate(commands[1:])]
        deadline = time.monotonic() + 120
        while True:
            try:
                with Client(address, timeout="10s") as client:
                    client.wait_for_workers(2, timeout=120)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        out = folder / "acceptance"
        report = folder / "acceptance.json"
        command = [sys.executable, "-m", "core", "batch", str(folder / "lines.csv"), "--out", str(out),
                   "--scheduler", address, "--report", str(report)]
        result["batch"] = shlex.join(["python"] + command[1:]).replace(str(folder) + "/", "")
        result["load_before"] = uptime()
        start_time = time.perf_counter()
        running = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        with Client(address, timeout="10s") as observer:
            while running.poll() is None and "killed" not in result:
                if out.is_dir() and any(out.glob("*.bvh")):
                    # worker0, as a user would pick one: the lines it runs must be done elsewhere
                    executed = observer.run(_executed)
                    info = observer.scheduler_info()["workers"]
                    victim = next(a for a, w in info.items() if str(w["name"]) == "worker0")
                    number = 0
                    result["killed"] = {"worker": victim, "lines_it_held": len(observer.processing().get(victim, ())),
                                        "lines_it_finished": executed.get(victim, 0),
                                        "outputs_before": len(list(out.glob("*.bvh"))),
                                        "after_s": time.perf_counter() - start_time}
                    os.killpg(workers[number].pid, signal.SIGKILL)
                    workers[number].wait()
                time.sleep(0.02)
        stdout, stderr = running.communicate()
        result["seconds"] = time.perf_counter() - start_time
        result["exit"] = running.returncode
        result["summary"] = (stdout.strip().splitlines()[-1] if stdout.strip() else "").replace(str(folder) + "/", "")
        rows = json.loads(report.read_text())["lines"]
        result["statuses"] = sorted({row["status"] for row in rows})
        result["workers"] = sorted({w for row in rows for w in [row["worker"], *row.get("attempts", [])] if w})
        result["retried"] = [row["name"] for row in rows if len(row.get("attempts", [])) > 1]
        result["memory"] = [w.get("peak_rss_mib") for w in json.loads(report.read_text())["workers"].values()]
        valid = 0
        for line in lines:
            motion = read_bvh(out / f"{line['name']}.bvh")
            import soundfile as sf

            expected = n_frames(sf.info(str(line["audio"])).frames, 20.0)
            valid += int(motion.num_frames == expected)
        result["valid_bvh"] = valid
        same = []
        for line in (lines[0], lines[len(lines) // 2], lines[-1]):
            reference = folder / f"reference_{line['name']}.bvh"
            generate(line, reference)
            same.append((line["name"], reference.read_bytes() == (out / f"{line['name']}.bvh").read_bytes()))
        result["identical"] = same
        result["left"] = sorted(p.name for p in out.iterdir()
                                if not (p.suffix == ".bvh" and not p.name.startswith(".")) and p.name != ".gesture-batch.json")
        start_time = time.perf_counter()
        again = subprocess.run(command, cwd=REPO, capture_output=True, text=True)
        result["rerun_seconds"] = time.perf_counter() - start_time
        result["rerun_statuses"] = sorted({row["status"] for row in json.loads(report.read_text())["lines"]})
        result["rerun_exit"] = again.returncode
        result["load_after"] = uptime()
    finally:
        for process in reversed(processes):
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGTERM)
        for process in processes:
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait()
    return result


def markdown(args, rows, accepted, lines) -> str:
    n = len(lines)
    text = [
        "# Batch generation on Dask (`python -m core batch`)", "",
        f"Written by `.venv/bin/python scripts/benchmark_batch.py{' ' + ' '.join(sys.argv[1:]) if sys.argv[1:] else ''}` "
        f"on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.", "",
        f"Machine: {machine()}. Other jobs share these cores, so each row gives the load average "
        "(`uptime`: 1, 5 and 15 minutes) at the end of its best run; compare rows with that in mind.", "",
        f"Input: lines of unseen speech, {args.seconds:g} s each, cut from `../shared/data/voices` (17 speakers; "
        "past 17 lines the same speakers half a second later), seeds 11, 12, ..., the default diffusion "
        "generator, whole body, 20 fps.", "",
        "## Throughput", "",
        f"Wall time of the whole command (cluster start, model loads, every line), best of {args.repeats}:", "",
        "| how | lines | wall time (s) | lines per minute | speech seconds per second | all runs (s) "
        "| median line (s) | peak memory per worker (MiB) | load at the end |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        memory = ", ".join(f"{m:.0f}" for m in row["memory"]) or "(a process per line)"
        text.append(f"| {row['what']} | {row['lines']} | {row['seconds']:.1f} | {60 * row['lines'] / row['seconds']:.1f} | "
                    f"{row['lines'] * args.seconds / row['seconds']:.1f} | {', '.join(f'{s:.1f}' for s in row['all'])} | "
                    f"{row['line']:.2f} | {memory} | {row['load'].split('load average:')[-1].strip()} |")
    one, two = rows[0]["seconds"], rows[1]["seconds"]
    text += ["", "Median line: a line's time on its worker (its first line includes torch's import and the model "
             "load); for the one-process-per-line row, the wall time per line.", "",
             f"Two workers against one: {one / two:.2f}x the throughput on this machine (2 cores, shared). "
             "Each worker is a process with one thread (one torch thread per line, as `core generate` uses); a "
             "worker loads each checkpoint once and keeps it, so after its first line a line costs only its "
             "generation, where one `core generate` process per line pays Python, torch and the model load "
             "every time.", ""]
    a = accepted
    killed = a.get("killed", {})
    text += [
        "## Acceptance run", "",
        f"{n} lines; a scheduler and two workers started from the shell, outside the checkout:", "", "```bash",
        *a["commands"], a["batch"], "```", "",
        f"Load before: `{a['load_before']}`; after: `{a['load_after']}`.", "",
        f"- A worker was killed (SIGKILL to its nanny and process) {killed.get('after_s', float('nan')):.1f} s "
        f"after the start, once the first output existed ({killed.get('outputs_before', '?')} then): worker0, "
        f"which had finished {killed.get('lines_it_finished', '?')} line(s) and held "
        f"{killed.get('lines_it_held', '?')} on the scheduler. Lines it had started and ran again on the other "
        f"worker (the report's `attempts`): {', '.join(a['retried']) or 'none'}.",
        f"- Exit status {a['exit']}; `{a['summary']}`; statuses: {', '.join(a['statuses'])} "
        f"({a['seconds']:.1f} s in all).",
        f"- Valid BVHs (read back, {int(round(args.seconds * 20))} frames at 20 fps each): {a['valid_bvh']} of {n}.",
        "- Byte-identical to `python -m core generate --audio ... --seed ...`: "
        + ", ".join(f"{name} {'yes' if same else 'NO'}" for name, same in a["identical"]) + ".",
        f"- Workers named in the report (`worker` and `attempts`): {len(a['workers'])} ({', '.join(a['workers'])}); "
        "peak memory per worker that finished lines "
        + ", ".join(f"{m:.0f} MiB" for m in a["memory"] if m) + ".",
        f"- Left in the output folder besides the BVHs and `.gesture-batch.json`: {', '.join(a['left']) or 'nothing'}.",
        f"- The same command again: exit status {a['rerun_exit']}, statuses {', '.join(a['rerun_statuses'])}, "
        f"{a['rerun_seconds']:.1f} s (the target: all skipped in under 30 s).", ""]
    return "\n".join(text)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lines", type=int, default=8, help="lines of the acceptance run and the baseline")
    parser.add_argument("--throughput-lines", type=int, default=32)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--keep", default=None, help="work in this folder and keep it (default: a temporary one)")
    parser.add_argument("--out", default=str(REPO / "docs" / "reports" / "BATCH.md"))
    args = parser.parse_args()
    if not VOICES.is_dir():
        sys.exit(f"error: needs the unseen voices at {VOICES}")
    with tempfile.TemporaryDirectory(prefix="gesture-batch-bench-") as temporary:
        folder = Path(args.keep or temporary)
        folder.mkdir(parents=True, exist_ok=True)
        many = folder / "many"
        many.mkdir(exist_ok=True)
        make_lines(many, args.throughput_lines, args.seconds)
        lines = make_lines(folder, args.lines, args.seconds)
        rows = throughput(folder, many / "lines.csv", lines, args.repeats)
        accepted = acceptance(folder, lines)
    from core.atomic import write_text

    text = markdown(args, rows, accepted, lines)
    write_text(args.out, text)
    print(text)


if __name__ == "__main__":
    main()
