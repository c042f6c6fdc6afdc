"""The Linux platform zip makes a Blender without torch generate: in a Python environment with only
bpy and the numpy that Blender ships (5.0.1 and 4.5.18 with numpy 1.26.4, 4.2.23 with 1.24.3), install the
zip the way a user does, then in a new session press Generate with no Worker Python set, then
uninstall. The environments and the wheels are
cached under .cache/ (the first run downloads about 1 GB, later runs nothing); without the
package index the test skips."""
import subprocess
import sys
import wave
import zipfile
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
SPEECH = REPO / "assets" / "speech_sample.wav"
BPY_VERSIONS = ("5.0.1", "4.5.18", "4.2.23")

pytest.importorskip("bpy", reason="building the zip needs the extension tooling inside the bpy wheel")
pytest.importorskip("packaging", reason="scripts/build_extension.py reads wheel metadata with packaging")

sys.path.insert(0, str(REPO / "scripts"))
import bpy_only_env  # noqa: E402
import build_extension  # noqa: E402


def bpy_only_python(version: str) -> Path:
    try:
        return bpy_only_env.bpy_only_python(version)
    except build_extension.RegistryUnreachable as error:
        pytest.skip(f"the package index cannot be reached to install bpy {version} ({error})")


@pytest.fixture(scope="module")
def linux_zip(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    result = subprocess.run([sys.executable, str(REPO / "scripts" / "build_extension.py"), "--platform", "linux-x64",
                             "--output-dir", str(out)], capture_output=True, text=True, timeout=1800)
    if result.returncode == build_extension.EXIT_UNREACHABLE:
        pytest.skip(result.stderr.strip().splitlines()[-1].removeprefix("error: "))
    assert result.returncode == 0, result.stdout + result.stderr
    return next(out.glob("gesture_addon-*-linux_x64.zip"))


def run_phase(python, user_dir, *args):
    try:
        return bpy_only_env.run_session_phase(python, user_dir, *args)
    except build_extension.BuildError as error:
        raise AssertionError(str(error)) from None


def speech_excerpt(path: Path, seconds=4.0) -> Path:
    """The first seconds of the bundled speech (standard library only: the bpy-only side has no soundfile)."""
    with wave.open(str(SPEECH)) as source, wave.open(str(path), "wb") as target:
        target.setparams(source.getparams())
        target.writeframes(source.readframes(int(seconds * source.getframerate())))
    return path


@pytest.fixture(scope="module", params=BPY_VERSIONS, ids=lambda v: f"bpy{v}")
def sessions(request, linux_zip, tmp_path_factory):
    """install, generate (a new process), uninstall: the three reports of one Blender version."""
    python = bpy_only_python(request.param)
    user_dir = tmp_path_factory.mktemp(f"blender-user-{request.param}")
    reports = {"install": run_phase(python, user_dir, "install", linux_zip)}
    reports["generate"] = run_phase(python, user_dir, "generate", speech_excerpt(user_dir / "speech.wav"))
    reports["uninstall"] = run_phase(python, user_dir, "uninstall")
    reports["numpy"] = bpy_only_env.NUMPY[request.param.rpartition(".")[0]].partition("==")[2]
    return reports


def test_the_environment_has_no_torch_scipy_or_soundfile(sessions):
    assert sessions["install"]["before"] == {"torch": None, "scipy": None, "soundfile": None, "safetensors": None}


def test_install_enables_the_extension_and_its_wheels(sessions):
    report = sessions["install"]
    assert report["enabled"]
    for name in ("torch", "scipy", "soundfile.py", "_soundfile_data", "sympy", "jinja2", "cffi"):
        assert name in report["installed"], report["installed"]


def test_generate_runs_in_process_with_torch_from_the_wheels(sessions):
    report = sessions["generate"]
    assert report["numpy_version"] == sessions["numpy"]  # the numpy that Blender release ships
    site = report["site_packages"]
    assert report["enabled_at_start"] in (True, None), "the saved preferences did not enable the extension"
    assert report["worker_python"] == ""
    assert report["result"] == ["FINISHED"] and report["action"]
    assert report["runtime"] == "in-process"
    assert report["runtime_summary"] == "in process: torch 2.13.0+cpu from the extension's bundled wheels"
    assert report["torch_version"].startswith("2.13.0") and report["torch_file"].startswith(site)
    assert all(origin and origin.startswith(site) for origin in report["found"].values()), report["found"]


def test_generated_arm_bones_move_in_the_evaluated_pose(sessions):
    poses = sessions["generate"]["poses"]
    frames = sorted(poses, key=int)
    for bone in poses[frames[0]]:
        matrices = np.array([poses[f][bone] for f in frames])
        spread = np.abs(matrices[:, :3, :3] - matrices[0, :3, :3]).max()
        assert spread > 1e-2, f"{bone} does not move across frames {frames} (max change {spread:.2e})"


def test_uninstall_removes_the_extension_and_its_wheels(sessions):
    report = sessions["uninstall"]
    assert report["had_package"] and report["was_enabled"] and not report["package_left"]
    assert not {"torch", "scipy", "soundfile.py", "sympy"} & set(report["installed"]), report["installed"]
    assert report["found"] == {"torch": None, "scipy": None, "soundfile": None, "safetensors": None}


def test_linux_zip_bundles_the_cpu_build_of_torch_and_linux_wheels_only(linux_zip):
    names = zipfile.ZipFile(linux_zip).namelist()
    wheels = [Path(n).name for n in names if n.endswith(".whl")]
    assert [w for w in wheels if w.startswith("torch-")] == ["torch-2.13.0+cpu-cp311-cp311-manylinux_2_28_x86_64.whl"]
    assert not [w for w in wheels if w.startswith(("nvidia", "cuda", "triton", "numpy"))], wheels
    assert all(w.endswith("-any.whl") or ("linux" in w and w.endswith("x86_64.whl")) for w in wheels), wheels
    assert "gesture_addon/__init__.py" in names and "checkpoints/diffusion/model.safetensors" in names


def fake_wheel(folder: Path, filename: str, requires):
    name = filename.split("-")[0]
    with zipfile.ZipFile(folder / filename, "w") as archive:
        metadata = "Metadata-Version: 2.1\nName: {}\n".format(name) + "".join(f"Requires-Dist: {r}\n" for r in requires)
        archive.writestr(f"{name}-{filename.split('-')[1]}.dist-info/METADATA", metadata)
    return folder / filename


def test_dependency_check_rejects_the_cuda_build_of_torch_on_linux_only(tmp_path):
    cuda_torch = fake_wheel(tmp_path, "torch-2.13.0-cp311-cp311-manylinux_2_28_x86_64.whl",
                            ['nvidia-cudnn-cu13==9.20.0.48; platform_system == "Linux"', "sympy>=1.13.3"])
    sympy = fake_wheel(tmp_path, "sympy-1.14.0-py3-none-any.whl", [])
    with pytest.raises(build_extension.BuildError, match="nvidia-cudnn-cu13"):
        build_extension.check_closure("linux-x64", [cuda_torch, sympy])
    with pytest.raises(build_extension.BuildError) as windows:
        build_extension.check_closure("windows-x64", [cuda_torch, sympy])
    assert "nvidia" not in str(windows.value)  # the marker limits it to Linux
    assert "scipy is in extension-wheels.txt but pip downloaded no wheel" in str(windows.value)
