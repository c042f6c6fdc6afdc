"""README.md's licence table lists exactly the wheels the platform zips bundle (the pins of
requirements/extension-wheels.txt), with their versions; scripts/build_extension.py checks the
same against each built zip. No build, no network."""
import sys
from pathlib import Path

import pytest

pytest.importorskip("packaging", reason="scripts/build_extension.py reads versions with packaging")

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "scripts"))
import build_extension  # noqa: E402


def test_readme_lists_every_pinned_wheel_with_its_version():
    build_extension.check_readme_wheels(build_extension.pinned_versions(), "requirements/extension-wheels.txt")


def test_the_silero_and_praat_wheels_are_listed():
    listed = build_extension.readme_wheels((REPO / "README.md").read_text())
    assert {"praat-parselmouth", "silero-vad", "packaging"} <= set(listed)


def test_a_missing_an_extra_or_a_stale_wheel_fails_with_its_name():
    pinned = build_extension.pinned_versions()
    readme = (REPO / "README.md").read_text()
    table = "| `torch==2.13.0` | BSD-3-Clause |\n| `onnxruntime==1.20.0` | MIT |"
    text = f"{build_extension.README_WHEELS_BEGIN}\n{table}\n{build_extension.README_WHEELS_END}\n"
    with pytest.raises(build_extension.BuildError) as error:
        build_extension.check_readme_wheels({"torch": "2.13.0+cpu", "scipy": "1.15.3"}, "the zip", text)
    assert "scipy 1.15.3 is in the zip but README.md does not list it" in str(error.value)
    assert "README.md lists onnxruntime 1.20.0, which is not in the zip" in str(error.value)
    stale = readme.replace(f"`scipy=={pinned['scipy']}`", "`scipy==1.0.0`")
    with pytest.raises(build_extension.BuildError, match=f"README.md lists scipy 1.0.0, the zip has {pinned['scipy']}"):
        build_extension.check_readme_wheels(pinned, "the zip", stale)
    with pytest.raises(build_extension.BuildError, match="no <!-- bundled-wheels:begin -->"):
        build_extension.check_readme_wheels(pinned, "the zip", "no table here")
