"""The detector's per-transition arithmetic, compiled: one implementation for streaming and batch.

Everything the stability-drift detector computes for one transition x_{t-1} -> x_t is
written here once, on flat float64 data: the one-step prediction (paper eq. 1), the
state residual and its divergence D_t (eq. 2), the one-step consistency residuals of
the default rule (``consistency``), their regime-conditioned normalisation
(``regime``), the shared rolling window (SD_t, eq. 3, and the evidence statistics of
``evidence``), the drift excess and the CUSUM (``sequential``).  ``step`` applies it
to one sample (``StabilityDriftDetector.update``, the live monitor, replay);
``run`` loops ``step`` over a whole flight (``StabilityDriftDetector.run``), so both
paths give the same numbers, operation for operation.  The scalar forms the other
modules expose (``QuadrotorModel.predict_one``, ``drift.residual_one``,
``drift.RollingMean``, ``sequential.Cusum`` ...) call these functions too.

The functions are compiled with numba (``cache=True``: the machine code is kept in
``__pycache__`` and compiled again only when this file changes; no ``fastmath``, so
every operation rounds as IEEE 754 and Python do).  Numba's cache is checked against
this file only, which is why every compiled function lives here and this module imports
nothing from skydrift: a compiled caller never keeps a stale copy of a callee from
another file.  With ``NUMBA_DISABLE_JIT=1`` the same code runs as plain Python (the
mutation bench runs it so, since mutmut's trampolines cannot be compiled); ``tiered`` runs it
so for a short batch job while the cache is cold, from an interpreted twin of this module.  Functions
are wrapped by assignment (``f = _jit(f)``), not by a decorator, so that mutation
testing still mutates them (mutmut leaves decorated functions alone).

Layout of the parameters (``P``, float; ``I``, int) and of the state is fixed by the
``P_*`` / ``I_*`` / ``S_*`` offsets below and filled by ``pack``; a streaming
detector owns one ``State``.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.core.cpu import CPUTargetOptions

_INTERPRETED = globals().get("_INTERPRETED", False)
"""True in the interpreted twin of this module (``tiered.interpreted_kernel``: this same source executed
again as plain Python, for short jobs on a machine whose compile cache is cold)."""
_JIT_OPTIONS: dict[str, object] = {"cache": True}
# Compiled without numba's reference-counting runtime (NRT): nothing here allocates, and with it every
# call increfs and decrefs each array argument on entry and exit (atomic operations the refcount pruning
# pass cannot remove across calls, numba issue #2345): some 40 calls per transition, 22 % of the kernel's time.
# ``_nrt`` is a private numba option, so it is passed only where numba's CPU target still lists it.
if hasattr(CPUTargetOptions, "_nrt"):
    _JIT_OPTIONS["_nrt"] = False
_jit = (lambda f: f) if _INTERPRETED else numba.njit(**_JIT_OPTIONS)

RATE_HOLD, RATE_SETPOINT, RATE_MOTORS = 0, 1, 2
RATE_CODES = {"hold": RATE_HOLD, "setpoint": RATE_SETPOINT, "motors": RATE_MOTORS}
"""Rotational model of the prediction (``model.RATE_MODELS``) as the kernel's integer code."""

N_RES = 12
"""State residual components (``drift.RESIDUAL_NAMES``)."""
N_SRC = 25
"""Evidence sources: the state residual (12), kinematics (3), specific force (3), angular rate (3),
timing (1), motor balance (3) -- offsets ``SRC_AT``."""
SRC_AT = {"position": 0, "velocity": 3, "attitude": 6, "rate": 9, "kinematics": 12, "specific_force": 15,
          "angular_rate": 18, "timing": 21, "motor_balance": 22}
PAPER_COLS = 5
"""The window's first columns: D_t and the four state-group squares (the paper rule)."""

# -- float parameters P -------------------------------------------------------------------
P_KT = 0            # k_T (m/s^2)
P_DRAG = 1          # 3 linear drag coefficients, NED (1/s)
P_TAU = 4           # 3 rate time constants (s)
P_MALPHA = 7        # 3 x 4 map u^2 -> angular acceleration (rad/s^2), row-major
P_OFFSET = 19       # 3 angular-acceleration offsets (rad/s^2)
P_GRAVITY = 22      # g (m/s^2)
P_WEIGHTS = 23      # 12 divergence weights w_i
P_CAP = 35          # cap of one weighted square (inf = none)
P_KIN_SCALE = 36    # nominal RMS of the kinematic residual (m)
P_CORR_SIGMA = 37   # a kinematic residual beyond this many RMS is an estimator correction
P_HOVER = 38        # hover thrust (-)
P_SF = 39           # 7 specific-force fit coefficients (consistency.SpecificForceFit)
P_MOTOR_MAP = 46    # 3 x 4 torque-fraction map (torque_matrix / arm), row-major
P_MOTOR_OFF = 58    # 3 nominal torque fractions
P_BIN = 61          # timing: histogram bin (s)
P_MAX_DT = 62       # timing: longest interval scored (s)
P_NEUTRAL = 63      # timing: surprise of an unscored interval (nats)
P_Z_CAP = 64
P_Z_ABRUPT = 65
P_KAPPA = 66
P_DT_CAP = 67       # longest interval one CUSUM step counts (s)
P_HEADER = 68
# then per component (c = 0 .. C-1): 5 regime coefficients beta and the floor (6 floats) at P_HEADER + 6 c,
# then per group (g = 0 .. G-1): mu_energy, sigma_energy, mu_shift, sigma_shift at P[I_GSTAT] + 4 g

