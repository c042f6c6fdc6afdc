"""Fit and evaluate the whole-body model (core/rig/body.py) on the full-body ZEGGS take.

    .venv/bin/python -m core.training.body_fit [--data ../shared/data] [--out checkpoints/body] [--report docs/reports/BODY.md]

Data: `zeggs/067_Speech_2_x_1_0.bvh` (68.8 s, the only take with head, neck, clavicle and finger
channels; read with the 067 arm-channel inverse, core.motion.zeggs) and its WAV, at 20 fps; the
links (where Spine2 and the shoulder joints sit) from the four `zeggs_upper9` takes, whose stored
positions carry them (the generators' own data, Neutral style). The
shipped parameters are fitted on the whole take; the report also fits on the first 80 % and
measures on the held-out last 20 %, and runs the shipped diffusion generator on the take's speech.
Licence: the parameters derive from ZEGGS (© 2022 Ubisoft, CC BY-NC-ND 4.0): non-commercial use.
"""
from __future__ import annotations

import argparse
import platform
import sys
from pathlib import Path

import numpy as np

from ..rig import body as bd
from ..errors import DatasetError
from ..motion import rotations as rot
from ..speech.audio import load_audio
from ..paths import DEFAULT_DATA, REPO
from ..motion.skeleton import fk
from ..motion.zeggs import load_upper9, read_zeggs_bvh, zeggs_bvh_to_upper9
from ..pipeline.generate import generate

TAKE = "067_Speech_2_x_1_0"
FPS = 20.0
RIDGE = 1.0
MARGINAL_LEVELS = 41   # quantiles per finger channel: the extremes and 39 levels between 0.5 % and 99.5 %


def _ridge(x, y, strength=RIDGE):
    penalty = strength * np.eye(x.shape[1])
    penalty[-1, -1] = 0.0  # the bias is not shrunk
    return np.linalg.solve(x.T @ x + penalty, x.T @ y)


def _smooth_residual(residual, drive) -> dict:
    """What a linear prediction leaves, as smooth noise whose power follows `drive`: gain^2 =
    c0 + c1 drive (mean 1 over the take), independent components along the residual's principal
    axes, each with the residual's own smoothness (core.rig.body.BodyModel.smooth_residual)."""
    energy = np.sum(residual ** 2, axis=1)
    c = np.linalg.lstsq(np.stack([np.ones_like(drive), drive], axis=1), energy, rcond=None)[0]
    c = np.maximum(c, [1e-3 * energy.mean(), 0.0])
    c = c / np.mean(c[0] + c[1] * drive)
    whitened = residual / np.sqrt(np.maximum(c[0] + c[1] * drive, 0.05))[:, None]
    variances, axes = np.linalg.eigh(np.cov(whitened.T))
    components = (whitened - whitened.mean(axis=0)) @ axes
    return {"gain": c.tolist(), "noise_basis": (axes * np.sqrt(np.maximum(variances, 0.0))[None]).tolist(),
            "noise_sigmas": bd.smoothness(components).tolist()}


def _residual_on_clock(residual, clock) -> dict:
    """What the fingers' linear part leaves, as smooth noise on the wrist's clock (core.rig.body.
    wrist_clock): resampled at whole clock ticks, its principal axes with their amplitude and
    their smoothness in ticks (core.rig.body.BodyModel.finger_deviations)."""
    ticks = np.arange(0.0, clock[-1])
    resampled = np.stack([np.interp(ticks, clock, column) for column in residual.T], axis=1)
    variances, axes = np.linalg.eigh(np.cov(resampled.T))
    components = (resampled - resampled.mean(axis=0)) @ axes
    return {"noise_basis": (axes * np.sqrt(np.maximum(variances, 0.0))[None]).tolist(),
            "noise_sigmas": bd.smoothness(components).tolist()}


def _marginal(target) -> dict:
    """Each channel's mean, spread and quantiles (core.rig.body.onto_marginals), the extremes included."""
    levels = np.concatenate([[0.0], np.linspace(0.005, 0.995, MARGINAL_LEVELS - 2), [1.0]])
    return {"mean": target.mean(axis=0).tolist(), "std": np.maximum(target.std(axis=0), 1e-6).tolist(),
            "levels": levels.tolist(), "quantiles": np.quantile(target, levels, axis=0).T.tolist()}


