"""Rotations and quaternion maths, the one home of both: numpy on scipy's Rotation (quaternions
xyzw); torch versions (`*_torch`) for training.

Euler orders are BVH channel orders: order "ZYX" means the channels are (z, y, x) and the local
rotation is R = Rz @ Ry @ Rx (scipy's intrinsic upper-case convention). Euler modes are Blender's
rotation modes, the same six names: mode "XYZ" applies x first, R = Rz @ Ry @ Rx (scipy's
extrinsic "xyz", order "ZYX" above), and its angles are always (x, y, z).
The conversions accept any leading batch shape; the Euler-mode functions take (T, 3) / (T, 4).
Functions marked "numpy only" need no scipy: Blender's main thread uses them (the keyframe curves).
"""
import math
import warnings

import numpy as np

EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
EULER_MODES = EULER_ORDERS   # Blender's rotation modes have the same names (the mode convention above)


def _scipy_rotation():
    """scipy's Rotation, imported on first use: Blender's main thread imports this module with the
    add-on, and a stock Blender has no scipy (where it has, loading it would slow every start)."""
    from scipy.spatial.transform import Rotation

    return Rotation


def _flat(array, width):
    array = np.asarray(array, dtype=np.float64)
    return array.reshape(-1, *width), array.shape[: array.ndim - len(width)]


def _check_order(order):
    order = order.upper()
    if order not in EULER_ORDERS:
        raise ValueError(f"euler order {order!r} is not one of {EULER_ORDERS}")
    return order


# --- numpy: conversions ---------------------------------------------------------------------

def euler_to_quat(angles, order="ZYX", degrees=True):
    """angles (..., 3) in channel order -> (..., 4) xyzw: the product of the three axis rotations
    (same result as scipy's intrinsic from_euler, which is several times slower on BVH-sized data)."""
    order = _check_order(order)
    angles = np.asarray(angles, dtype=np.float64)
    half = 0.5 * (np.radians(angles) if degrees else angles)
    result = None
    for i, axis in enumerate(order):
        q = np.zeros(angles.shape[:-1] + (4,))
        q[..., "XYZ".index(axis)] = np.sin(half[..., i])
        q[..., 3] = np.cos(half[..., i])
        result = q if result is None else quat_mul(result, q)
    return result


def quat_to_euler(q, order="ZYX", degrees=True):
    """(..., 4) xyzw -> (..., 3) angles in channel order (gimbal lock resolved by scipy)."""
    flat, batch = _flat(q, (4,))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "Gimbal lock detected": the result is still a valid euler triple
        angles = _scipy_rotation().from_quat(flat).as_euler(_check_order(order), degrees=degrees)
    return angles.reshape(*batch, 3)


def euler_to_matrix(angles, order="ZYX", degrees=True):
    flat, batch = _flat(angles, (3,))
    return _scipy_rotation().from_euler(_check_order(order), flat, degrees=degrees).as_matrix().reshape(*batch, 3, 3)


def quat_to_matrix(q):
    flat, batch = _flat(q, (4,))
    return _scipy_rotation().from_quat(flat).as_matrix().reshape(*batch, 3, 3)


def matrix_to_quat(m):
    flat, batch = _flat(m, (3, 3))
    return _scipy_rotation().from_matrix(flat).as_quat().reshape(*batch, 4)


def expmap_to_quat(r):
    flat, batch = _flat(r, (3,))
    return _scipy_rotation().from_rotvec(flat).as_quat().reshape(*batch, 4)


def quat_to_expmap(q):
    """Shortest exp-map (angle in [0, pi]); use quat_to_expmap_continuous for time series."""
    flat, batch = _flat(q, (4,))
    return _scipy_rotation().from_quat(flat).as_rotvec().reshape(*batch, 3)


def expmap_to_matrix(r):
    flat, batch = _flat(r, (3,))
    return _scipy_rotation().from_rotvec(flat).as_matrix().reshape(*batch, 3, 3)


