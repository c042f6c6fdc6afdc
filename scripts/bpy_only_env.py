"""A stock Blender's Python for tests and benchmarks: a venv with only bpy==VERSION and numpy (plus
bpy's own small dependencies), no torch, scipy or soundfile. Created once under .cache/bpy-only/
from this interpreter's base Python, then reused. Blender itself (~1 GB installed) is linked from
the project environment that has the same bpy (.venv, .venv-blender45, .venv-blender42) rather
than installed a second time, which keeps the test suite's disk use down; without one it is
installed (~400 MB download).

    .venv/bin/python scripts/bpy_only_env.py 5.0.1     # prints the environment's python
"""
import json
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from build_extension import EXIT_UNREACHABLE, REPO, BuildError, RegistryUnreachable, check_pip  # noqa: E402

# The numpy each Blender release ships: 1.26.4 in 5.0, most likely 1.24.3 in 4.2 LTS (README,
# install section) and 1.26.4 in 4.5 LTS (its bpy wheel asks for >=1.26,<2, as 5.0.1's does). The
# bpy wheels do not pin it (4.2.23 asks for any numpy), so the environments pin it: the platform
# zip is tested on the older numpy too.
NUMPY = {"4.2": "numpy==1.24.3", "4.5": "numpy==1.26.4", "5.0": "numpy==1.26.4"}


def link_installed_bpy(version: str, site_packages: Path) -> bool:
    """Symlink bpy==VERSION's package from a project environment into SITE_PACKAGES; whether one
    had it. pip then counts bpy as installed and adds only numpy and bpy's small dependencies."""
    for source in (REPO / ".venv", REPO / ".venv-blender45", REPO / ".venv-blender42"):
        found = list(source.glob(f"lib/python3.*/site-packages/bpy-{version}.dist-info"))
        if found and (found[0].parent / "bpy").is_dir():
            for name in ("bpy", found[0].name):
                link = site_packages / name
                if not link.exists():
                    link.symlink_to(found[0].parent / name, target_is_directory=True)
            return True
    return False


def bpy_only_python(version: str) -> Path:
    env = REPO / ".cache" / "bpy-only" / version
    python, stamp = env / "bin" / "python", env / ".ready"
    want = f"bpy=={version} {NUMPY[version.rpartition('.')[0]]}"
    if stamp.is_file() and stamp.read_text() == want and python.exists():
        return python
    print(f"== installing {want} into {env}", file=sys.stderr, flush=True)
    if not python.exists():
        subprocess.run([sys._base_executable, "-m", "venv", str(env)], check=True)
    link_installed_bpy(version, next(env.glob("lib/python3.*/site-packages")))
    result = subprocess.run([str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check", *want.split()],
                            capture_output=True, text=True)
    check_pip(result, f"installing {want}")
    stamp.write_text(want)
    return python


def run_session_phase(python: Path, user_dir: Path, *args, env=None) -> dict:
    """Run one phase of scripts/platform_session.py with its own Blender user folder; its report."""
    env = {k: v for k, v in (env or os.environ).items() if not k.startswith("PYTHON")}
    env["BLENDER_USER_RESOURCES"] = str(user_dir)
    result = subprocess.run([str(python), str(REPO / "scripts" / "platform_session.py"), *map(str, args)],
                            capture_output=True, text=True, env=env, timeout=900, cwd=user_dir)
    lines = [line for line in result.stdout.splitlines() if line.startswith("REPORT ")]
    if result.returncode != 0 or not lines:
        raise BuildError(f"platform_session.py {args[0]} failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}")
    return json.loads(lines[-1][len("REPORT "):])


if __name__ == "__main__":
    try:
        print(bpy_only_python(sys.argv[1]))
    except RegistryUnreachable as error:
        print(f"error: the package index cannot be reached: {error}", file=sys.stderr)
        sys.exit(EXIT_UNREACHABLE)
