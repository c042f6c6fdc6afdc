"""Build the extension zips with Blender's own tooling (blender_ext.py from the bpy wheel).

Platform zips (default): the add-on plus torch, scipy, soundfile, safetensors and their runtime
dependencies as unmodified wheels from the package index, one zip per platform (`build
--split-platforms`), so a stock Blender generates with no setup. The wheels are downloaded once
into .cache/extension-wheels/ and reused; the manifest that lists them is generated in
.cache/extension-build/ (never committed). Each platform's wheels must be a complete, minimal set
by their own metadata (check_closure) and be the wheels README.md's licence table lists, with
their versions (check_readme_wheels), or the build fails.
`--lean`: the add-on alone (torch through the Worker Python preference, e.g. a CUDA build).

Run through scripts/build_extension.sh (the interpreter of .venv has the bpy wheel and `packaging`).
"""
import argparse
import hashlib
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import zipfile
from email.parser import HeaderParser
from pathlib import Path

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name, parse_wheel_filename
from packaging.version import InvalidVersion, Version

REPO = Path(__file__).resolve().parent.parent
REQUIREMENTS = REPO / "requirements" / "extension-wheels.txt"
README = REPO / "README.md"
# README.md lists every bundled wheel as `name==version` between these two lines (its licence table)
README_WHEELS_BEGIN, README_WHEELS_END = "<!-- bundled-wheels:begin -->", "<!-- bundled-wheels:end -->"
WHEEL_CACHE = REPO / ".cache" / "extension-wheels"
STAGING = REPO / ".cache" / "extension-build"
PYTHON_VERSION = "3.11"  # the Python of Blender 4.2 to 5.0
# What the add-on imports (core and gesture_addon), and what Blender itself provides (not bundled).
ADDON_IMPORTS = {"torch", "scipy", "soundfile", "safetensors", "silero-vad", "praat-parselmouth"}
PROVIDED_BY_BLENDER = {"numpy"}

# Blender platform -> pip --platform tags, best first (pip 23 does not widen manylinux/macOS tags
# itself) and the environment markers of the wheels' metadata are evaluated in.
PLATFORMS = {
    "linux-x64": (["manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64"],
                  {"sys_platform": "linux", "platform_system": "Linux", "os_name": "posix",
                   "platform_machine": "x86_64"}),
    "windows-x64": (["win_amd64"],
                    {"sys_platform": "win32", "platform_system": "Windows", "os_name": "nt",
                     "platform_machine": "AMD64"}),
    # torch 2.13.0 publishes macOS arm64 wheels for macOS 14 and newer only
    "macos-arm64": (["macosx_14_0_arm64", "macosx_12_0_arm64", "macosx_11_0_arm64"],
                    {"sys_platform": "darwin", "platform_system": "Darwin", "os_name": "posix",
                     "platform_machine": "arm64"}),
}
# pip's messages when the package index cannot be reached (exit code 75 tells callers to skip)
NETWORK_ERRORS = ("Failed to establish a new connection", "Temporary failure in name resolution", "NewConnectionError",
                  "Network is unreachable", "ReadTimeoutError", "ConnectTimeoutError", "Could not fetch URL")
EXIT_UNREACHABLE = 75


class BuildError(RuntimeError):
    pass


class RegistryUnreachable(BuildError):
    pass


def check_pip(result: subprocess.CompletedProcess, what: str):
    """RegistryUnreachable (with pip's first network message, one line) when pip failed because
    the package index cannot be reached, BuildError with pip's output for any other failure."""
    if result.returncode == 0:
        return
    output = result.stdout + result.stderr
    network = [line[line.index(s):].strip() for line in output.splitlines() for s in NETWORK_ERRORS if s in line]
    if network:
        raise RegistryUnreachable(f"{what}: {network[0][:200]}")
    raise BuildError(f"{what} failed:\n{output[-3000:]}")