# -- int parameters I ---------------------------------------------------------------------
I_HAS_EV = 0        # 1: the default rule's evidence is computed
I_HAS_SF = 1        # 1: specific force from the fit, 0: from the state model
I_HAS_TIMING = 2    # 1: an interval model is given
I_HAS_MOTOR = 3     # 1: motor balance is scored (map and offset given)
I_K = 4             # window length k (samples)
I_WIDTH = 5         # window columns
I_NCOMP = 6         # C, normalised components
I_NGROUP = 7        # G, scored groups
I_GSTAT = 8         # offset in P of the group statistics
I_HEADER = 9
# then comp_src[C]; then per group: start (first component), dim, shift column (-1: none), decides (0/1)

# -- streaming state: window counters (int) and the CUSUM value (in the float sums' last slot)
S_N, S_I, S_SINCE = 0, 1, 2
# -- per-sample scalar outputs ``sc``
O_D, O_SD, O_EXCESS, O_S, O_CORR, O_RAW = 0, 1, 2, 3, 4, 5
N_OUT = 6


# -- frames ---------------------------------------------------------------------------------
def quat_multiply_unit(aw, ax, ay, az, bw, bx, by, bz):
    """``normalize(a * b)`` (Hamilton product, apply b first) with a non-negative scalar part."""
    w = aw * bw - ax * bx - ay * by - az * bz
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    return w / n, x / n, y / n, z / n


quat_multiply_unit = _jit(quat_multiply_unit)


# -- model (paper eq. 1) ----------------------------------------------------------------------
def predict(x, thrust, dt_s, dt_rot_s, rate_code, P, out):
    """x̂_t from the previous sample's flat state ``x`` (``Sample.flat()`` order) and ``thrust``.

    ``dt_s`` propagates position and velocity, ``dt_rot_s`` attitude and rate (NaN: ``dt_s``).
    ``out`` (13,): position, velocity, q_nb, omega.
    """
    px, py, pz, vx, vy, vz = x[0], x[1], x[2], x[3], x[4], x[5]
    qw, qx, qy, qz, wx, wy, wz = x[6], x[7], x[8], x[9], x[10], x[11], x[12]
    kt = P[P_KT] * thrust
    cx, cy, cz = P[P_DRAG], P[P_DRAG + 1], P[P_DRAG + 2]
    zx = 2.0 * (qx * qz + qw * qy)
    zy = 2.0 * (qy * qz - qw * qx)
    zz = 1.0 - 2.0 * (qx * qx + qy * qy)
    ax = -kt * zx - cx * vx
    ay = -kt * zy - cy * vy
    az = -kt * zz - cz * vz + P[P_GRAVITY]
    dt = dt_s
    hdt2 = 0.5 * dt * dt
    out[3] = vx + ax * dt
    out[4] = vy + ay * dt
    out[5] = vz + az * dt
    out[0] = px + vx * dt + ax * hdt2
    out[1] = py + vy * dt + ay * hdt2
    out[2] = pz + vz * dt + az * hdt2
    dt = dt_s if math.isnan(dt_rot_s) else dt_rot_s
    if rate_code == RATE_SETPOINT:
        sx, sy, sz = x[13], x[14], x[15]
        sx = sx if sx == sx else wx  # NaN setpoint component -> hold
        sy = sy if sy == sy else wy
        sz = sz if sz == sz else wz
        w1x = sx + (wx - sx) * math.exp(-dt / P[P_TAU])
        w1y = sy + (wy - sy) * math.exp(-dt / P[P_TAU + 1])
        w1z = sz + (wz - sz) * math.exp(-dt / P[P_TAU + 2])
    elif rate_code == RATE_MOTORS:
        for r in range(3):
            acc = 0.0
            for m in range(4):
                u = x[16 + m]
                acc += P[P_MALPHA + 4 * r + m] * (0.0 if u != u else u * u)
            out[10 + r] = x[10 + r] + dt * (acc + P[P_OFFSET + r])
        w1x, w1y, w1z = out[10], out[11], out[12]
    else:
        w1x, w1y, w1z = wx, wy, wz
    # attitude: q ⊗ exp(mean rate * dt / 2)
    rx = 0.5 * (wx + w1x) * dt
    ry = 0.5 * (wy + w1y) * dt
    rz = 0.5 * (wz + w1z) * dt
    ang = math.sqrt(rx * rx + ry * ry + rz * rz)
    half = 0.5 * ang
    s = math.sin(half) / ang if ang > 1e-8 else 0.5 - ang * ang / 48.0
    q1 = quat_multiply_unit(qw, qx, qy, qz, math.cos(half), rx * s, ry * s, rz * s)
    out[6], out[7], out[8], out[9] = q1[0], q1[1], q1[2], q1[3]
    out[10], out[11], out[12] = w1x, w1y, w1z


