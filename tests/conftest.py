"""Shared fixtures. Blender's user folder is isolated before any test imports bpy."""
import importlib
import importlib.util
import os
import sys
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SHARED_DATA = (REPO / ".." / "shared" / "data").resolve()

# Must happen before `import bpy` anywhere in this process: keeps the user's real Blender
# preferences and extensions out of the tests (a folder removed when the process exits).
_USER_FOLDER = tempfile.TemporaryDirectory(prefix="gesture-blender-user-")
os.environ.setdefault("BLENDER_USER_RESOURCES", _USER_FOLDER.name)
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def shared_path(*parts) -> Path:
    """A path inside ../shared/data, or skip the test with the reason."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"needs the shared dataset at {path} (absent in this checkout)")
    return path


@pytest.fixture
def shared_data() -> Path:
    return shared_path()


ADDON_PACKAGE = "gesture_repo"


def addon_module(name: str):
    """A bpy-free module of the add-on's side (e.g. "gesture_addon.rig_channels") in plain Python:
    the repository root imported as the package `gesture_repo`, so that its relative imports of
    the core resolve as they do in Blender (the core then loads a second time, as gesture_repo.core)."""
    if ADDON_PACKAGE not in sys.modules:
        spec = importlib.util.spec_from_file_location(ADDON_PACKAGE, REPO / "__init__.py",
                                                      submodule_search_locations=[str(REPO)])
        package = importlib.util.module_from_spec(spec)
        sys.modules[ADDON_PACKAGE] = package
        spec.loader.exec_module(package)
    return importlib.import_module(f"{ADDON_PACKAGE}.{name}")


_exit_status = 0


def pytest_sessionfinish(session, exitstatus):
    global _exit_status
    _exit_status = int(exitstatus)


def pytest_unconfigure(config):
    # The Blender 4.2 module can crash while the interpreter tears down after the tests (a
    # segfault at exit, after every result has been reported). Leave without that teardown and
    # keep pytest's own status, so the run's exit code is the tests' verdict.
    if "bpy" in sys.modules:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_exit_status)


# fixtures that load a real generator, Blender or a build: their tests are `slow`
SLOW_FIXTURES = {"generators", "addon", "scene", "tiny_flow", "speech_wav", "files"}


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: loads a real generator, Blender or a build (`pytest -m 'not slow'` "
                                       "is the quick loop)")
    config.addinivalue_line("markers", "needs_data: reads ../shared/data, and skips with the reason when it is absent")


def pytest_collection_modifyitems(config, items):
    sources = {}
    for item in items:
        path = Path(str(item.fspath))
        if path not in sources:
            sources[path] = path.read_text(encoding="utf-8")
        if "shared_path(" in sources[path] or "shared_data" in item.fixturenames:
            item.add_marker(pytest.mark.needs_data)
        if "blender" in path.parts or SLOW_FIXTURES & set(item.fixturenames):
            item.add_marker(pytest.mark.slow)
