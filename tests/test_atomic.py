"""core.atomic: an interrupted, failed or concurrent write leaves the old file or a complete new
one, never a partial one; temporary files do not stay behind."""
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from core.atomic import atomic_path, atomic_set, atomic_write, write_text
from core.motion.bvh import parse_bvh, write_bvh, write_bvh_takes
from core.errors import MotionFileError
from core.motion.motion import Motion
from core.motion.skeleton import Skeleton

REPO = Path(__file__).resolve().parent.parent


def leftovers(folder):
    return sorted(p.name for p in Path(folder).iterdir() if ".tmp" in p.name)


def small_motion(frames=10, angle=0.1):
    skeleton = Skeleton(["Hips", "Spine", "Head"], [-1, 0, 1],
                        np.array([[0, 1.0, 0], [0, 0.2, 0], [0, 0.3, 0]]))
    rotations = np.full((frames, 3, 3), angle)
    return Motion(skeleton, rotations, np.tile([0.0, 1.0, 0.0], (frames, 1)), 20.0)


def test_atomic_write_replaces_and_keeps_permissions(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    target.chmod(0o640)
    write_text(target, "new")
    assert target.read_text() == "new"
    assert target.stat().st_mode & 0o777 == 0o640
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_failure_inside_the_block_leaves_the_old_file(tmp_path, error):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    with pytest.raises(error):
        with atomic_write(target, "wb") as handle:
            handle.write(b"half")
            raise error()
    assert target.read_bytes() == b"old"
    assert leftovers(tmp_path) == []


def test_atomic_path_keeps_the_suffix_for_format_guessing_writers(tmp_path):
    target = tmp_path / "arrays.npz"
    with atomic_path(target) as temporary:
        assert temporary.suffix == ".npz" and temporary.parent == tmp_path
        np.savez(temporary, a=np.arange(3))
    assert np.load(target)["a"].tolist() == [0, 1, 2]
    assert leftovers(tmp_path) == []


def test_set_is_replaced_only_when_every_file_is_complete(tmp_path):
    paths = [tmp_path / f"take{i}.bvh" for i in range(3)]
    for p in paths:
        p.write_text("old " + p.name)
    with pytest.raises(OSError):
        with atomic_set(paths) as temporaries:
            temporaries[0].write_text("new 0")
            temporaries[1].write_text("new 1")
            raise OSError(28, "No space left on device")
    assert [p.read_text() for p in paths] == ["old " + p.name for p in paths]
    assert leftovers(tmp_path) == []
    with atomic_set(paths) as temporaries:
        for i, t in enumerate(temporaries):
            t.write_text(f"new {i}")
    assert [p.read_text() for p in paths] == ["new 0", "new 1", "new 2"]
    assert leftovers(tmp_path) == []


def test_set_rolls_back_when_a_rename_fails(tmp_path, monkeypatch):
    paths = [tmp_path / "a.txt", tmp_path / "b.txt", tmp_path / "c.txt"]
    paths[0].write_text("old a")
    paths[2].write_text("old c")   # b does not exist yet
    real_replace = os.replace
    calls = []

    def failing_replace(source, target):
        calls.append(target)
        if Path(target) == paths[2] and ".tmp" in Path(source).name and len(calls) == 3:
            raise OSError(5, "Input/output error")
        return real_replace(source, target)

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OSError):
        with atomic_set(paths) as temporaries:
            for t in temporaries:
                t.write_text("new")
    assert paths[0].read_text() == "old a"
    assert not paths[1].exists()
    assert paths[2].read_text() == "old c"
    assert leftovers(tmp_path) == []


def test_bvh_takes_written_as_a_set(tmp_path, monkeypatch):
    import core.motion.bvh

    paths = [tmp_path / "out.bvh", tmp_path / "out_take2.bvh"]
    for p in paths:
        write_bvh(p, small_motion(angle=0.1))
    before = [p.read_bytes() for p in paths]
    real = core.motion.bvh.write_bvh_to
    written = []

    def disk_full_on_the_second(handle, motion, **options):
        written.append(motion)
        if len(written) == 2:
            raise OSError(28, "No space left on device")
        real(handle, motion, **options)

    monkeypatch.setattr(core.motion.bvh, "write_bvh_to", disk_full_on_the_second)
    with pytest.raises(MotionFileError, match="No space left"):
        write_bvh_takes(paths, [small_motion(angle=0.3), small_motion(angle=0.4)])
    assert [p.read_bytes() for p in paths] == before
    assert leftovers(tmp_path) == []


def test_unwritable_folder_is_a_clear_error(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root can write into read-only folders")
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        with pytest.raises(MotionFileError, match="cannot write BVH file"):
            write_bvh(folder / "out.bvh", small_motion())
    finally:
        folder.chmod(0o700)


WRITER = textwrap.dedent("""
    import sys
    import numpy as np
    sys.path.insert(0, {repo!r})
    from core.motion.bvh import write_bvh
    from core.motion.motion import Motion
    from core.motion.skeleton import Skeleton
    skeleton = Skeleton(["Hips", "Spine", "Head"], [-1, 0, 1], np.array([[0, 1.0, 0], [0, 0.2, 0], [0, 0.3, 0]]))
    frames = int(sys.argv[2])
    motion = Motion(skeleton, np.full((frames, 3, 3), float(sys.argv[3])), np.tile([0.0, 1.0, 0.0], (frames, 1)), 20.0)
    print("ready", flush=True)
    while True:   # until the signal arrives (or once, with "once")
        write_bvh(sys.argv[1], motion)
        if sys.argv[4:] == ["once"]:
            break
""")


def start_writer(tmp_path, target, frames, angle, *extra):
    script = tmp_path / "writer.py"
    script.write_text(WRITER.format(repo=str(REPO)))
    return subprocess.Popen([sys.executable, str(script), str(target), str(frames), str(angle), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.parametrize("signal_number", [signal.SIGINT, signal.SIGTERM])
def test_signal_during_a_write_leaves_a_complete_file(tmp_path, signal_number):
    target = tmp_path / "out.bvh"
    write_bvh(target, small_motion(frames=5, angle=0.05))
    old = target.read_bytes()
    process = start_writer(tmp_path, target, 60000, 0.2)
    assert process.stdout.readline().strip() == "ready"
    time.sleep(0.3)           # inside the first write of 60k frames (it takes seconds)
    process.send_signal(signal_number)
    process.communicate(timeout=60)
    data = target.read_bytes()
    assert data == old or parse_bvh(target).data.shape == (60000, 12)
    if signal_number == signal.SIGINT:   # KeyboardInterrupt runs the cleanup
        assert leftovers(tmp_path) == []


def test_concurrent_writers_leave_one_complete_file(tmp_path):
    target = tmp_path / "out.bvh"
    processes = [start_writer(tmp_path, target, 20000, angle, "once") for angle in (0.1, 0.2, 0.3, 0.4)]
    for process in processes:
        process.communicate(timeout=120)
        assert process.returncode == 0
    parsed = parse_bvh(target)
    assert parsed.data.shape == (20000, 12)
    angles = np.unique(np.round(parsed.data[:, 3:], 3))   # one writer's values only, not a mix
    assert len(angles) <= 3
    assert leftovers(tmp_path) == []