predict = _jit(predict)


# -- divergence (paper eq. 2) ----------------------------------------------------------------
SERIES_MAX_TAN_HALF = 0.01
"""Below this tan(theta/2) the rotation angle comes from atan's series (``rotation_angle_over_sin_half``)."""


def rotation_angle_over_sin_half(s, w):
    """theta / sin(theta/2) = 2 atan2(s, w) / s of a unit quaternion with vector norm ``s`` and scalar
    part ``w`` >= 0 (2 when s = 0): the factor from its vector part to its rotation vector.

    A one-step residual rotation is small (tan(theta/2) = s/w is about 1e-3), and there the series
    atan(x)/x = 1 - x^2/3 + x^4/5 - x^6/7 + x^8/9 is exact to well below a double's rounding (the
    next term, x^10/11, is under 1e-21 for x < 0.01); libm's atan2 and the division by s cost
    8 % of a whole transition.  Written by hand for that reason; larger angles use atan2.
    """
    if s <= SERIES_MAX_TAN_HALF * w:
        x = s / w
        x2 = x * x
        return 2.0 / w * (1.0 - x2 * (1.0 / 3.0 - x2 * (0.2 - x2 * (1.0 / 7.0 - x2 * (1.0 / 9.0)))))
    return 2.0 * math.atan2(s, w) / s


rotation_angle_over_sin_half = _jit(rotation_angle_over_sin_half)


def residual(x, pred, out):
    """``out`` (12,) = x_t - x̂_t: position, velocity, attitude (rotation vector of conj(q̂) q, rad,
    predicted FRD), rate; ``x`` the measured flat state, ``pred`` the prediction (13,)."""
    ew, ex, ey, ez = quat_multiply_unit(pred[6], -pred[7], -pred[8], -pred[9], x[6], x[7], x[8], x[9])
    s = math.sqrt(ex * ex + ey * ey + ez * ez)
    k = rotation_angle_over_sin_half(s, ew if ew < 1.0 else 1.0)
    for i in range(6):
        out[i] = x[i] - pred[i]
    out[6] = ex * k
    out[7] = ey * k
    out[8] = ez * k
    for i in range(3):
        out[9 + i] = x[10 + i] - pred[10 + i]


residual = _jit(residual)


def group_squares(r, P, out):
    """``out`` (4,): the weighted squares w_i r_i^2 (each capped at ``P[P_CAP]``) summed per state group;
    returns D = sqrt of their sum."""
    cap = P[P_CAP]
    for g in range(4):
        acc = 0.0
        for c in range(3):
            i = 3 * g + c
            v = r[i] * r[i] * P[P_WEIGHTS + i]
            if cap < v:
                v = cap
            acc = v if c == 0 else acc + v
        out[g] = acc
    return math.sqrt(out[0] + out[1] + out[2] + out[3])


group_squares = _jit(group_squares)


# -- consistency groups ------------------------------------------------------------------------
def surprise(dt_s, log_prob, bin_s, max_interval_s, neutral):
    """Timing surprise -ln p(dt) (nats) under the interval histogram ``log_prob`` of bins ``bin_s``
    (``timing.IntervalModel``); ``neutral`` outside (0, ``max_interval_s``]."""
    if not (0.0 < dt_s <= max_interval_s):  # also NaN
        return neutral
    q = dt_s / bin_s
    b = math.floor(q)  # round half to even, as Python's round and np.round
    if q - b > 0.5 or (q - b == 0.5 and b - 2.0 * math.floor(0.5 * b) == 1.0):
        b += 1.0
    b = int(b)
    n = len(log_prob)
    return -log_prob[b if b < n - 1 else n - 1]


surprise = _jit(surprise)