# --- numpy: algebra -------------------------------------------------------------------------

def quat_normalize(q):
    q = np.asarray(q, dtype=np.float64)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _hamilton(a, b):
    """Components (x, y, z, w) of the Hamilton product a * b, from components of a and of b
    (numpy arrays or torch tensors)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


# quaternions per block of the element-wise work on long arrays below: its temporaries then stay
# in the CPU's cache (on (T, joints) arrays of a minute of motion, products take less than half the time)
_CACHE_BLOCK = 8192


def quat_mul(a, b):
    """Hamilton product a * b (apply b first, then a), xyzw, broadcasting."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if max(a.size, b.size) <= 4 * _CACHE_BLOCK or min(a.ndim, b.ndim) < 2:
        return np.stack(_hamilton(_components(a), _components(b)), axis=-1)
    # blocks along the first axis, each with the same arithmetic
    shape = np.broadcast_shapes(a.shape, b.shape)
    a, b = np.broadcast_to(a, shape), np.broadcast_to(b, shape)
    out = np.empty(shape)
    rows = max(1, _CACHE_BLOCK // int(np.prod(shape[1:-1])))
    for begin in range(0, shape[0], rows):
        block = slice(begin, begin + rows)
        for k, part in enumerate(_hamilton(_components(a[block]), _components(b[block]))):
            out[block, ..., k] = part
    return out


def quat_sandwich(a, q, b):
    """a * q * b for constants a, b (J, 4) and series q (T, J, 4): q -> a q b is linear, one 4 x 4
    map per joint, so one pass over the series instead of two products (element-wise, in blocks
    of frames as quat_mul; no einsum, whose summation loops may differ with the memory layout)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    basis = np.eye(4)
    maps = np.stack([quat_mul(a, quat_mul(np.broadcast_to(basis[c], a.shape), b)) for c in range(4)], axis=-1)
    out = np.empty(q.shape)
    rows = max(1, _CACHE_BLOCK // max(1, int(np.prod(q.shape[1:-1]))))
    for begin in range(0, len(q), rows):
        block = slice(begin, begin + rows)
        q0, q1, q2, q3 = _components(q[block])
        for k in range(4):
            m = maps[..., k, :]
            out[block, ..., k] = m[..., 0] * q0 + m[..., 1] * q1 + m[..., 2] * q2 + m[..., 3] * q3
    return out


def _components(x):
    """The last axis's entries as separate arrays (a view each; faster than np.moveaxis on the
    small arrays of per-joint work)."""
    return tuple(x[..., k] for k in range(x.shape[-1]))


def _cross(a, b):
    """np.cross of (..., 3) arrays, the same arithmetic without its axis handling."""
    ax, ay, az = _components(a)
    bx, by, bz = _components(b)
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def quat_inv(q):
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def quat_apply(q, v):
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4), broadcasting."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    xyz = q[..., :3]
    w = q[..., 3:]
    t = 2.0 * _cross(xyz, v)
    return v + w * t + _cross(xyz, t)


def quat_continuity(q, axis=0):
    """Flip signs along `axis` so that consecutive quaternions have a non-negative dot product."""
    q = np.array(q, dtype=np.float64, copy=True)
    q = np.moveaxis(q, axis, 0)
    if q.shape[0] > 1:
        a, b = _components(q[1:]), _components(q[:-1])
        dots = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
        flipped = dots < 0
        if flipped.any():   # (series of continuous exp-maps never flip)
            # cumulative parity of flips: a flip at step t carries over to every later frame
            flips = np.cumsum(flipped, axis=0) % 2
            q[1:] *= (1.0 - 2.0 * flips)[..., None]
    return np.moveaxis(q, 0, axis)


# Cephes' arctangent (S. L. Moshier): range reduction to |u| <= tan(pi / 8) and a rational
# approximation, within about 1.5 ulp of the exact value
_ATAN_P = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
           -1.228866684490136173410e2, -6.485021904942025371773e1)
_ATAN_Q = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
           4.853903996359136964868e2, 1.945506571482613964425e2)
_TAN_3PI_8 = 2.41421356237309504880
_HALF_PI_LOW = 6.123233995736765886130e-17   # pi / 2 - float64(pi / 2)


def _atan2_nonnegative(y, x):
    """arctan2(y, x) for y, x >= 0 (0 where both are), in [0, pi / 2], with nothing but +, -, *
    and / (correctly rounded in every loop numpy may run, so the bits never depend on the memory
    layout) in about half the time of the long-double arctangent that served that purpose."""
    p0, p1, p2, p3, p4 = _ATAN_P
    q0, q1, q2, q3, q4 = _ATAN_Q
    with np.errstate(divide="ignore", invalid="ignore"):
        t = y / x
        large = t > _TAN_3PI_8                     # atan(t) = pi / 2 - atan(x / y)
        middle = ~large & (t > 0.66)               # atan(t) = pi / 4 + atan((t - 1) / (t + 1))
        u = np.where(large, -(x / y), np.where(middle, (t - 1.0) / (t + 1.0), t))
    z = u * u
    r = u * (z * ((((p0 * z + p1) * z + p2) * z + p3) * z + p4)
             / (((((z + q0) * z + q1) * z + q2) * z + q3) * z + q4)) + u
    angle = np.where(large, np.pi / 2 + (r + _HALF_PI_LOW), np.where(middle, np.pi / 4 + (r + 0.5 * _HALF_PI_LOW), r))
    return np.where(y > 0, angle, 0.0)


def quat_log_unsigned(q):
    """exp-map of q keeping its sign: angle = 2 atan2(|v|, w) in [0, 2 pi]. Continuous when q is.
    The arctangent is `_atan2_nonnegative`: numpy's float64 arctan2 has SIMD and scalar loops that
    differ in the last bit, and which one runs has varied for the same values (once with their
    memory alignment, once between the first call in a process and later ones), but generation
    must repeat bit for bit."""
    flat, batch = _flat(q, (4,))
    out = np.empty((len(flat), 3))
    for begin in range(0, len(flat), _CACHE_BLOCK):   # element-wise: in cache-sized blocks
        v, w = flat[begin:begin + _CACHE_BLOCK, :3], flat[begin:begin + _CACHE_BLOCK, 3]
        s = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])
        # the angle of the shorter of q and -q, in [0, pi]; -q turns by 2 pi minus it
        shorter = 2.0 * _atan2_nonnegative(s, np.abs(w))
        angle = np.where(w < 0, 2 * np.pi - shorter, shorter)
        # near the identity (either sign) angle / |v| has the limit 2 / w
        near = shorter < 1e-8
        scale = np.where(near, 2.0 / np.where(np.abs(w) < 1e-12, 1.0, w), angle / np.where(near, 1.0, s))
        out[begin:begin + _CACHE_BLOCK] = v * scale[:, None]
    return out.reshape(*batch, 3)


# frames per block in the time-series conversions below: their temporaries stay a few MB for
# any length (a 3-hour take would otherwise need several copies of the whole array at once)
_BLOCK_FRAMES = 8192


def _unwrap_quats(q, axis=0):
    """Exp-maps of quaternion series along `axis`, with multiples of 2 pi added along each rotation
    axis so that consecutive exp-maps are nearest."""
    q = np.moveaxis(np.asarray(q, dtype=np.float64), axis, 0)
    frames = q.shape[0]
    if frames < 2:
        return np.moveaxis(quat_to_expmap(q), 0, axis)
    shape = q.shape[:-1] + (3,)
    source = q.reshape(frames, -1, 4)
    flat = np.empty((frames, source.shape[1], 3))
    # fast path: sign-continuous quaternions and their unsigned log are continuous except where a
    # joint's angle passes 2 pi; only those joints need the sequential search below. In blocks of
    # frames; the last quaternion of a block carries the sign into the next one.
    previous = np.where(source[0, :, 3:] < 0, -source[0], source[0])  # the first frame: shortest angle
    for begin in range(0, frames, _BLOCK_FRAMES):
        block = quat_continuity(np.concatenate([previous[None], source[begin:begin + _BLOCK_FRAMES]]), axis=0)[1:]
        previous = block[-1]
        flat[begin:begin + _BLOCK_FRAMES] = quat_log_unsigned(block)
    jumps = np.zeros((frames - 1, flat.shape[1]), dtype=bool)
    for begin in range(0, frames - 1, _BLOCK_FRAMES):
        stop = min(begin + _BLOCK_FRAMES, frames - 1)
        x, y, z = _components(flat[begin + 1:stop + 1] - flat[begin:stop])
        jumps[begin:stop] = x * x + y * y + z * z > np.pi ** 2
    ks = np.arange(-3, 4, dtype=np.float64)
    for j in np.nonzero(jumps.any(axis=0))[0]:
        series = flat[:, j]
        angle = np.linalg.norm(series, axis=-1)
        for t in range(int(np.argmax(jumps[:, j])) + 1, frames):
            previous = series[t - 1]
            if angle[t] < 1e-8:  # near the identity the axis is arbitrary: use the previous one
                norm = np.linalg.norm(previous)
                direction = previous / norm if norm > 1e-8 else np.zeros(3)
            else:
                direction = series[t] / angle[t]
            # the same rotation: (theta + 2 pi k) along the axis
            # (negative k covers the flipped axis: (theta - 2 pi) a = (2 pi - theta) (-a))
            candidates = (angle[t] + 2 * np.pi * ks)[:, None] * direction
            series[t] = candidates[np.argmin(np.linalg.norm(candidates - previous, axis=-1))]
        flat[:, j] = series
    return np.moveaxis(flat.reshape(shape), 0, axis)


def quat_to_expmap_continuous(q, axis=0):
    """Exp-maps without 2 pi jumps along `axis` (time): angles may exceed pi where the motion does."""
    return _unwrap_quats(q, axis=axis)


def expmap_continuity(r, axis=0):
    """Re-express exp-maps along `axis` so they have no 2 pi jumps (same rotations)."""
    return _unwrap_quats(expmap_to_quat(r), axis=axis)


def rotation_between(v, u):
    """Minimal rotation (xyzw) taking direction v onto direction u (scalar maths: called once per
    mapped joint, where scipy's per-call overhead was most of the cost)."""
    v = v / (np.linalg.norm(v) + 1e-12)
    u = u / (np.linalg.norm(u) + 1e-12)
    axis = np.cross(v, u)
    s = float(np.linalg.norm(axis))
    c = float(np.clip(np.dot(v, u), -1.0, 1.0))
    if s < 1e-9:
        if c > 0:
            return np.array([0.0, 0.0, 0.0, 1.0])
        perpendicular = np.cross(v, [1.0, 0.0, 0.0])
        if np.linalg.norm(perpendicular) < 1e-6:
            perpendicular = np.cross(v, [0.0, 1.0, 0.0])
        return np.append(perpendicular / np.linalg.norm(perpendicular), 0.0)   # half a turn
    half = 0.5 * math.atan2(s, c)
    return np.append(axis / s * math.sin(half), math.cos(half))


def rotations_between(v, u):
    """rotation_between for arrays: (..., 4) minimal rotations taking directions v (..., 3) onto
    u (..., 3), for directions less than half a turn apart (the half-way quaternion
    [v x u, |v||u| + v.u], normalised)."""
    v, u = np.asarray(v, dtype=np.float64), np.asarray(u, dtype=np.float64)
    w = np.linalg.norm(v, axis=-1) * np.linalg.norm(u, axis=-1) + np.sum(v * u, axis=-1)
    q = np.concatenate([np.cross(v, u), w[..., None]], axis=-1)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def expmap_near(q, reference):
    """The exp-map (..., 3) of rotations q (..., 4) nearest to exp-maps `reference` (..., 3) among
    the rotation's equivalents (angle + 2 pi k about its axis): a small change of a frame keeps the
    motion's own branch, and so its continuity, without re-expressing the other frames."""
    r = quat_to_expmap(q)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    unit = r / np.maximum(angle, 1e-12)
    choices = np.stack([unit * (angle + 2 * np.pi * k) for k in (-1, 0, 1)])
    best = np.argmin(np.linalg.norm(choices - np.asarray(reference)[None], axis=-1), axis=0)
    return np.take_along_axis(choices, best[None, ..., None], axis=0)[0]


def heading_angle(q):
    """Yaw about +y of the rotated +z axis (radians, 0 = facing +z), for (..., 4) xyzw."""
    forward = quat_apply(q, np.array([0.0, 0.0, 1.0]))
    return np.arctan2(forward[..., 0], forward[..., 2])


def angle_between_quats(a, b):
    """Rotation angle (radians) of a^-1 b."""
    d = quat_mul(quat_inv(a), b)
    return 2.0 * np.arctan2(np.linalg.norm(d[..., :3], axis=-1), np.abs(d[..., 3]))


def angle_between_unit_quats(a, b):
    """Rotation angle (radians) between unit quaternions a and b from their dot product, 2 arccos
    |a . b| (numpy only, no product; coarser than angle_between_quats below about 1e-7 radians)."""
    dot = np.abs(np.sum(np.asarray(a) * np.asarray(b), axis=-1))
    return 2.0 * np.arccos(np.minimum(dot, 1.0))


def quat_to_expmap_numpy(q):
    """Shortest exp-maps (angle <= pi) of unit quaternions, as quat_to_expmap (numpy only)."""
    q = np.asarray(q, dtype=np.float64)
    q = np.where(q[..., 3:] < 0, -q, q)
    sine = np.linalg.norm(q[..., :3], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(sine, q[..., 3:])
    scale = np.where(sine > 1e-12, angle / np.maximum(sine, 1e-12), 2.0)
    return q[..., :3] * scale


STEADY_FRAMES = 3.0   # sigma (frames) of a folded swing's direction (soft_limit_swing, steady_axes)


def _steady_swing(axis, angle, norm):
    """A series of swings (axis (T, 3), angle (T,)) that stays on one side while it is folded
    past 90 degrees: near 180 the axis is undefined (taken from the nearest frame where it is
    not), and a swing that passes through 180 continues past it (angle 2 pi - a about the other
    axis: the same rotation) instead of flipping to the other side."""
    from scipy.ndimage import distance_transform_edt

    folded = angle > np.pi / 2
    defined = (norm > np.sin(np.radians(3.0))) | ~folded
    if defined.any() and not defined.all():
        axis = axis[distance_transform_edt(~defined, return_distances=False, return_indices=True)[0]]
    flips = np.zeros(len(angle), dtype=np.int64)
    flips[1:] = (folded[1:] & folded[:-1] & ((axis[1:] * axis[:-1]).sum(-1) < 0)).astype(np.int64)
    count = np.cumsum(flips)
    starts = np.flatnonzero(folded & ~np.concatenate([[False], folded[:-1]]))   # each folded run's first frame
    run_start = np.maximum.accumulate(np.where(np.isin(np.arange(len(angle)), starts), np.arange(len(angle)), 0))
    other = folded & ((count - count[run_start]) % 2 == 1)
    axis = np.where(other[:, None], -axis, axis)
    return axis, np.where(other, 2 * np.pi - angle, angle)


def soft_limit_swing(q, direction, limit_deg: float, knee_deg: float, steady_axes: bool = False):
    """(..., 4) rotations whose swing of `direction` ((3,), or (..., 3) one per rotation) — the angle
    between it and the rotated direction — is eased smoothly above `knee_deg` toward `limit_deg`, never reaching it (tanh:
    continuous in value and slope, so no pop); the twist about the direction is kept.
    steady_axes: q is a series over time (T, 4); where the swing nears 180 degrees its axis is
    undefined and would flip from frame to frame, so it is taken from the nearest frame where
    it is defined, a swing through 180 continues on its side, and near the limit the swing's
    direction is averaged over the frames around (a folding joint keeps folding the same way)."""
    q = np.asarray(q, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    d = np.broadcast_to(d / np.linalg.norm(d, axis=-1, keepdims=True), q.shape[:-1] + (3,))
    turned = quat_apply(q, d)
    angle = np.arccos(np.clip((turned * d).sum(-1), -1.0, 1.0))
    axis = np.cross(d, turned)
    norm = np.linalg.norm(axis, axis=-1, keepdims=True)
    axis = np.where(norm > 1e-12, axis / np.maximum(norm, 1e-12), 0.0)
    knee, room = np.radians(knee_deg), np.radians(limit_deg - knee_deg)
    steady = steady_axes and len(q) > 1
    if steady:
        axis, angle = _steady_swing(axis, angle, norm[:, 0])
    eased = np.where(angle > knee, knee + room * np.tanh((angle - knee) / room), angle)
    # q = swing(angle) * twist; the eased rotation is swing(eased) * twist
    twist = quat_mul(quat_inv(expmap_to_quat(axis * angle[..., None])), q)
    if steady:   # near the limit the swing's direction follows its neighbours' (no spin at the pole)
        from scipy.ndimage import gaussian_filter1d

        blend = np.clip((angle - knee) / room, 0.0, 1.0)[:, None]
        mean = gaussian_filter1d(axis, STEADY_FRAMES, axis=0, mode="nearest")
        mixed = axis + blend * (mean - axis)
        axis = mixed / np.maximum(np.linalg.norm(mixed, axis=-1, keepdims=True), 1e-12)
    return quat_mul(expmap_to_quat(axis * eased[..., None]), twist)


def quat_mean(q):
    """The mean rotation (4,) xyzw of quaternions (N, 4) (scipy's Rotation.mean)."""
    return _scipy_rotation().from_quat(q).mean().as_quat()


# --- numpy: Euler modes (Blender's rotation modes, angles x, y, z) ---------------------------

def _mode_axes(mode: str) -> list:
    """Axis indices (0 = x) in the order mode `mode` applies them: mode 'XYZ' applies x first."""
    return ["XYZ".index(a) for a in mode]


def euler_mode_components(angles, mode: str) -> tuple:
    """Components x, y, z, w of the quaternions of Euler `angles` (rows x, y, z) in mode `mode`:
    R = Rk(c) Rj(b) Ri(a) for axes i, j, k applied in that order, the product of the three axis
    rotations written out (no quaternion products with zero components). Numpy only."""
    i, j, k = _mode_axes(mode)
    sign = 1.0 if (j - i) % 3 == 1 else -1.0   # e_i x e_j = sign e_k
    ca, sa = np.cos(0.5 * angles[i]), np.sin(0.5 * angles[i])
    cb, sb = np.cos(0.5 * angles[j]), np.sin(0.5 * angles[j])
    cc, sc = np.cos(0.5 * angles[k]), np.sin(0.5 * angles[k])
    cbca, sbsa, cbsa, sbca = cb * ca, sb * sa, cb * sa, sb * ca
    q = [None, None, None, cc * cbca + sign * (sc * sbsa)]
    q[i] = cc * cbsa - sign * (sc * sbca)
    q[j] = cc * sbca + sign * (sc * cbsa)
    q[k] = sc * cbca - sign * (cc * sbsa)
    return tuple(q)


def euler_mode_to_quat(angles, mode: str) -> np.ndarray:
    """(T, 3) Euler angles x, y, z in mode `mode` -> (T, 4) xyzw (numpy only)."""
    return np.stack(euler_mode_components(np.asarray(angles, dtype=np.float64).T, mode), axis=1)


def _matrices_numpy(q):
    """quat_to_matrix of unit quaternions (..., 4), numpy only."""
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                     np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                     np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def quat_to_euler_mode(q, mode: str) -> np.ndarray:
    """One Euler triple (T, 3) x, y, z in mode `mode` per quaternion (T, 4); at gimbal lock the last
    angle is 0. Numpy only."""
    i, j, k = _mode_axes(mode)  # R = Rk(c) Rj(b) Ri(a)
    sign = 1.0 if (j - i) % 3 == 1 else -1.0  # even permutation of x, y, z
    m = _matrices_numpy(np.asarray(q, dtype=np.float64))
    b = np.arcsin(np.clip(-sign * m[:, k, i], -1.0, 1.0))
    locked = np.abs(m[:, k, i]) > 1.0 - 1e-12
    a = np.where(locked, np.arctan2(-sign * m[:, j, k], m[:, j, j]), np.arctan2(sign * m[:, k, j], m[:, k, k]))
    c = np.where(locked, 0.0, np.arctan2(sign * m[:, j, i], m[:, i, i]))
    values = np.empty((len(m), 3))
    values[:, i], values[:, j], values[:, k] = a, b, c
    return values


def quat_to_euler_mode_continuous(q, mode: str) -> np.ndarray:
    """(T, 3) Euler channels (x, y, z) of quaternions (T, 4) in mode `mode`: each frame the one of
    its rotation's two Euler triples, shifted by multiples of 2 pi, nearest the previous frame's
    by the largest channel change (the first frame: the principal triple). Numpy only. The step
    to a triple does not depend on the 2 pi shifts (angles are compared modulo 2 pi), so the
    choice is a walk over two states with the steps computed vectorised beforehand, and the
    shifts are an unwrap of the chosen triples."""
    i, j, k = _mode_axes(mode)
    first = quat_to_euler_mode(q, mode)
    second = first.copy()
    second[:, i], second[:, j], second[:, k] = first[:, i] + np.pi, np.pi - first[:, j], first[:, k] + np.pi
    triples = (first, second)

    def step(previous, current):   # largest channel change between consecutive frames, modulo 2 pi
        change = current[1:] - previous[:-1]
        return np.abs((change + np.pi) % (2 * np.pi) - np.pi).max(axis=1)

    # after frame t-1 chose triple s, frame t takes the second triple where it is strictly nearer
    after_first, after_second = (step(triples[s], second) < step(triples[s], first) for s in (0, 1))
    # the walk without a loop: where both choices agree the state is set whatever came before;
    # elsewhere it stays (second after second, first after first) or flips, so the state is the
    # last set value, flipped once per flip since
    setting = np.concatenate([[True], after_first == after_second])
    flips = np.cumsum(np.concatenate([[False], after_first & ~after_second]))
    value = np.concatenate([[False], after_first])
    last_set = np.maximum.accumulate(np.where(setting, np.arange(len(setting)), 0))
    chosen = value[last_set] ^ ((flips - flips[last_set]) % 2 == 1)
    return np.unwrap(np.where(chosen[:, None], second, first), axis=0)


# --- numpy on scipy: Euler modes --------------------------------------------------------------

def euler_mode_to_expmap(angles, mode: str) -> np.ndarray:
    """(T, 3) Euler angles x, y, z in mode `mode` -> (T, 3) shortest exp-maps."""
    order = mode.lower()
    v = np.asarray(angles, dtype=np.float64)
    return _scipy_rotation().from_euler(order, v[:, ["xyz".index(a) for a in order]]).as_rotvec()


def quat_to_euler_mode_nearest(q, mode: str) -> np.ndarray:
    """(T, 3) Euler channels (x, y, z) of quaternions (T, 4) in mode `mode` (scipy's triples): each
    frame picks, of the two equivalent angle triples and their 2 pi shifts, the one closest to the
    previous frame (squared distance; the first frame: the smaller of the two principal triples)."""
    order = mode.lower()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gimbal lock: still a valid triple
        first = _scipy_rotation().from_quat(np.asarray(q, dtype=np.float64)).as_euler(order)
    second = np.stack([first[:, 0] + np.pi, np.pi - first[:, 1], first[:, 2] + np.pi], axis=1)
    out = _euler_first_family(first, second)
    previous = None
    for t in range(len(first) if out is None else 0):
        best = None
        for candidate in (first[t], second[t]):
            if previous is not None:
                candidate = candidate + 2 * np.pi * np.round((previous - candidate) / (2 * np.pi))
            else:
                candidate = (candidate + np.pi) % (2 * np.pi) - np.pi
            cost = 0.0 if previous is None else float(np.sum((candidate - previous) ** 2))
            if previous is None:
                cost = float(np.sum(candidate ** 2))
            if best is None or cost < best[0]:
                best = (cost, candidate)
        if out is None:
            out = np.empty_like(first)
        out[t] = previous = best[1]
    result = np.empty_like(out)
    for k, axis in enumerate(order):
        result[:, "xyz".index(axis)] = out[:, k]
    return result


def _euler_first_family(first, second):
    """The frame-by-frame choice of `quat_to_euler_mode_nearest` in one go when it never leaves the
    first family of triples (no frame near gimbal lock): each angle unwrapped by whole turns. None
    when some frame would take the other family (the caller then walks the frames)."""
    turn = 2 * np.pi
    start = (first[0] + np.pi) % turn - np.pi
    if np.sum(start ** 2) > np.sum(((second[0] + np.pi) % turn - np.pi) ** 2):
        return None
    turns = np.round((start - first[0]) / turn) + np.concatenate(
        [np.zeros((1, 3)), np.cumsum(np.round((first[:-1] - first[1:]) / turn), axis=0)])
    out = first + turn * turns
    out[0] = start
    previous = out[:-1]
    other = second[1:] + turn * np.round((previous - second[1:]) / turn)
    if (np.sum((other - previous) ** 2, axis=1) < np.sum((out[1:] - previous) ** 2, axis=1)).any():
        return None
    return out


# --- torch (training) -----------------------------------------------------------------------

def expmap_to_quat_torch(r):
    """(..., 3) exp-map -> (..., 4) xyzw, differentiable and stable at 0."""
    import torch

    angle = torch.linalg.norm(r, dim=-1, keepdim=True)
    half = 0.5 * angle
    # sin(half)/angle with its Taylor series near 0 (gradient stays finite)
    small = angle < 1e-4
    safe = torch.where(small, torch.ones_like(angle), angle)
    scale = torch.where(small, 0.5 - angle * angle / 48.0, torch.sin(half) / safe)
    return torch.cat([r * scale, torch.cos(half)], dim=-1)


def quat_to_matrix_torch(q):
    import torch

    q = q / torch.linalg.norm(q, dim=-1, keepdim=True)
    x, y, z, w = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(*q.shape[:-1], 3, 3)


def expmap_to_matrix_torch(r):
    return quat_to_matrix_torch(expmap_to_quat_torch(r))


def quat_mul_torch(a, b):
    import torch

    return torch.stack(_hamilton(a.unbind(-1), b.unbind(-1)), dim=-1)


def quat_apply_torch(q, v):
    import torch

    xyz = q[..., :3]
    w = q[..., 3:]
    t = 2.0 * torch.cross(xyz, v, dim=-1)
    return v + w * t + torch.cross(xyz, t, dim=-1)


def quat_to_expmap_torch(q):
    """(..., 4) xyzw -> exp-map, shortest arc (sign of q ignored)."""
    import torch

    q = torch.where(q[..., 3:] < 0, -q, q)
    v = q[..., :3]
    s = torch.linalg.norm(v, dim=-1, keepdim=True)
    w = q[..., 3:]
    angle = 2.0 * torch.atan2(s, w)
    small = s < 1e-6
    scale = torch.where(small, 2.0 / w.clamp_min(1e-6), angle / torch.where(small, torch.ones_like(s), s))
    return v * scale
