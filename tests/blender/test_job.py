"""job.Job and run_job, the bpy-free half of Generate: channels per bone, the mapping used, the
exchange with a worker process, the UI's worker thread."""
import importlib
import sys
from pathlib import Path

import bpy
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import addon_helpers as h  # noqa: E402


def _jobs(addon):
    return importlib.import_module(f"{addon.__name__}.gesture_addon.job")


def test_upper_body_leaves_hips_alone_and_root_motion_keys_location(scene, addon, monkeypatch):
    jobs = _jobs(addon)
    h.use_double(monkeypatch, addon)
    rig = h.rigify_metarig()
    upper = jobs.run_job(h.make_job(addon, rig, body_parts="UPPER"))[0].channels
    assert "spine" not in upper and "upper_arm.L" in upper
    keep = jobs.run_job(h.make_job(addon, rig, root_motion="KEEP"))[0].channels
    assert "location" in keep["spine"] and np.ptp(keep["spine"]["location"], axis=0).max() > 1e-3
    in_place = jobs.run_job(h.make_job(addon, rig))[0].channels["spine"].get("location", np.zeros((1, 3)))
    # in place: only the hips' rise and sink (and what the planted legs need), no sideways drift
    # (the meta-rig's hips bone has the world's x axis: the test double drifts 5 cm along it)
    assert np.ptp(in_place[:, 0]) < 1e-6 < 0.02 < np.ptp(keep["spine"]["location"][:, 0])


def test_mapping_is_saved_on_the_armature_and_used(scene, addon, monkeypatch):
    jobs = _jobs(addon)
    h.use_double(monkeypatch, addon)
    rig = h.rigify_metarig()
    assert bpy.ops.anim.gesture_detect_mapping(armature=rig.name) == {"FINISHED"}
    items = {i.joint: i.bone for i in rig.gesture_rig.mapping}
    assert items["LeftArm"] == "upper_arm.L"
    for item in rig.gesture_rig.mapping:  # the user drives only the left arm
        if item.joint not in ("LeftArm", "LeftForeArm"):
            item.bone = ""
    channels = jobs.run_job(h.make_job(addon, rig))[0].channels
    assert {"upper_arm.L", "forearm.L"} <= set(channels)
    for bone, entry in channels.items():  # everything else only holds the chain at rest
        values = next(v for p, v in entry.items() if p.startswith("rotation"))
        moving = np.ptp(values, axis=0).max() > 1e-6
        assert moving == (bone in ("upper_arm.L", "forearm.L")), bone
    assert set(channels) - {"upper_arm.L", "forearm.L"} <= {"spine", "spine.001", "spine.002", "spine.003", "shoulder.L"}


def test_job_exchange_round_trip(scene, addon, monkeypatch):
    """What a worker process receives and sends back survives the .npz exchange (no pickle)."""
    jobs = _jobs(addon)
    h.use_double(monkeypatch, addon)
    rig = h.rigify_metarig()
    job = h.make_job(addon, rig, takes=2)
    back = jobs.Job.from_arrays(job.to_arrays())
    assert back.mapping == job.mapping and back.rig.names == job.rig.names
    assert np.array_equal(back.audio, job.audio) and np.array_equal(back.rig.matrix_local, job.rig.matrix_local)
    results = jobs.run_job(job)
    again = jobs.results_from_arrays(jobs.results_to_arrays(results))
    for r0, r1 in zip(results, again):
        assert r0.channels.keys() == r1.channels.keys()
        for bone in r0.channels:
            for path in r0.channels[bone]:
                assert np.array_equal(r0.channels[bone][path], r1.channels[bone][path])


def test_background_job_reports_progress_and_cancels(scene, addon, monkeypatch):
    """The UI's worker thread (the modal operator polls it): progress, results, Esc = cancel."""
    import threading

    double = h.use_double(monkeypatch, addon)
    runner = importlib.import_module(f"{addon.__name__}.gesture_addon.runner")
    errors = importlib.import_module(f"{addon.__name__}.core.errors")
    rig = h.rigify_metarig()
    job = runner.BackgroundJob(h.make_job(addon, rig, takes=2)).start()
    job.join(60)
    assert job.done and job.error is None and len(job.results) == 2 and job.progress == 1.0
    # cancel while the generator runs: it raises Cancelled at its next check
    gate = threading.Event()
    original = double.sample

    def slow(features, **kwargs):
        gate.wait(10)
        return original(features, **kwargs)

    monkeypatch.setattr(double, "sample", slow)
    job = runner.BackgroundJob(h.make_job(addon, rig)).start()
    job.cancel()
    gate.set()
    job.join(60)
    assert isinstance(job.error, errors.Cancelled) and job.results is None


def test_unmapped_bones_on_the_chain_are_keyed_at_rest(addon):
    jobs = _jobs(addon)
    rc = importlib.import_module(f"{addon.__name__}.gesture_addon.rig_channels")
    # root -> hips -> spine -> chest -> arm ; hips, chest and arm mapped; "spine" between, "root" above
    rest = rc.ArmatureRest(["root", "hips", "spine", "chest", "arm", "tail"], [-1, 0, 1, 2, 3, 1],
                           np.tile(np.eye(4), (6, 1, 1)), np.eye(4))
    mapped = {"hips", "chest", "arm"}
    assert [rest.names[k] for k in jobs.between_bones(rest, mapped)] == ["spine"]
    assert [rest.names[k] for k in jobs.between_bones(rest, mapped, ancestors=True)] == ["root", "spine"]