def consistency(x0, x1, thrust, t_boot_s, dt_s, P, I, log_prob, out):
    """Kinematics, specific force, angular rate, timing and motor balance of one transition into
    ``out[12:25]`` (the ``SRC_AT`` layout; NaN where an input is missing); ``thrust`` and ``t_boot_s``
    are the arriving sample's."""
    h = 0.5 * dt_s
    for i in range(3):
        out[12 + i] = x1[i] - x0[i] - (x0[3 + i] + x1[3 + i]) * h
    ux, uy, uz, qw, qx, qy, qz = x1[3], x1[4], x1[5], x1[6], x1[7], x1[8], x1[9]
    ax, ay, az = x1[20], x1[21], x1[22]
    if I[I_HAS_SF] == 1:
        # body-frame velocity R_nb^T v: rows of R_nb^T are the columns of R_nb (frames.quat_to_rotmat)
        vbx = (1 - 2 * (qy * qy + qz * qz)) * ux + 2 * (qx * qy + qw * qz) * uy + 2 * (qx * qz - qw * qy) * uz
        vby = 2 * (qx * qy - qw * qz) * ux + (1 - 2 * (qx * qx + qz * qz)) * uy + 2 * (qy * qz + qw * qx) * uz
        vbz = 2 * (qx * qz + qw * qy) * ux + 2 * (qy * qz - qw * qx) * uy + (1 - 2 * (qx * qx + qy * qy)) * uz
        cdx, cbx, cdy, cby = P[P_SF], P[P_SF + 1], P[P_SF + 2], P[P_SF + 3]
        ckz, cdz, cbz = P[P_SF + 4], P[P_SF + 5], P[P_SF + 6]
        out[15] = ax - (-cdx * vbx + cbx)
        out[16] = ay - (-cdy * vby + cby)
        out[17] = az - (-ckz * thrust - cdz * vbz + cbz)
    else:
        dx, dy, dz = P[P_DRAG] * ux, P[P_DRAG + 1] * uy, P[P_DRAG + 2] * uz
        bx = (1 - 2 * (qy * qy + qz * qz)) * dx + 2 * (qx * qy + qw * qz) * dy + 2 * (qx * qz - qw * qy) * dz
        by = 2 * (qx * qy - qw * qz) * dx + (1 - 2 * (qx * qx + qz * qz)) * dy + 2 * (qy * qz + qw * qx) * dz
        bz = 2 * (qx * qz + qw * qy) * dx + 2 * (qy * qz - qw * qx) * dy + (1 - 2 * (qx * qx + qy * qy)) * dz
        out[15] = ax + bx
        out[16] = ay + by
        out[17] = az + bz + P[P_KT] * thrust
    for i in range(3):
        out[18 + i] = x1[23 + i] - x1[10 + i]
    out[21] = math.sqrt(surprise(dt_s, log_prob, P[P_BIN], P[P_MAX_DT], P[P_NEUTRAL])) if I[I_HAS_TIMING] == 1 and math.isfinite(t_boot_s) else math.nan
    out[22] = out[23] = out[24] = math.nan
    if I[I_HAS_MOTOR] == 1:
        tot = 0.0
        for m in range(4):
            tot += x1[16 + m] * x1[16 + m]
        if tot > 1e-6:  # NaN outputs make tot NaN: the comparison is False
            for r in range(3):
                acc = 0.0
                for m in range(4):
                    acc += P[P_MOTOR_MAP + 4 * r + m] * (x1[16 + m] * x1[16 + m])
                out[22 + r] = acc / tot - P[P_MOTOR_OFF + r]


consistency = _jit(consistency)


# -- regime ----------------------------------------------------------------------------------
def features(x, thrust, hover_thrust):
    """Regime features (``regime.FEATURES``) of a sample: |w|^2, |v|^2, |w_sp|^2 (NaN components count 0),
    (thrust - hover)^2."""
    sx, sy, sz = x[13], x[14], x[15]
    sp = (sx * sx if sx == sx else 0.0) + (sy * sy if sy == sy else 0.0) + (sz * sz if sz == sz else 0.0)
    dth = thrust - hover_thrust
    return x[10] * x[10] + x[11] * x[11] + x[12] * x[12], x[3] * x[3] + x[4] * x[4] + x[5] * x[5], sp, dth * dth


features = _jit(features)


def mean_square(b0, b1, b2, b3, b4, lo, p0, p1, p2, p3):
    """Nominal mean square at regime features p: b0 + b . p, never below ``lo``."""
    ms = b0 + b1 * p0 + b2 * p1 + b3 * p2 + b4 * p3
    return ms if ms > lo else lo


mean_square = _jit(mean_square)