def _local_q(motion, name):
    return rot.quat_continuity(rot.expmap_to_quat(motion.rotations[:, motion.skeleton.index(name)]), axis=0)


def fit_links(takes) -> dict:
    """Where the links the generators keep rigid sit in capture, linear in what a generator's
    rigid output gives: Hips -> Spine2 (hips frame) from the Spine2 bend, and Spine3 -> Arm
    (chest frame) from the upper-arm direction. takes: upper9 Motions with their per-frame
    offsets (core.motion.zeggs.load_upper9) at 20 fps."""
    x, y = {}, {}
    for take in takes:
        names = take.skeleton.names
        positions, g = fk(take.rigid())
        chest = g[:, names.index("Spine3")]
        inputs = {"Spine2": take.rotations[:, names.index("Spine2")]}
        for side in bd.SIDES:
            inputs[f"{side}Arm"] = bd.arm_directions(positions, chest, names.index(f"{side}Arm"),
                                                     names.index(f"{side}ForeArm"))
        for joint, values in inputs.items():
            x.setdefault(joint, []).append(bd.with_bias(values))
            y.setdefault(joint, []).append(take.translations[:, names.index(joint)])
    return {joint: _ridge(np.concatenate(x[joint]), np.concatenate(y[joint]), 1e-3).tolist() for joint in x}


def upper9_takes(data: Path) -> list:
    files = sorted((Path(data) / "zeggs_upper9").glob("*.npy"))
    if not files:
        raise DatasetError(f"the body fit needs the zeggs_upper9 takes in {data}")
    return [load_upper9(path).resample(FPS) for path in files]


def fit(full, audio16k, links: dict) -> dict:
    """Parameters of core.rig.body.BodyModel from a full-body ZEGGS Motion at 20 fps and its
    speech, and the links fit (fit_links)."""
    skeleton = full.skeleton
    positions, g = fk(full)
    chest = g[:, skeleton.index("Spine3")]
    level = bd.loudness(audio16k, full.num_frames, full.fps)

    # head: linear in chest motion and speech onsets, plus loudness-scaled smooth residual
    means = [rot.quat_mean(_local_q(full, n)) for n in bd.HEAD_JOINTS]
    y = np.concatenate([bd.deviation(_local_q(full, n), m) for n, m in zip(bd.HEAD_JOINTS, means)], axis=1)
    x = bd.with_bias(np.concatenate([bd.chest_motion(chest), bd.speech_features(level)], axis=1))
    weights = _ridge(x, y)
    head = {"means": [m.tolist() for m in means], "weights": weights.tolist(), **_smooth_residual(y - x @ weights, level)}

    clavicle, fingers = {}, {}
    for side in bd.SIDES:
        mean = rot.quat_mean(_local_q(full, f"{side}Shoulder"))
        direction = bd.arm_directions(positions, chest, skeleton.index(f"{side}Arm"), skeleton.index(f"{side}ForeArm"))
        target = bd.deviation(_local_q(full, f"{side}Shoulder"), mean)
        clavicle[side] = {"mean": mean.tolist(), "weights": _ridge(bd.with_bias(direction), target, 1e-3).tolist()}

        wrist_mean = rot.quat_mean(_local_q(full, f"{side}Hand"))
        finger_means = [rot.quat_mean(_local_q(full, f"{side}Hand{f}")) for f in bd.FINGERS]
        target = np.concatenate([bd.deviation(_local_q(full, f"{side}Hand{f}"), m)
                                 for f, m in zip(bd.FINGERS, finger_means)], axis=1)
        wrist_q = _local_q(full, f"{side}Hand")
        x = bd.with_bias(bd.wrist_motion(wrist_q, wrist_mean))
        weights = _ridge(x, target, 1e-3)
        speed = bd.wrist_speed(wrist_q, full.fps)
        fingers[side] = {"wrist_mean": wrist_mean.tolist(), "means": [m.tolist() for m in finger_means],
                         "weights": weights.tolist(), "mean_wrist_speed": float(speed.mean()),
                         "max_wrist_speed": float(speed.max()),
                         "marginal": _marginal(target),
                         **_residual_on_clock(target - x @ weights, bd.wrist_clock(speed, speed.mean(), speed.max()))}

    return {
        "format": bd.MODEL_FORMAT,
        "fps": full.fps,
        "licence": "fitted on ZEGGS takes 067, 001 and 003 (c) 2022 Ubisoft, CC BY-NC-ND 4.0: non-commercial use only",
        "fitted_by": "python -m core.training.body_fit",
        "frames": int(full.num_frames),
        "skeleton": {"names": list(skeleton.names), "parents": [int(p) for p in skeleton.parents],
                     "offsets": skeleton.offsets.tolist(),
                     "end_sites": {str(k): np.asarray(v).tolist() for k, v in skeleton.end_sites.items()}},
        "head": head,
        "clavicle": clavicle,
        "fingers": fingers,
        "links": links,
    }