def blender_ext_cli() -> Path:
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise BuildError("the bpy module is not installed in this interpreter (use .venv/bin/python)")
    found = sorted(Path(list(spec.submodule_search_locations)[0]).glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise BuildError("blender_ext.py not found in the bpy module")
    return found[0]


def blender_ext(*args):
    result = subprocess.run([sys.executable, str(blender_ext_cli()), *map(str, args)],
                            capture_output=True, text=True, cwd=REPO)
    if result.returncode != 0:
        raise BuildError(f"blender_ext.py {args[0]} failed:\n{result.stdout}{result.stderr}")
    return result.stdout


def requirement_lines() -> list[str]:
    return [line.strip() for line in REQUIREMENTS.read_text().splitlines() if line.strip() and not line.startswith("#")]


def requirements_digest() -> str:
    """Of the pins only: editing a comment downloads nothing."""
    return hashlib.sha256("\n".join(requirement_lines()).encode()).hexdigest()


def pins() -> dict:
    """name -> specifier of each line of the requirements file."""
    return {canonicalize_name(r.name): r.specifier for r in map(Requirement, requirement_lines())}


def download_wheels(platform: str) -> list[Path]:
    """The platform's wheels, from the cache when this requirements file was downloaded before.
    After a change of the pins pip downloads only what is new (it reuses the wheels in the
    folder) and the wheels no pin matches any more are removed."""
    folder = WHEEL_CACHE / platform
    stamp = folder / "downloaded.txt"
    digest = requirements_digest()
    if stamp.is_file():
        lines = stamp.read_text().split()
        wheels = [folder / name for name in lines[1:]]
        if lines[:1] == [digest] and all(w.is_file() for w in wheels):
            return wheels
        stamp.unlink()
    folder.mkdir(parents=True, exist_ok=True)
    tags = [arg for tag in PLATFORMS[platform][0] for arg in ("--platform", tag)]
    print(f"== downloading the {platform} wheels into {folder}", flush=True)
    result = subprocess.run([sys.executable, "-m", "pip", "download", "--only-binary=:all:", "--no-deps",
                             *tags, "--python-version", PYTHON_VERSION, "--implementation", "cp",
                             "--disable-pip-version-check", "-q", "-r", str(REQUIREMENTS), "-d", str(folder)],
                            capture_output=True, text=True)
    check_pip(result, f"pip download for {platform}")
    wanted = pins()
    wheels = []
    for wheel in sorted(folder.glob("*.whl")):
        name, version = parse_wheel_filename(wheel.name)[:2]
        specifier = wanted.get(canonicalize_name(name))
        if specifier is not None and specifier.contains(version, prereleases=True):
            wheels.append(wheel)
        else:
            wheel.unlink()  # left from earlier pins
    stamp.write_text("\n".join([digest, *(w.name for w in wheels)]) + "\n")
    return wheels


def wheel_metadata(wheel: Path):
    with zipfile.ZipFile(wheel) as archive:
        name = next(n for n in archive.namelist() if re.fullmatch(r"[^/]+\.dist-info/METADATA", n))
        return HeaderParser().parsestr(archive.read(name).decode("utf-8"))


def check_closure(platform: str, wheels: list[Path]):
    """Each wheel's runtime requirements (markers evaluated for the platform, no extras) are met by
    the bundle or by Blender, and nothing is bundled that nothing needs. This also rejects torch's
    CUDA build on Linux: its nvidia-*/cuda-* requirements are not in the bundle."""
    environment = dict(default_environment(), python_version=PYTHON_VERSION, python_full_version="3.11.9",
                       implementation_name="cpython", platform_python_implementation="CPython",
                       **PLATFORMS[platform][1])
    bundled = {canonicalize_name(parse_wheel_filename(w.name)[0]): parse_wheel_filename(w.name)[1] for w in wheels}
    roots = set(pins())
    needed, problems = set(ADDON_IMPORTS), []
    for wheel in wheels:
        for text in wheel_metadata(wheel).get_all("Requires-Dist") or []:
            requirement = Requirement(text)
            if requirement.marker is not None and not requirement.marker.evaluate(dict(environment, extra="")):
                continue
            name = canonicalize_name(requirement.name)
            if name in PROVIDED_BY_BLENDER:
                continue
            needed.add(name)
            if name not in bundled:
                problems.append(f"{wheel.name} needs {text!r}, which is not bundled")
            elif not requirement.specifier.contains(bundled[name], prereleases=True):
                problems.append(f"{wheel.name} needs {text!r}; the bundle has {name} {bundled[name]}")
    for name in sorted(set(bundled) - needed):
        problems.append(f"{name} is bundled but no bundled wheel requires it on {platform}")
    for name in sorted(roots - set(bundled)):
        problems.append(f"{name} is in {REQUIREMENTS.name} but pip downloaded no wheel for it")
    if problems:
        raise BuildError(f"the {platform} wheels are not a complete, minimal set:\n  " + "\n  ".join(problems))


def pinned_versions() -> dict:
    """name -> version of each `name==version` pin of the requirements file."""
    versions = {}
    for name, specifier in pins().items():
        (spec,) = specifier  # one exact pin per line
        versions[name] = spec.version
    return versions


def readme_wheels(text: str) -> dict:
    """name -> version of each `name==version` between README.md's bundled-wheels markers."""
    if README_WHEELS_BEGIN not in text or README_WHEELS_END not in text:
        raise BuildError(f"README.md has no {README_WHEELS_BEGIN} ... {README_WHEELS_END} block "
                         "(the licence table of the bundled wheels)")
    block = text.split(README_WHEELS_BEGIN, 1)[1].split(README_WHEELS_END, 1)[0]
    listed = {}
    for name, version in re.findall(r"`([A-Za-z0-9_.-]+)==([^`\s]+)`", block):
        try:
            listed[canonicalize_name(name)] = Version(version).public
        except InvalidVersion:
            raise BuildError(f"README.md lists `{name}=={version}`, which is not a version") from None
    return listed


def check_readme_wheels(bundled: dict, what: str, readme_text: str | None = None):
    """BuildError unless README.md (or README_TEXT) lists exactly the BUNDLED wheels ({name: version},
    e.g. pinned_versions() or zip_wheels()), each with its version; a local label such as torch's
    +cpu is ignored."""
    listed = readme_wheels(README.read_text() if readme_text is None else readme_text)
    bundled = {canonicalize_name(name): Version(str(version)).public for name, version in bundled.items()}
    problems = [f"{name} {bundled[name]} is in {what} but README.md does not list it" for name in sorted(set(bundled) - set(listed))]
    problems += [f"README.md lists {name} {listed[name]}, which is not in {what}" for name in sorted(set(listed) - set(bundled))]
    problems += [f"README.md lists {name} {listed[name]}, {what} has {bundled[name]}"
                 for name in sorted(set(listed) & set(bundled)) if listed[name] != bundled[name]]
    if problems:
        raise BuildError(f"README.md's bundled wheels (`name==version` between {README_WHEELS_BEGIN} and "
                         f"{README_WHEELS_END}, its licence table) do not match {what}:\n  " + "\n  ".join(problems))


def wheel_versions(filenames) -> dict:
    """name -> version of wheel files (by their file names)."""
    return dict(parse_wheel_filename(Path(name).name)[:2] for name in filenames)


def zip_wheels(zip_path: Path) -> dict:
    """name -> version of the wheels inside a built zip."""
    with zipfile.ZipFile(zip_path) as archive:
        return wheel_versions(n for n in archive.namelist() if n.startswith("wheels/") and n.endswith(".whl"))


def stage_source(lean_zip: Path, wheels_by_platform: dict) -> Path:
    """.cache/extension-build/: the lean zip's files (Blender's own exclusion rules already applied),
    the wheels, and a manifest that lists them with the platforms."""
    shutil.rmtree(STAGING, ignore_errors=True)
    with zipfile.ZipFile(lean_zip) as archive:
        archive.extractall(STAGING)
    (STAGING / "wheels").mkdir()
    names = []
    for platform, wheels in wheels_by_platform.items():
        for wheel in wheels:
            target = STAGING / "wheels" / wheel.name
            if not target.exists():  # pure-Python wheels are shared by the platforms
                try:
                    os.link(wheel, target)
                except OSError:
                    shutil.copy2(wheel, target)
                names.append(wheel.name)
    manifest = (STAGING / "blender_manifest.toml").read_text()
    listed = ",\n".join(f'  "./wheels/{name}"' for name in sorted(names))
    platforms = ", ".join(f'"{p}"' for p in wheels_by_platform)
    # top-level keys must come before the first [table]
    head, table, tail = manifest.partition("\n[")
    generated = (f"\n# Generated by scripts/build_extension.py\nplatforms = [{platforms}]\n"
                 f"wheels = [\n{listed},\n]\n")
    (STAGING / "blender_manifest.toml").write_text(head.rstrip() + "\n" + generated + table + tail)
    return STAGING


def build(platforms, output_dir: Path, lean: bool) -> list[Path]:
    output_dir.mkdir(parents=True, exist_ok=True)
    blender_ext("build", "--source-dir", REPO, "--output-dir", output_dir)
    lean_zips = sorted(output_dir.glob("gesture_addon-*[0-9].zip"))
    if lean:
        return lean_zips
    wheels_by_platform = {}
    for platform in platforms:
        wheels = download_wheels(platform)
        check_closure(platform, wheels)
        check_readme_wheels(wheel_versions(w.name for w in wheels), f"the {platform} wheels")
        wheels_by_platform[platform] = wheels
    source = stage_source(lean_zips[-1], wheels_by_platform)
    blender_ext("validate", source)
    blender_ext("build", "--source-dir", source, "--output-dir", output_dir, "--split-platforms")
    zips = [next(output_dir.glob(f"gesture_addon-*-{p.replace('-', '_')}.zip")) for p in platforms]
    for zip_path in zips:
        blender_ext("validate", zip_path)
        check_readme_wheels(zip_wheels(zip_path), zip_path.name)
    return zips


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--platform", action="append", choices=sorted(PLATFORMS),
                        help="build only this platform (repeatable; default: all three)")
    parser.add_argument("--lean", action="store_true", help="only the zip without wheels")
    parser.add_argument("--output-dir", type=Path, default=REPO / "dist")
    args = parser.parse_args(argv)
    try:
        zips = build(args.platform or list(PLATFORMS), args.output_dir, args.lean)
    except RegistryUnreachable as error:
        print(f"error: the package index cannot be reached: {error}", file=sys.stderr)
        return EXIT_UNREACHABLE
    except BuildError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    for zip_path in zips:
        print(f"{zip_path}  {zip_path.stat().st_size / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