# -- window (paper eq. 3) ------------------------------------------------------------------------
def exact_sum(col_values, partials):
    """Correctly rounded sum of ``col_values`` (as ``math.fsum``: Shewchuk's exact partials and
    CPython's final half-way correction), written out because numba compiles no ``math.fsum``.
    ``partials`` is scratch space of at least ``len(col_values) + 1``.  Non-finite values: their plain sum."""
    n = 0
    for v in col_values:
        if not math.isfinite(v):
            acc = 0.0
            for w in col_values:
                acc += w
            return acc
        x = v
        i = 0
        for j in range(n):
            y = partials[j]
            if abs(x) < abs(y):
                x, y = y, x
            hi = x + y
            lo = y - (hi - x)
            if lo != 0.0:
                partials[i] = lo
                i += 1
            x = hi
        n = i
        if x != 0.0:
            partials[n] = x
            n += 1
    hi = 0.0
    if n > 0:
        n -= 1
        hi = partials[n]
        lo = 0.0
        while n > 0:
            x = hi
            n -= 1
            y = partials[n]
            hi = x + y
            lo = y - (hi - x)
            if lo != 0.0:
                break
        if n > 0 and ((lo < 0.0 and partials[n - 1] < 0.0) or (lo > 0.0 and partials[n - 1] > 0.0)):
            y = lo * 2.0
            x = hi + y
            if y == x - hi:
                hi = x
    return hi


exact_sum = _jit(exact_sum)


def window_sums(buf, width, sums, scratch):
    """``sums[:width]`` = the column sums of ``buf`` (k, width), as ``math.fsum`` rounds them.

    Each column is summed in double-double: the running sum, and the exact rounding error of
    each of its additions (Knuth's TwoSum, branch-free) added up beside it, with the sum of
    their magnitudes.  The errors' own sum is off by at most k u times that magnitude
    (u = 2^-53; bounded here by k 2^-52 times it), so when the sum rounded with either end of
    that interval gives the same double, that double is the correctly rounded sum -- fsum's
    (round to nearest is monotonic).  Otherwise (a near tie, catastrophic cancellation, a
    non-finite value) the column is summed exactly (``exact_sum``).  Written by hand because
    numba compiles no ``math.fsum``; one column at a time, so the accumulators stay in
    registers.  ``scratch``: at least ``k + 1`` floats.
    """
    k = buf.shape[0]
    slack = k * 2.0 ** -52
    for c in range(width):
        hi = buf[0, c]
        err = 0.0
        mag = 0.0
        for r in range(1, k):
            v = buf[r, c]
            s = hi + v
            bv = s - hi
            e = (hi - (s - bv)) + (v - bv)
            err += e
            mag += abs(e)
            hi = s
        out = hi + err
        b = slack * mag
        if math.isfinite(out) and hi + (err - b) == out and hi + (err + b) == out:
            sums[c] = out
        else:
            sums[c] = exact_sum(buf[:, c], scratch)


window_sums = _jit(window_sums)


def window_reset(sums, counters):
    """Empty the window (the CUSUM value in ``sums[-1]`` is cleared too)."""
    for c in range(len(sums)):
        sums[c] = 0.0
    counters[S_N] = 0
    counters[S_I] = 0
    counters[S_SINCE] = 0


window_reset = _jit(window_reset)


def window_push(buf, sums, counters, row, width, scratch):
    """Push ``row[:width]`` into the window ``buf`` (k, width) with running ``sums``: (s + v) - oldest once
    full; every k pushes the sums are recomputed exactly from ``buf`` (``window_sums``, with its
    ``scratch`` of k + 1 floats), so rounding never accumulates."""
    k = buf.shape[0]
    i = counters[S_I]
    if counters[S_N] == k:
        for c in range(width):
            sums[c] = (sums[c] + row[c]) - buf[i, c]
    else:
        for c in range(width):
            sums[c] = sums[c] + row[c]
        counters[S_N] += 1
    for c in range(width):
        buf[i, c] = row[c]
    counters[S_I] = i + 1 if i + 1 < k else 0
    counters[S_SINCE] += 1
    if counters[S_SINCE] >= k and counters[S_N] == k:
        window_sums(buf, width, sums, scratch)
        counters[S_SINCE] = 0


window_push = _jit(window_push)


def neutral_if_missing(src):
    """A consistency group whose input is missing (any NaN component) counts as zero residual
    (specific force, angular rate, timing, motor balance: ``SRC_AT``)."""
    for start, dim in ((15, 3), (18, 3), (21, 1), (22, 3)):
        missing = False
        for i in range(start, start + dim):
            if src[i] != src[i]:
                missing = True
        if missing:
            for i in range(start, start + dim):
                src[i] = 0.0


neutral_if_missing = _jit(neutral_if_missing)


# -- sequential decision -----------------------------------------------------------------------
def cusum_step(s, z, kappa, dt_s):
    """S_t = max(0, S_{t-1} + (z - kappa) dt); a NaN increment adds nothing."""
    x = (z - kappa) * dt_s
    if x == x:
        s = s + x
        s = s if s > 0.0 else 0.0
    return s


cusum_step = _jit(cusum_step)


def work_size(I):
    """Scratch floats ``step`` and ``run`` need: prediction, sources, window row, normalised components,
    the window's resummation, and (``run``) two flat states."""
    return 13 + N_SRC + I[I_WIDTH] + I[I_NCOMP] + I[I_K] + 1 + 2 * 26