# --- measures --------------------------------------------------------------------------------

def head_on_chest(motion) -> np.ndarray:
    """(T, 3) degrees: the head's rotation relative to the chest (Spine3), about its mean."""
    _, g = fk(motion)
    s = motion.skeleton
    relative = rot.quat_mul(rot.quat_inv(g[:, s.index("Spine3")]), g[:, s.index("Head")])
    return np.degrees(bd.deviation(rot.quat_continuity(relative, axis=0), rot.quat_mean(relative)))


def head_speed(motion) -> np.ndarray:
    """(T,) deg/s: angular speed of the head relative to the chest."""
    _, g = fk(motion)
    s = motion.skeleton
    relative = rot.quat_mul(rot.quat_inv(g[:, s.index("Spine3")]), g[:, s.index("Head")])
    step = rot.angle_between_quats(relative[1:], relative[:-1])
    return np.degrees(np.concatenate([step[:1], step])) * motion.fps


def finger_following(motion) -> dict:
    """Per hand: the correlation of the fingers' angular speed (mean over the hand's finger
    joints, local rotations) with the wrist's (local rotation), the fingers' mean speed (deg/s)
    and their mean angular acceleration (deg/s^2, jitter shows here)."""
    def speed(q):
        q = rot.quat_continuity(q, axis=0)
        step = np.degrees(rot.angle_between_quats(q[1:], q[:-1])) * motion.fps
        return np.concatenate([step[:1], step])

    out = {}
    for side in bd.SIDES:
        joints = [_local_q(motion, f"{side}Hand{f}") for f in bd.FINGERS]
        fingers = np.mean([speed(q) for q in joints], axis=0)
        wrist = speed(_local_q(motion, f"{side}Hand"))
        accel = np.mean([np.degrees(np.linalg.norm(np.diff(rot.quat_to_expmap(q), 2, axis=0), axis=1)).mean()
                         for q in joints]) * motion.fps ** 2
        out[side] = (float(np.corrcoef(fingers, wrist)[0, 1]), float(fingers.mean()), float(accel))
    return out


def measures(motion, level) -> dict:
    hoc = head_on_chest(motion)
    return {"std": hoc.std(axis=0), "speed_loudness": float(np.corrcoef(head_speed(motion), level)[0, 1]),
            "mean_speed": float(head_speed(motion).mean())}


