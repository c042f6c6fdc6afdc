"""What the platform zips cost: zip size per platform, install time and the first Generate after
installing (torch from the bundled wheels, in process) in a stock-Blender stand-in (bpy + numpy only),
without and with the model preloaded in the background as enabling the add-on does where Blender has a UI.

    .venv/bin/python scripts/benchmark_platform_zip.py [--threads 1]

Rewrites docs/reports/BENCHMARK_PLATFORM_ZIP.md with this run (a command, not a test: timings
depend on the machine; earlier runs are in git history). Generate: the bundled diffusion model on
assets/speech_sample.wav (14.6 s) onto a Rigify meta-rig; it includes importing torch, loading the
model, sampling and writing the keys.
"""
import argparse
import os
import platform
import shutil
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import build_extension  # noqa: E402
from bpy_only_env import bpy_only_python, run_session_phase  # noqa: E402

REPO = build_extension.REPO
SPEECH = REPO / "assets" / "speech_sample.wav"
BLENDERS = ("5.0.1", "4.5.18", "4.2.23")


def folder_size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file() and not f.is_symlink())


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as handle:
            return next(line.split(":", 1)[1].strip() for line in handle if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or "unknown CPU"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=1, help="torch threads in Blender (OMP_NUM_THREADS)")
    parser.add_argument("--output", type=Path, default=REPO / "docs" / "reports" / "BENCHMARK_PLATFORM_ZIP.md")
    args = parser.parse_args(argv)
    env = dict(os.environ, OMP_NUM_THREADS=str(args.threads))
    with tempfile.TemporaryDirectory(prefix="gesture-platform-") as tmp:
        tmp = Path(tmp)
        for name in build_extension.PLATFORMS:  # download outside the timing
            build_extension.download_wheels(name)
        start = time.perf_counter()
        zips = build_extension.build(list(build_extension.PLATFORMS), tmp / "dist", lean=False)
        build_seconds = time.perf_counter() - start
        lean = next((tmp / "dist").glob("gesture_addon-*[0-9].zip"))
        rows = [f"| zip, {p} | {z.stat().st_size / 1e6:.1f} MB |" for p, z in zip(build_extension.PLATFORMS, zips)]
        rows.append(f"| zip without wheels (`--lean`) | {lean.stat().st_size / 1e6:.1f} MB |")
        rows.append(f"| building the three zips (wheels already in .cache/) | {build_seconds:.1f} s |")
        for version in BLENDERS:
            python = bpy_only_python(version)
            user = tmp / f"user-{version}"
            user.mkdir()
            installed = run_session_phase(python, user, "install", zips[0], env=env)
            site_packages = Path(installed["site_packages"])
            extensions = site_packages.parents[3]   # <extensions>/.local/lib/pythonX.Y/site-packages
            wheels_on_disk, installed_on_disk = folder_size(site_packages), folder_size(extensions)
            generated = run_session_phase(python, user, "generate", SPEECH, env=env)
            strip = " (strip stand-in: this module build has no Audaspace)" if generated["stand_in_strip"] else ""
            rows.append(f"| Blender {generated['blender']}: install + enable the linux-x64 zip "
                        f"(unpacks the wheels) | {installed['install_seconds']:.1f} s |")
            rows.append(f"| Blender {generated['blender']}: wheels on disk after install (unpacked into the "
                        f"extensions' site-packages) | {wheels_on_disk / 1e6:.0f} MB |")
            rows.append(f"| Blender {generated['blender']}: everything on disk after install (the unpacked wheels "
                        f"and the extension's folder, which keeps the zip's wheels) | {installed_on_disk / 1e9:.2f} GB |")
            rows.append(f"| Blender {generated['blender']}: everything on disk after the first Generate (Python's "
                        f"bytecode caches added) | {folder_size(extensions) / 1e9:.2f} GB |")
            rows.append(f"| Blender {generated['blender']}: first Generate in a new session, diffusion, "
                        f"14.6 s of speech{strip} | {generated['generate_seconds']:.1f} s |")
            preloaded = run_session_phase(python, user, "generate-preloaded", SPEECH, env=env)
            rows.append(f"| Blender {generated['blender']}: with a UI, the model's preloading after enabling "
                        f"(in the background) | {preloaded['preload_seconds']:.1f} s |")
            rows.append(f"| Blender {generated['blender']}: with a UI, the first Generate once it is preloaded, "
                        f"diffusion, 14.6 s of speech{strip} | {preloaded['generate_seconds']:.1f} s |")
            preloading = run_session_phase(python, user, "generate-preloading", SPEECH, env=env)
            rows.append(f"| Blender {generated['blender']}: with a UI, the first Generate clicked as the add-on is "
                        f"enabled (it waits for the preloading), diffusion, 14.6 s of speech{strip} | "
                        f"{preloading['generate_seconds']:.1f} s |")
            run_session_phase(python, user, "uninstall", env=env)
            shutil.rmtree(user)
    load = os.getloadavg()[0]
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    report = ("# Platform zips: size, install and first Generate\n\n"
              f"Written by `.venv/bin/python scripts/benchmark_platform_zip.py --threads {args.threads}`, which "
              "rewrites this file with its latest run (earlier runs: git history). "
              f"Last run: {stamp} on {platform.machine()} {platform.system()} ({cpu_model()}), {os.cpu_count()} CPU "
              f"threads, torch 2.13.0+cpu from the bundled wheels ({args.threads} thread), CPU only, load average "
              f"{load:.1f} (other jobs share the CPU).\n\n"
              "bpy-only environments (bpy + numpy, no torch: scripts/bpy_only_env.py), one run each; sizes in "
              "bytes of the files (10^6 per MB).\n\n"
              "| what | cost |\n|---|---|\n" + "\n".join(rows) + "\n")
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(report)
    print(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