work_size = _jit(work_size)


# -- one transition ------------------------------------------------------------------------------
def step(valid, x0, x1, thrust0, thrust1, t_boot1, dt_s, dt_rot_s, rc0, rc1, rate_code, P, I, log_prob,
         buf, sums, counters, work, res, gsd, gz, sc):
    """One sample: the transition from ``x0`` (flat state, thrust ``thrust0``) to ``x1`` (``thrust1``,
    vehicle time ``t_boot1``, estimator reset counts ``rc0`` -> ``rc1``) over ``dt_s`` / ``dt_rot_s``.

    ``valid`` false: no transition ends here (segment start, gap): the window and the CUSUM restart.
    ``work``: scratch of ``work_size(I)`` floats.  Writes the residual ``res`` (12, NaN when invalid),
    the paper rule's windowed group squares ``gsd`` (4, NaN until full), the group z-scores ``gz``
    (G, NaN until full) and ``sc`` (``O_*``).
    """
    nan = math.nan
    k = I[I_K]
    width = I[I_WIDTH]
    has_ev = I[I_HAS_EV] == 1
    G = I[I_NGROUP]
    sc[O_CORR] = 0.0
    if not valid:
        window_reset(sums, counters)
        sc[O_D] = nan
        for i in range(N_RES):
            res[i] = nan
    else:
        C = I[I_NCOMP]
        pred = work[0:13]
        src = work[13:13 + N_SRC]
        row = work[13 + N_SRC:13 + N_SRC + width]
        u = work[13 + N_SRC + width:13 + N_SRC + width + C]
        predict(x0, thrust0, dt_s, dt_rot_s, rate_code, P, pred)
        residual(x1, pred, src)
        for i in range(N_RES):
            res[i] = src[i]
        d = group_squares(src, P, row[1:PAPER_COLS])
        row[0] = d
        sc[O_D] = d
        if has_ev:
            consistency(x0, x1, thrust1, t_boot1, dt_s, P, I, log_prob, src)
            ks = P[P_KIN_SCALE]
            kn2 = src[12] * src[12] + src[13] * src[13] + src[14] * src[14]
            corr = ks > 0 and kn2 / 3.0 > (P[P_CORR_SIGMA] * ks) * (P[P_CORR_SIGMA] * ks)
            if rc0 == rc0 and rc1 == rc1 and rc1 != rc0:
                corr = True
            if corr:
                sc[O_CORR] = 1.0
                for i in range(3):  # an estimator correction: neutral in velocity and kinematics
                    src[3 + i] = 0.0
                    src[12 + i] = 0.0
            # a missing input is neutral (the batch reports count it)
            neutral_if_missing(src)
            p0, p1, p2, p3 = features(x1, thrust1, P[P_HOVER])
            for c in range(C):
                b = P_HEADER + 6 * c
                ms = mean_square(P[b], P[b + 1], P[b + 2], P[b + 3], P[b + 4], P[b + 5], p0, p1, p2, p3)
                u[c] = src[I[I_HEADER + c]] / math.sqrt(ms)
            gi = I_HEADER + C
            for g in range(G):
                j, dim, scol = I[gi + 4 * g], I[gi + 4 * g + 1], I[gi + 4 * g + 2]
                e = u[j] * u[j]
                for c in range(1, dim):
                    e = e + u[j + c] * u[j + c]
                row[PAPER_COLS + g] = e
                if scol >= 0:
                    for c in range(dim):
                        row[scol + c] = u[j + c]
        w0 = 13 + N_SRC + width + C
        window_push(buf, sums, counters, row, width, work[w0:w0 + k + 1])
    full = counters[S_N] == k
    sc[O_SD] = sums[0] / k if full else nan
    for g in range(4):
        gsd[g] = sums[1 + g] / k if full else nan
    sc[O_EXCESS] = nan
    sc[O_RAW] = nan
    for g in range(G):
        gz[g] = nan
    if not valid:
        sums[width] = 0.0
    elif has_ev and full:
        gi = I_HEADER + I[I_NCOMP]
        gs = I[I_GSTAT]
        x_t = nan
        first = True
        for g in range(G):
            dim, scol = I[gi + 4 * g + 1], I[gi + 4 * g + 2]
            mu_e, sg_e, mu_b, sg_b = P[gs + 4 * g], P[gs + 4 * g + 1], P[gs + 4 * g + 2], P[gs + 4 * g + 3]
            z = (sums[PAPER_COLS + g] / k / dim - mu_e) / sg_e
            if scol >= 0:
                a, b, c = sums[scol] / k, sums[scol + 1] / k, sums[scol + 2] / k
                zb = (k * (a * a + b * b + c * c) / 3.0 - mu_b) / sg_b
                if zb > z:
                    z = zb
            gz[g] = z
            if I[gi + 4 * g + 3] == 1:  # a deciding group: the excess is the largest (first one wins ties, as max)
                if first or z > x_t:
                    x_t = z
                first = False
        sc[O_RAW] = x_t  # uncapped: what the limit on the excess is compared with (``sequential``)
        if P[P_Z_CAP] < x_t <= P[P_Z_ABRUPT]:
            x_t = P[P_Z_CAP]
        sc[O_EXCESS] = x_t
        cap = P[P_DT_CAP]
        sums[width] = cusum_step(sums[width], x_t, P[P_KAPPA], dt_s if dt_s < cap else cap)
    sc[O_S] = sums[width]