def evaluate(data: Path) -> tuple[dict, str]:
    full = read_zeggs_bvh(data / "zeggs" / f"{TAKE}.bvh").resample(FPS)
    audio = load_audio(data / "zeggs" / f"{TAKE}.wav")
    level = bd.loudness(audio, full.num_frames, FPS)
    split = int(0.8 * full.num_frames)
    hop = int(16000 / FPS)
    links = fit_links(upper9_takes(data))
    held = bd.BodyModel(fit(full.slice(0, split), audio[:split * hop], links))
    shipped = bd.BodyModel(fit(full, audio, links))
    upper = zeggs_bvh_to_upper9(full)

    rows = []
    real_tail = full.slice(split, full.num_frames)
    rows.append(("real take, last 20 %", measures(real_tail, level[split:])))
    predicted = held.whole_body(upper.slice(split, full.num_frames), audio[split * hop:], seed=0)
    rows.append(("model fitted on the first 80 %, real upper body, last 20 %", measures(predicted, level[split:])))
    rows.append(("real take, whole", measures(full, level)))
    rows.append(("shipped model, real upper body, whole take", measures(shipped.whole_body(upper, audio, seed=0), level)))
    generated = None
    try:
        from ..models.generator import load_generator

        generated = generate(load_generator("diffusion"), audio, seed=0)[0]
    except Exception as error:  # the report still has the real-input rows
        print(f"diffusion generator not run: {error}", file=sys.stderr)
    if generated is not None:
        rows.append(("shipped model on the diffusion generator's output, whole take",
                     measures(shipped.whole_body(generated, audio, seed=0), level)))
        no_speech = shipped.whole_body(generated, None, seed=0)
        rows.append(("the same without speech (loudness 0)", measures(no_speech, level)))

    real_std = rows[0][1]["std"]
    lines = ["# Head, neck, clavicles and fingers from the real take", "",
             f"`python -m core.training.body_fit` on {platform.processor() or platform.machine()} "
             f"(Python {platform.python_version()}). Data: ZEGGS take {TAKE} (68.8 s, full body, 20 fps; "
             "CC BY-NC-ND 4.0). Head rotation relative to the chest (Spine3 -> Head), std per axis "
             "about its mean (x: nod, y: turn, z: tilt, degrees), its ratio to the real take's, the "
             "correlation of head angular speed with the speech loudness (core.rig.body.loudness), and the "
             "mean head speed.", "",
             "| motion | std x | std y | std z | ratio to real (x, y, z) | corr(speed, loudness) | mean speed deg/s |",
             "|---|---|---|---|---|---|---|"]
    for name, m in rows:
        reference = real_std if "last 20" in name else rows[2][1]["std"]
        ratio = ", ".join(f"{v:.2f}" for v in m["std"] / reference)
        lines.append(f"| {name} | {m['std'][0]:.1f} | {m['std'][1]:.1f} | {m['std'][2]:.1f} | {ratio} | "
                     f"{m['speed_loudness']:.2f} | {m['mean_speed']:.1f} |")

    # clavicles and fingers: how much of the real motion the wrist/arm-driven parts follow
    pred_full = held.whole_body(upper.slice(split, full.num_frames), audio[split * hop:], seed=0)
    lines += ["", "Clavicles and fingers on the held-out 20 % (real upper body as input): correlation of "
              "predicted and real local rotation (largest-variance axis), std predicted / real.", "",
              "| joint | correlation | std ratio |", "|---|---|---|"]
    for name in ("RightShoulder", "LeftShoulder", "RightHandIndex1", "RightHandMiddle2", "LeftHandIndex1",
                 "LeftHandThumb2"):
        real = _local_q(real_tail, name)
        mean = rot.quat_mean(real)
        a = bd.deviation(real, mean)
        b = bd.deviation(_local_q(pred_full, name), mean)
        axis = int(np.argmax(a.std(axis=0)))
        corr = float(np.corrcoef(a[:, axis], b[:, axis])[0, 1]) if b[:, axis].std() > 0 else 0.0
        lines.append(f"| {name} | {corr:.2f} | {b[:, axis].std() / a[:, axis].std():.2f} |")
    lines += ["", "Fingers following the wrists: correlation of the fingers' angular speed (mean over a "
              "hand's 20 finger joints) with the wrist's angular speed (local rotations, per frame), the "
              "fingers' mean angular speed and mean angular acceleration (jitter), right / left hand.", "",
              "| motion | r(finger speed, wrist speed) | finger speed deg/s | finger acceleration deg/s^2 |",
              "|---|---|---|---|"]
    followed = [("real take, last 20 %", real_tail), ("model fitted on the first 80 %, real upper body, last 20 %", pred_full),
                ("real take, whole", full), ("shipped model, real upper body, whole take", shipped.whole_body(upper, audio, seed=0))]
    if generated is not None:
        followed.append(("shipped model on the diffusion generator's output, whole take",
                         shipped.whole_body(generated, audio, seed=0)))
    for name, motion in followed:
        m = finger_following(motion)
        lines.append(f"| {name} | " + " | ".join(" / ".join(fmt.format(m[side][k]) for side in bd.SIDES)
                                                  for k, fmt in enumerate(("{:.2f}", "{:.1f}", "{:.0f}"))) + " |")
    return shipped.params, "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m core.training.body_fit", description=__doc__.split("\n")[0])
    parser.add_argument("--data", default=str(DEFAULT_DATA))
    parser.add_argument("--out", default=str(bd.DEFAULT_MODEL.parent))
    parser.add_argument("--report", default=str(REPO / "docs" / "reports" / "BODY.md"))
    args = parser.parse_args(argv)
    params, report = evaluate(Path(args.data))
    bd.BodyModel(params).save(Path(args.out) / bd.DEFAULT_MODEL.name)
    Path(args.report).write_text(report)
    print(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
