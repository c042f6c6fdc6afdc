"""Style statistics of a motion and the correction that moves a pose sequence toward them.

A style here is *how* a speaker moves, measured per body part on the model skeleton:

    height   mean wrist height above the shoulder joint, in arm lengths (0 = shoulder level,
             -1 = arm hanging straight down)
    speed    mean wrist speed relative to the shoulder, in arm lengths per second
    range    spatial spread of the wrist relative to the shoulder, sqrt of the summed per-axis
             variance, in arm lengths
    torso    the same speed and range for the top of the spine relative to the hips, in torso
             lengths
    balance  (right speed - left speed) / (right + left): +1 only the right hand moves, -1 only
             the left, 0 both alike

Normalising by the skeleton's own arm (torso) length makes the numbers comparable between a
reference on any rig (after core.rig.retarget maps it onto the model skeleton) and the model output.

The maths is written once, in torch (float64), so that the same function gives the reported
numbers (`style_statistics(motion)`) and the differentiable loss the generators are guided with
(`PoseDecoder` turns normalised pose vectors into joint positions, `StyleCorrection` computes
the smallest smooth change of a pose sequence that brings its statistics to a target).
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import GestureError

# shorter references give statistics of one movement at most: they are refused
MIN_REFERENCE_SECONDS = 1.0
# the rate both generators run at, and so the rate a reference is measured at (speeds are per
# second, but a reference's jitter counts less at a lower rate)
STATISTICS_FPS = 20.0

ARMS = {"right": ("RightArm", "RightHand"), "left": ("LeftArm", "LeftHand")}
TORSO = ("Hips", "Spine3")
PART_STATISTICS = ("right_height", "left_height", "right_speed", "left_speed", "right_range",
                   "left_range", "torso_speed", "torso_range")
# the statistics the generators are guided toward, in this order (the correction's vector). The
# torso is measured but left to the model: its sway carries much of the speech coupling
GUIDED_STATISTICS = PART_STATISTICS[:6]
# the part of each arm's speed in the speech rhythm's holds: the correction keeps its share of
# the speed, so a style scales the pauses' calm with the speech
PAUSE_STATISTICS = ("right_pause_speed", "left_pause_speed")
# the summary a user sees and the evaluation scores
SUMMARY_STATISTICS = ("height", "speed", "range", "balance")
# below this mean wrist speed (arm lengths / s) for both hands, balance is 0: nothing moves
BALANCE_FLOOR = 0.05
# a target may ask for calm motion but not for none: speed and range targets keep this fraction
# of the plain output's value (a frozen arm is a failure of the model, not a style)
CALM_FLOOR = 0.15
# the speech rhythm's hold is on where its gain is below this (a pause, a quiet aside) or its clock
# lags a frame or more (the catch-up after a pause), ramped over HOLD_RAMP_S (PAUSE_STATISTICS)
HOLD_GAIN = 0.7
HOLD_RAMP_S = 0.4
# the head, which the model skeleton lacks: a sphere on the hips->chest line HEAD_ABOVE_CHEST torso lengths
# above the chest (ZEGGS: mid-head), that forearm and hand keep HEAD_CLEARANCE from (head radius + forearm)
HEAD_ABOVE_CHEST = 0.83
HEAD_CLEARANCE = 0.36
# the correction folds no elbow past FOLD_KNEE_DEG further than the sequence it starts from did: a
# hand raised by folding the elbow through itself is no style (core.rig.guard would hold the elbow
# folded, then let go of it within a frame)
FOLD_KNEE_DEG = 160.0
# what the correction keeps at zero (head_clearance, elbow_fold), weighted far above the style's statistics
BODY_STATISTICS = ("right_clearance", "left_clearance", "right_fold", "left_fold")
BODY_WEIGHT = 30.0
# the correction's fallback steps (StyleCorrection.apply): damping x 1, then 100 and 10,000, so that
# a hand far from the target height still gets there
DAMPINGS = (1.0, 1e2, 1e4)
# the styled output's jerk budget (core.pipeline.style_guidance): an arm's wrist jerk may grow to this
# multiple of the plain output's, and a faster reference is followed as far as that allows
STYLE_JERK_LIMIT = 2.0


# --------------------------------------------------------------------------------------------
# statistics (torch, differentiable)
# --------------------------------------------------------------------------------------------
class BodyParts:
    """Joint indices and segment lengths of the parts on one skeleton."""

    def __init__(self, skeleton):
        names = list(skeleton.names)
        missing = [n for n in (*TORSO, *ARMS["right"], *ARMS["left"]) if n not in names]
        if missing:
            raise GestureError(f"style statistics need the model skeleton's joints; missing "
                               f"{', '.join(missing)}: retarget the motion onto the model skeleton first")
        rest, _ = skeleton.rest_globals()
        rest = rest[0]
        self.arms = {}
        for side, (shoulder, wrist) in ARMS.items():
            s, w = names.index(shoulder), names.index(wrist)
            # arm length along the chain (not the straight distance, which depends on the rest pose)
            length, j = 0.0, w
            while j != s:
                length += float(np.linalg.norm(skeleton.offsets[j]))
                j = int(skeleton.parents[j])
            self.arms[side] = (s, w, length)
        self.hips, self.chest = names.index(TORSO[0]), names.index(TORSO[1])
        self.torso_length = float(np.linalg.norm(rest[self.chest] - rest[self.hips]))
        # the joints whose rotations move each part's tip relative to its base
        self.chains = {"right": self._chain(skeleton, *self.arms["right"][:2]),
                       "left": self._chain(skeleton, *self.arms["left"][:2]),
                       "torso": self._chain(skeleton, self.hips, self.chest)}

    @staticmethod
    def _chain(skeleton, base: int, tip: int) -> list:
        chain, j = [], int(skeleton.parents[tip])
        while j != base:
            chain.append(j)
            j = int(skeleton.parents[j])
        return [base] + chain[::-1]


def part_statistics(positions, fps: float, parts: BodyParts, pause=None) -> dict:
    """Per-part statistics of joint positions (..., T, J, 3) -> {name: (...) array}. Written with
    the operations numpy arrays and torch tensors share, so the same lines give the reported
    numbers (numpy: no torch needed, e.g. in Blender's Python) and the guidance loss (torch).
    pause: (T,) 0..1 weights of the frames in speech pauses; with them each arm also has its
    `{side}_pause_speed`, the part of its mean speed that lies in the pauses."""
    out = {}

    def moving(track, length):
        rel = track / length
        step = rel[..., 1:, :] - rel[..., :-1, :]
        # the tiny offset keeps the gradient of a frame without motion finite
        speed = ((step * step).sum(-1) + 1e-30) ** 0.5
        centred = rel - rel.mean(-2)[..., None, :]
        spread = ((centred * centred).mean(-2).sum(-1) + 1e-12) ** 0.5
        return rel, speed, spread

    for side, (s, w, length) in parts.arms.items():
        rel, speed, spread = moving(positions[..., w, :] - positions[..., s, :], length)
        out[f"{side}_height"] = rel[..., 1].mean(-1)
        out[f"{side}_speed"] = speed.mean(-1) * fps
        out[f"{side}_range"] = spread
        if pause is not None:   # a speed sample lies between two frames
            out[f"{side}_pause_speed"] = (speed * (pause[1:] + pause[:-1]) / 2).mean(-1) * fps
    _, speed, out["torso_range"] = moving(
        positions[..., parts.chest, :] - positions[..., parts.hips, :], parts.torso_length)
    out["torso_speed"] = speed.mean(-1) * fps
    return out


def head_centre(positions, parts: BodyParts):
    """(..., T, 3) where the head is (the model skeleton has none): HEAD_ABOVE_CHEST torso lengths
    above the chest on the hips->chest line. numpy or torch."""
    hips, chest = positions[..., parts.hips, :], positions[..., parts.chest, :]
    return chest + HEAD_ABOVE_CHEST * (chest - hips)


def head_clearance(positions, parts: BodyParts) -> dict:
    """{side}_clearance: how far each forearm (elbow to wrist) reaches into the head's sphere
    (HEAD_ABOVE_CHEST, HEAD_CLEARANCE), root mean square over the frames, in arm lengths; 0 for an
    arm that stays clear. numpy or torch, as part_statistics."""
    head = head_centre(positions, parts)
    reach = HEAD_CLEARANCE * parts.torso_length
    out = {}
    for side, (_s, w, length) in parts.arms.items():
        elbow, wrist = positions[..., parts.chains[side][-1], :], positions[..., w, :]
        along, to_head = wrist - elbow, head - elbow
        t = (to_head * along).sum(-1) / ((along * along).sum(-1) + 1e-12)
        t = (abs(t) - abs(t - 1) + 1) / 2                      # clipped to the segment, in either library
        gap = to_head - t[..., None] * along
        inside = reach - ((gap * gap).sum(-1) + 1e-12) ** 0.5
        inside = (inside + abs(inside)) / 2                     # only where the forearm is in the sphere
        out[f"{side}_clearance"] = ((inside * inside).mean(-1) + 1e-12) ** 0.5 / length
    return out


def elbow_fold(positions, parts: BodyParts) -> dict:
    """{side}_fold: how far each elbow folds past FOLD_KNEE_DEG, as the cosine of its flexion below
    the knee's; the root of its sum of squares over the frames, so that a few frames weigh as much
    in a long take as in a short one (a mean let elbows fold to 172 degrees); 0 where the elbow
    stays below it. numpy or torch, as part_statistics."""
    knee = float(np.cos(np.radians(FOLD_KNEE_DEG)))
    out = {}
    for side, (s, w, _length) in parts.arms.items():
        elbow = positions[..., parts.chains[side][-1], :]
        upper, lower = elbow - positions[..., s, :], positions[..., w, :] - elbow
        cosine = (upper * lower).sum(-1) / (((upper * upper).sum(-1) * (lower * lower).sum(-1)) ** 0.5 + 1e-12)
        past = knee - cosine
        past = (past + abs(past)) / 2
        out[f"{side}_fold"] = ((past * past).sum(-1) + 1e-12) ** 0.5
    return out


def arm_jerk(positions, fps: float, parts: BodyParts) -> dict:
    """{side: (...)} mean magnitude of the third time derivative of the wrist relative to the
    shoulder (arm lengths / s^3) of positions (..., T, J, 3), numpy or torch."""
    out = {}
    for side, (s, w, length) in parts.arms.items():
        rel = (positions[..., w, :] - positions[..., s, :]) / length
        third = rel[..., 3:, :] - 3 * rel[..., 2:-1, :] + 3 * rel[..., 1:-2, :] - rel[..., :-3, :]
        out[side] = (((third * third).sum(-1) + 1e-30) ** 0.5).mean(-1) * fps ** 3
    return out


def summary_statistics(part: dict) -> dict:
    """The four user-facing numbers from the per-part ones (tensors or floats)."""
    right, left = part["right_speed"], part["left_speed"]
    total = right + left
    if hasattr(total, "clamp_min"):
        balance = (right - left) / total.clamp_min(2 * BALANCE_FLOOR)
    else:
        balance = (right - left) / max(total, 2 * BALANCE_FLOOR)
    return {"height": (part["right_height"] + part["left_height"]) / 2, "speed": total / 2,
            "range": (part["right_range"] + part["left_range"]) / 2, "balance": balance}


def style_statistics(motion) -> dict:
    """Per-part and summary statistics (floats) of a Motion on the model skeleton (any length of
    two frames or more; a motion that does not move has zero speed and range, which is valid).
    numpy only."""
    from ..motion.skeleton import fk

    if motion.num_frames < 2:
        raise GestureError("style statistics need a motion of at least two frames")
    part = part_statistics(fk(motion)[0], motion.fps, BodyParts(motion.skeleton))
    values = {k: float(v) for k, v in part.items()}
    values.update({k: float(v) for k, v in summary_statistics(values).items()})
    return values


def check_reference(motion) -> None:
    if motion.duration < MIN_REFERENCE_SECONDS - 1e-9:
        raise GestureError(f"the style reference is {motion.duration:.2f} s long; use at least "
                           f"{MIN_REFERENCE_SECONDS:g} s of motion")


def reference_statistics(style, skeleton, fps: float) -> dict:
    """Statistics of a reference Motion on any skeleton core.rig.retarget knows (mapped onto the
    model skeleton first, with the automatic mapping) at the model rate. numpy only."""
    from ..rig.retarget import retarget_motion

    if list(style.skeleton.names) != list(skeleton.names):
        style = retarget_motion(style, skeleton)
    if abs(style.fps - fps) > 1e-6:
        style = style.resample(fps)
    check_reference(style)
    return style_statistics(style)


def target_values(plain, reference: dict, strength: float) -> np.ndarray:
    """Targets (..., K) (GUIDED_STATISTICS order) for takes whose own statistics are `plain`
    (..., K): plain + strength * (reference - plain); speed and range keep at least CALM_FLOOR of
    the plain value."""
    plain = np.asarray(plain, dtype=np.float64)
    ref = np.array([reference[n] for n in GUIDED_STATISTICS])
    target = plain + float(strength) * (ref - plain)
    moving = np.array([not n.endswith("height") for n in GUIDED_STATISTICS])
    return np.where(moving, np.maximum(target, CALM_FLOOR * plain), target)


def expected_statistics(plain: dict, reference: dict, strength: float) -> dict:
    """The summary statistics the guidance aims at for a take whose plain output measured `plain`
    (what the panel shows as the current settings' target)."""
    target = target_values([plain[n] for n in GUIDED_STATISTICS], reference, strength)
    return summary_statistics(dict(zip(GUIDED_STATISTICS, (float(v) for v in target))))


def style_targets(plain, reference: dict, strength: float):
    """target_values for a (B, K) tensor of plain statistics, as a tensor of its dtype."""
    import torch

    return torch.as_tensor(target_values(plain.detach().cpu().numpy(), reference, strength), dtype=plain.dtype)


def statistic_vector(stats: dict, names=GUIDED_STATISTICS):
    """{name: (B,) tensor} -> (B, K) in the order of names."""
    import torch

    return torch.stack([stats[n] for n in names], -1)


# --------------------------------------------------------------------------------------------
# normalised pose vectors -> joint positions (torch), what the models output
# --------------------------------------------------------------------------------------------
class PoseDecoder:
    """Differentiable PoseEncoding.decode up to joint positions (root at the origin: every
    statistic is relative to a joint, so root travel does not matter).

    channels: indices of the encoding's kept channels that the model's vectors hold (the flow
    drops constant ones and fills them from `fill`, a full normalised vector); None = all."""

    def __init__(self, encoding, fps: float, channels=None, fill=None, smoothing_frames: float = 0.0, rhythm=None,
                 smoothed=None):
        import torch

        with torch.inference_mode(False):   # constants that autograd may save (the correction)
            self._init(encoding, fps, channels, fill, smoothing_frames, rhythm, smoothed)

    def _init(self, encoding, fps, channels, fill, smoothing_frames, rhythm, smoothed=None):
        import torch

        from ..models.representation import ROOT_CHANNELS

        self.encoding, self.fps = encoding, float(fps)
        self.skeleton = encoding.skeleton
        self.parts = BodyParts(self.skeleton)
        mask = np.asarray(encoding.mask, dtype=bool)
        self.kept = torch.as_tensor(np.nonzero(mask)[0])
        self.mean = torch.as_tensor(encoding.mean, dtype=torch.float64)
        self.std = torch.as_tensor(encoding.std, dtype=torch.float64)
        self.channels = None if channels is None else torch.as_tensor(list(channels))
        self.fill = None if fill is None else torch.as_tensor(np.asarray(fill), dtype=torch.float64)
        reference = encoding._reference()
        self.reference = torch.as_tensor(reference, dtype=torch.float64)
        self.root_channels = ROOT_CHANNELS
        self.smoothing_frames = float(smoothing_frames)
        self.kernel = gaussian_kernel(self.smoothing_frames) if self.smoothing_frames > 0 else None
        self.smoothed = None   # the channels the smoothing covers (shaping.smooth's), as a mask
        if smoothed is not None:
            self.smoothed = torch.zeros(len(self.kept) if channels is None else len(channels), dtype=torch.bool)
            self.smoothed[list(smoothed)] = True
        # the speech rhythm after the smoothing (core.pipeline.rhythm.apply_rhythm, the same linear map)
        self.gain = None if rhythm is None else torch.as_tensor(np.asarray(rhythm.gain), dtype=torch.float64)
        self.clock = None
        if rhythm is not None:
            from .rhythm import SLOW_S
            self.slow_kernel = gaussian_kernel(SLOW_S * self.fps)
            if rhythm.clock is not None:   # core.pipeline.rhythm.read_at's linear interpolation
                clock = torch.as_tensor(rhythm.clock, dtype=torch.float64)
                lower = clock.floor().long().clamp(max=len(clock) - 1)
                self.clock = (lower, (lower + 1).clamp(max=len(clock) - 1), (clock - lower)[:, None])

    def smooth(self, x):
        import torch

        if self.kernel is not None:
            x = smooth_time(x, self.kernel) if self.smoothed is None else torch.where(
                self.smoothed, smooth_time(x, self.kernel), x)
        if self.gain is not None:
            slow = smooth_time(x, self.slow_kernel)
            held = slow
            if self.clock is not None:
                lower, upper, weight = self.clock
                held = slow[:, lower] * (1.0 - weight) + slow[:, upper] * weight
            x = held + self.gain[:, None] * (x - slow)
        return x

    def part_channels(self, part: str, joints: int | None = None) -> list:
        """Indices into the model's pose vectors of the rotation channels of a part's chain (its
        first `joints` joints; None: all)."""
        full = [self.root_channels + 3 * j + a for j in self.parts.chains[part][:joints] for a in range(3)]
        kept = list(self.kept.tolist())
        model = kept if self.channels is None else [kept[i] for i in self.channels.tolist()]
        return [model.index(i) for i in full if i in model]

    def positions(self, x):
        """x (B, T, C) normalised -> (B, T, J, 3) joint positions (float64)."""
        import torch

        from ..motion import rotations as rot
        from ..motion.skeleton import fk_torch

        x = self.smooth(x.to(torch.float64))
        if self.channels is not None:
            full = self.fill.expand(*x.shape[:-1], -1).clone()
            full[..., self.channels] = x
            x = full
        raw = self.mean.expand(*x.shape[:-1], -1).clone()
        raw[..., self.kept] = x * self.std[self.kept] + self.mean[self.kept]
        relative = raw[..., self.root_channels:].reshape(*x.shape[:-1], self.skeleton.num_joints, 3)
        absolute = rot.quat_mul_torch(self.reference.expand(*relative.shape[:-1], 4),
                                      rot.expmap_to_quat_torch(relative))
        root = torch.zeros(*x.shape[:-1], 3, dtype=torch.float64)
        return fk_torch(self.skeleton, rot.quat_to_expmap_torch(absolute), root)

    def statistics(self, x, pause=None) -> dict:
        return part_statistics(self.positions(x), self.fps, self.parts, pause)


def gaussian_kernel(sigma: float):
    import torch

    radius = max(1, int(math.ceil(4 * sigma)))
    t = torch.arange(-radius, radius + 1, dtype=torch.float64)
    kernel = torch.exp(-0.5 * (t / sigma) ** 2)
    return kernel / kernel.sum()


def smooth_time(x, kernel):
    """Gaussian filter over time of (B, T, C), edges held (scipy's mode="nearest")."""
    import torch
    from torch.nn import functional as F

    radius = (kernel.shape[0] - 1) // 2
    channels = x.shape[-1]
    y = x.transpose(1, 2).reshape(-1, 1, x.shape[1])
    y = F.pad(y, (radius, radius), mode="replicate")
    y = F.conv1d(y, kernel.to(x.dtype)[None, None])
    return y.reshape(x.shape[0], channels, -1).transpose(1, 2)


# --------------------------------------------------------------------------------------------
# the correction: the smallest smooth change of a pose sequence that reaches target statistics
# --------------------------------------------------------------------------------------------
class StyleCorrection:
    """One Gauss-Newton step on the statistic vector s(x) (GUIDED_STATISTICS) of each take:

        delta = B c,  (J B + damping) c = target - s(x)

    J is the Jacobian of the statistics with respect to the normalised poses, B one direction of
    change per statistic, per arm, on the generator's finished sequence: one frequency band per
    statistic so that the model's own movement, with its timing, is scaled and nothing faster is
    added:
                height  a constant pose offset at the shoulder (the time mean of the height
                        gradient there): the arm sits higher or lower and moves as before (a
                        constant bend at the elbow as well folded its gestures through it);
                speed   the gestures outside the speech rhythm's holds (rhythm_holds: its
                        pauses and quiet asides, and the posture's catch-up after a pause),
                        the band between `gesture_low_s` and the rhythm's slow component
                        (core.pipeline.rhythm.SLOW_S);
        pause speed     (PAUSE_STATISTICS, with a rhythm) the gestures and the slow drift inside
                        the holds, aimed at the target speed times the share of the arm's speed
                        that lay in the holds before: a faster or calmer style is as much faster
                        or calmer in the pauses and the pause/speech proportion stays the
                        model's;
                range   the slow drift around a `drift_anchor_s` local mean outside the holds.
                What is faster than `gesture_low_s` (the model's residual jitter) is left as it
                is: scaling it too would multiply jitter and jerk.
    Kept at zero with them (BODY_STATISTICS, each moved along its own smoothed gradient): the
    forearm in the head (head_clearance), and elbow folds past FOLD_KNEE_DEG beyond what the
    starting sequence had (elbow_fold).

    jerk_limit  (apply) the smoothness budget: an arm whose wrist jerk exceeds
                jerk_limit x that of the sequence apply() starts from has its speed target
                lowered to what that jerk allows (jerk grows with speed at a given shape), so a
                reference faster than the model's strokes can carry is followed as far as it
                stays smooth.
    """

    def __init__(self, decoder: PoseDecoder, target, gesture_low_s: float = 0.125, drift_anchor_s: float = 1.5,
                 damping: float = 1e-3):
        import torch

        from .rhythm import SLOW_S

        self.decoder = decoder
        self.target = target                      # (B, K) from style_targets
        with torch.inference_mode(False):
            fps = decoder.fps
            self.band_kernels = [gaussian_kernel(s * fps) for s in (gesture_low_s, SLOW_S, drift_anchor_s)]
            self.hold = rhythm_holds(decoder)
        # with a rhythm that holds, each arm's speed in the pauses is a statistic of its own
        self.pause = self.hold if bool((self.hold > 0).any()) else None
        self.names = GUIDED_STATISTICS + (PAUSE_STATISTICS if self.pause is not None else ()) + BODY_STATISTICS
        self.pause_share = None                   # (B, 2) set by apply() from its starting sequence
        self.allowance = None                     # elbow_fold of apply()'s starting sequence
        self.damping = damping

    def values(self, x):
        """(B, K') the statistics the correction solves for: GUIDED_STATISTICS, PAUSE_STATISTICS
        (with a rhythm), BODY_STATISTICS."""
        positions = self.decoder.positions(x)
        stats = part_statistics(positions, self.decoder.fps, self.decoder.parts, self.pause)
        # weighted far above the style's statistics: a forearm in the head is never a style
        body = head_clearance(positions, self.decoder.parts)
        for name, fold in elbow_fold(positions, self.decoder.parts).items():   # only what the start lacked
            past = fold - self.allowance[name] if self.allowance is not None else fold
            body[name] = (past + abs(past)) / 2
        stats.update({k: BODY_WEIGHT * v for k, v in body.items()})
        return statistic_vector(stats, self.names)

    def full_target(self):
        """self.target with the pause speeds' targets: each arm's target speed times the share of
        its speed that the starting sequence had in the pauses (the pause/speech proportion stays)."""
        import torch

        clear = torch.zeros(len(self.target), len(BODY_STATISTICS), dtype=self.target.dtype)
        if self.pause is None:
            return torch.cat([self.target, clear], -1)
        speeds = self.target[:, [GUIDED_STATISTICS.index(f"{side}_speed") for side in ARMS]]
        return torch.cat([self.target, speeds * self.pause_share, clear], -1)

    def delta(self, x, dampings=(1.0,)) -> list:
        """x (B, T, C) -> the change (B, T, C) (float64), one linearised step, for each of
        `dampings` (multiples of self.damping)."""
        import torch

        with torch.enable_grad(), torch.inference_mode(False):
            x = x.detach().clone().to(torch.float64).requires_grad_(True)
            values = self.values(x)                                             # (B, K)
            rows = []
            for k in range(len(self.names)):
                grad, = torch.autograd.grad(values[:, k].sum(), x, retain_graph=k + 1 < len(self.names))
                rows.append(grad)
        jac = torch.stack(rows, 1)                                              # (B, K, T, C)
        k = jac.shape[1]
        residual = self.full_target() - values.detach()                         # (B, K)
        basis = self.basis(x.detach(), jac)
        system = torch.einsum("bktc,bltc->bkl", jac, basis)
        scale = system.diagonal(dim1=1, dim2=2).abs().mean(-1).clamp_min(1e-12)[:, None, None]
        steps = []
        for damping in dampings:
            damped = system + damping * self.damping * scale * torch.eye(k, dtype=system.dtype)
            weights = torch.linalg.solve(damped, residual[..., None])[..., 0]    # (B, K)
            steps.append(torch.einsum("bk,bktc->btc", weights, basis))
        return steps

    def basis(self, x, jac):
        """(B, K, T, C) directions of change, one per statistic."""
        import torch

        b, k, t, c = jac.shape
        low, slow, anchor = (smooth_time(x, kernel) for kernel in self.band_kernels)
        gestures, drift = low - slow, slow - anchor
        hold = self.hold[None, :, None]
        columns = []
        for i, name in enumerate(self.names):
            part, stat = name.split("_", 1)
            mask = torch.zeros(c, dtype=x.dtype)
            mask[self.decoder.part_channels(part)] = 1.0
            if stat == "height":   # at the shoulder: a constant bend added at the elbow folds its gestures through it
                shoulder = torch.zeros(c, dtype=x.dtype)
                shoulder[self.decoder.part_channels(part, 1)] = 1.0
                columns.append(jac[:, i].mean(1, keepdim=True).expand(-1, t, -1) * shoulder)
            elif stat == "speed":
                columns.append((1 - hold) * gestures * mask)
            elif stat == "pause_speed":
                columns.append(hold * (gestures + drift) * mask)
            elif stat in ("clearance", "fold"):   # out of the head, or unfolding, where needed, smoothly
                columns.append(smooth_time(jac[:, i], self.band_kernels[0]) * mask)
            else:
                columns.append((1 - hold) * drift * mask)
        return torch.stack(columns, 1)

    def error(self, x):
        """(B,) squared distance of each take's statistics to the target, relative to the target."""
        import torch

        values, target = self.values(x), self.full_target()
        return (((values - target) / (target.abs() + 0.1)) ** 2).sum(-1).to(torch.float64)

    def apply(self, x, iterations: int = 1, halvings: int = 4, jerk_limit: float | None = None):
        """`iterations` correction steps, each halved (per take) until it lowers the error: the
        statistics are far from linear over large changes (a raised arm, a doubled speed). Where
        no halving does, more damped steps are tried: where the speech's holds and speech overlap
        in long ramps (slow speech), their two speed directions are nearly parallel and the plain
        step overshoots in opposite directions along them.
        jerk_limit: the smoothness budget (class docstring)."""
        import torch

        y = x.to(torch.float64)
        self.allowance = elbow_fold(self.decoder.positions(y), self.decoder.parts)
        if self.pause is not None:
            stats = self.decoder.statistics(y, self.pause)
            self.pause_share = torch.stack([stats[f"{side}_pause_speed"] / stats[f"{side}_speed"].clamp_min(1e-12)
                                            for side in ARMS], -1)
        budget = None if jerk_limit is None else SpeedBudget(self, y, jerk_limit)
        error = self.error(y)
        for _ in range(iterations):
            step, *damped = self.delta(y, DAMPINGS)
            moved, done = y, torch.zeros(y.shape[0], dtype=torch.bool)
            for trial_step in [step / 2 ** i for i in range(halvings + 1)] + damped:
                trial = y + trial_step
                better = (self.error(trial) < error) & ~done   # each take: the first that improves
                moved = torch.where(better[:, None, None], trial, moved)
                done |= better
                if bool(done.all()):
                    break
            y = moved
            if budget is not None:
                budget.update(y)
            error = self.error(y)
        return y.to(x.dtype)


class SpeedBudget:
    """StyleCorrection.apply's jerk_limit: per arm, speed target = min(the style's target, the
    current speed x jerk_limit / (current wrist jerk / that of the starting sequence))."""

    def __init__(self, correction: StyleCorrection, x, limit: float):
        self.correction, self.limit = correction, float(limit)
        self.wanted = correction.target.clone()
        self.columns = {side: GUIDED_STATISTICS.index(f"{side}_speed") for side in ARMS}
        self.plain_jerk = self._measure(x)[1]

    def _measure(self, x):
        decoder = self.correction.decoder
        positions = decoder.positions(x)
        return part_statistics(positions, decoder.fps, decoder.parts), arm_jerk(positions, decoder.fps, decoder.parts)

    def update(self, x) -> None:
        import torch

        stats, jerks = self._measure(x)
        target = self.correction.target.clone()
        for side, column in self.columns.items():
            ratio = jerks[side] / self.plain_jerk[side].clamp_min(1e-12)
            allowed = stats[f"{side}_speed"] * self.limit / ratio.clamp_min(1e-12)
            target[:, column] = torch.minimum(self.wanted[:, column], allowed)
        self.correction.target = target


def rhythm_holds(decoder: PoseDecoder):
    """(T,) 0..1 where the speech rhythm holds: its gain below HOLD_GAIN (the gestures calmed in
    the pauses and on quiet asides) or its clock a frame or more behind (the posture held, then
    caught up as the next phrase begins), ramped over HOLD_RAMP_S; zeros without a rhythm."""
    import torch

    if decoder.gain is None:
        return torch.zeros(1, dtype=torch.float64)
    hold = (1 - decoder.gain / HOLD_GAIN).clamp(0.0, 1.0)
    if decoder.clock is not None:   # the posture read a frame or more behind its time
        lower, _, weight = decoder.clock
        lag = torch.arange(len(hold), dtype=torch.float64) - (lower + weight[:, 0])
        hold = torch.maximum(hold, lag.abs().clamp(0.0, 1.0))
    return smooth_time(hold[None, :, None], gaussian_kernel(HOLD_RAMP_S * decoder.fps))[0, :, 0]