step = _jit(step)


def gather(fields, i, out):
    """Sample i's flat state (``Sample.flat()`` order) into ``out`` from the (N, d) arrays ``fields``
    of ``samples.FLAT_FIELDS`` (widths 3, 3, 4, 3, 3, 4, 3, 3: ``samples`` checks that layout when it
    is imported).  Each field by a constant index, so that the copy compiles to straight-line loads."""
    f = fields[0]
    out[0], out[1], out[2] = f[i, 0], f[i, 1], f[i, 2]
    f = fields[1]
    out[3], out[4], out[5] = f[i, 0], f[i, 1], f[i, 2]
    f = fields[2]
    out[6], out[7], out[8], out[9] = f[i, 0], f[i, 1], f[i, 2], f[i, 3]
    f = fields[3]
    out[10], out[11], out[12] = f[i, 0], f[i, 1], f[i, 2]
    f = fields[4]
    out[13], out[14], out[15] = f[i, 0], f[i, 1], f[i, 2]
    f = fields[5]
    out[16], out[17], out[18], out[19] = f[i, 0], f[i, 1], f[i, 2], f[i, 3]
    f = fields[6]
    out[20], out[21], out[22] = f[i, 0], f[i, 1], f[i, 2]
    f = fields[7]
    out[23], out[24], out[25] = f[i, 0], f[i, 1], f[i, 2]


gather = _jit(gather)


def run(valid, fields, thrust, t_boot_s, dt_s, dt_rot_s, reset_count, rate_code, P, I, log_prob, buf, sums, counters,
        work, first, res, gsd, gz, sc):
    """``step`` over a stretch of a flight: sample i ends the transition (i-1) -> i where ``valid[i]``,
    for i from ``first`` (0 at a flight's start; 1 when sample 0 is the last one of the previous
    stretch); the window state (``buf``, ``sums``, ``counters``) carries over from stretch to stretch.

    ``fields``: the (N, d) arrays of ``samples.FLAT_FIELDS``, in that order; each sample's flat state is
    gathered from them (26 floats, cheaper than a numpy copy of the whole flight).  Outputs row by row
    into ``res`` (N, 12), ``gsd`` (N, 4), ``gz`` (N, G), ``sc`` (N, ``N_OUT``).
    """
    m = len(work) - 2 * 26
    rows = (work[m:m + 26], work[m + 26:m + 52])
    if first > 0:
        gather(fields, first - 1, rows[(first - 1) % 2])
    for i in range(first, thrust.shape[0]):
        cur = i % 2
        gather(fields, i, rows[cur])
        j = i - 1 if i > 0 else 0
        step(valid[i], rows[1 - cur], rows[cur], thrust[j], thrust[i], t_boot_s[i], dt_s[i], dt_rot_s[i], reset_count[j],
             reset_count[i], rate_code, P, I, log_prob, buf, sums, counters, work, res[i], gsd[i], gz[i], sc[i])


run = _jit(run)


# -- parameters and state (plain Python) ----------------------------------------------------------
def pack(*, thrust_accel_m_s2, drag_ned_per_s, rate_tau_s, motor_ang_accel, ang_accel_offset_rad_s2, gravity_m_s2,
         weights, square_cap, window_samples, evidence=None):
    """The kernel's parameter arrays ``(P, I, log_prob)`` (see the ``P_*`` / ``I_*`` offsets).

    Parameters
    ----------
    thrust_accel_m_s2 : k_T (m/s^2).
    drag_ned_per_s : 3 linear drag coefficients (1/s).
    rate_tau_s : 3 rate time constants (s).
    motor_ang_accel : (3, n_rotors) map from u^2 to angular acceleration (rad/s^2); the first 4 rotors count.
    ang_accel_offset_rad_s2 : 3 angular-acceleration offsets (rad/s^2).
    gravity_m_s2 : g (m/s^2).
    weights : 12 divergence weights; square_cap : cap of one weighted square (inf = none).
    window_samples : k.
    evidence : None (paper rule only) or a dict with ``components`` (list of (source index, beta (5,),
        floor)), ``groups`` (list of (first component, dim, shift column or -1, decides, mu_energy,
        sigma_energy, mu_shift, sigma_shift)), ``width`` (window columns), ``kinematic_scale_m``,
        ``correction_sigma``, ``hover_thrust``, ``specific_force_fit`` (7 or None), ``motor_map``
        ((3, 4) or None), ``motor_offset`` (3 or None), ``interval`` ((bin_s, max_interval_s,
        neutral_surprise, log_prob) or None), ``z_cap``, ``z_abrupt``, ``kappa``, ``dt_cap_s``.
    """
    ev = evidence
    comps = ev["components"] if ev else []
    groups = ev["groups"] if ev else []
    P = np.zeros(P_HEADER + 6 * len(comps) + 4 * len(groups))
    P[P_KT] = thrust_accel_m_s2
    P[P_DRAG:P_DRAG + 3] = drag_ned_per_s
    P[P_TAU:P_TAU + 3] = rate_tau_s
    m = np.zeros((3, 4))
    ma = np.asarray(motor_ang_accel, dtype=float)
    m[:, :min(4, ma.shape[1])] = ma[:, :4]
    P[P_MALPHA:P_MALPHA + 12] = m.ravel()
    P[P_OFFSET:P_OFFSET + 3] = ang_accel_offset_rad_s2
    P[P_GRAVITY] = gravity_m_s2
    P[P_WEIGHTS:P_WEIGHTS + N_RES] = weights
    P[P_CAP] = square_cap
    I = np.zeros(I_HEADER + len(comps) + 4 * len(groups), dtype=np.int64)
    I[I_K] = int(window_samples)
    I[I_WIDTH] = PAPER_COLS
    log_prob = np.zeros(1)
    if ev:
        I[I_HAS_EV] = 1
        I[I_WIDTH] = int(ev["width"])
        I[I_NCOMP] = len(comps)
        I[I_NGROUP] = len(groups)
        P[P_KIN_SCALE] = ev["kinematic_scale_m"]
        P[P_CORR_SIGMA] = ev["correction_sigma"]
        P[P_HOVER] = ev["hover_thrust"]
        if ev["specific_force_fit"] is not None:
            I[I_HAS_SF] = 1
            P[P_SF:P_SF + 7] = ev["specific_force_fit"]
        if ev["motor_map"] is not None:
            I[I_HAS_MOTOR] = 1
            P[P_MOTOR_MAP:P_MOTOR_MAP + 12] = np.asarray(ev["motor_map"], dtype=float).ravel()
            P[P_MOTOR_OFF:P_MOTOR_OFF + 3] = ev["motor_offset"]
        if ev["interval"] is not None:
            I[I_HAS_TIMING] = 1
            P[P_BIN], P[P_MAX_DT], P[P_NEUTRAL], lp = ev["interval"]
            log_prob = np.asarray(lp, dtype=float)
        P[P_Z_CAP], P[P_Z_ABRUPT], P[P_KAPPA], P[P_DT_CAP] = ev["z_cap"], ev["z_abrupt"], ev["kappa"], ev["dt_cap_s"]
        for c, (src, beta, floor) in enumerate(comps):
            I[I_HEADER + c] = src
            P[P_HEADER + 6 * c:P_HEADER + 6 * c + 5] = beta
            P[P_HEADER + 6 * c + 5] = floor
        gs = P_HEADER + 6 * len(comps)
        I[I_GSTAT] = gs
        gi = I_HEADER + len(comps)
        for g, (start, dim, shift_col, decides, mu_e, sg_e, mu_b, sg_b) in enumerate(groups):
            I[gi + 4 * g:gi + 4 * g + 4] = (start, dim, shift_col, int(decides))
            P[gs + 4 * g:gs + 4 * g + 4] = (mu_e, sg_e, mu_b, sg_b)
    return P, I, log_prob


class State:
    """A streaming detector's kernel state and last outputs (``step``'s arrays)."""

    def __init__(self, I: np.ndarray) -> None:
        k, width, n_groups = int(I[I_K]), int(I[I_WIDTH]), int(I[I_NGROUP])
        self.buf = np.zeros((k, width))
        self.sums = np.zeros(width + 1)
        self.counters = np.zeros(3, dtype=np.int64)
        self.work = np.zeros(work_size(I))
        self.res = np.full(N_RES, np.nan)
        self.gsd = np.full(4, np.nan)
        self.gz = np.full(n_groups, np.nan)
        self.sc = np.full(N_OUT, np.nan)
        self.reset()

    def reset(self) -> None:
        """Empty window, CUSUM at 0, outputs NaN."""
        window_reset(self.sums, self.counters)
        self.res[:] = np.nan
        self.gsd[:] = np.nan
        self.gz[:] = np.nan
        self.sc[:] = np.nan
        self.sc[O_S] = 0.0
