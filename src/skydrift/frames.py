"""Frame and attitude conventions, all in one place.

* World frame: local NED (north, east, down), metres; gravity is +z.
* Body frame: FRD (forward, right, down), as PX4.
* Attitude: unit quaternion ``q_nb = (w, x, y, z)`` rotating body (FRD) vectors
  into NED, scalar first, as PX4 and MAVLink ATTITUDE_QUATERNION report it.
* Euler angles: roll, pitch, yaw (rad), intrinsic Z-Y-X as PX4 and MAVLink ATTITUDE.

All functions accept arrays with any number of leading axes (``(..., 4)`` for
quaternions, ``(..., 3)`` for vectors) so the streaming path (one sample) and the
batch path (whole flights) share exactly the same arithmetic.

scipy's ``Rotation`` is scalar-last and builds an object per call; the streaming
detector's per-sample budget (~20 us) cannot afford that, so the few formulas
needed are written here with plain numpy.  ``as_scipy_rotation`` converts for
callers that want scipy's richer API.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import kernel

GRAVITY_M_S2 = 9.80665
"""Standard gravity (m/s^2), +z in NED."""

Array = NDArray[np.float64]


def quat_normalize(q_nb: ArrayLike) -> Array:
    """Return ``q_nb`` scaled to unit norm and with a non-negative scalar part."""
    q = np.asarray(q_nb, dtype=float)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    q = q / n
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_multiply(q_a: ArrayLike, q_b: ArrayLike) -> Array:
    """Hamilton product ``q_a * q_b`` (apply ``q_b`` first, then ``q_a``)."""
    a = np.asarray(q_a, dtype=float)
    b = np.asarray(q_b, dtype=float)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        axis=-1,
    )


def quat_conjugate(q_nb: ArrayLike) -> Array:
    """Inverse of a unit quaternion (NED -> body for ``q_nb``)."""
    q = np.asarray(q_nb, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_rotmat(q_nb: ArrayLike) -> Array:
    """Rotation matrix ``R_nb`` (..., 3, 3) with ``v_ned = R_nb @ v_frd``."""
    q = np.asarray(q_nb, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def body_z_in_ned(q_nb: ArrayLike) -> Array:
    """Third column of ``R_nb``: the body +z (down) axis expressed in NED."""
    q = np.asarray(q_nb, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack((2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)), axis=-1)


def rotate_frd_to_ned(q_nb: ArrayLike, v_frd: ArrayLike) -> Array:
    """Express body (FRD) vectors in NED."""
    return np.einsum("...ij,...j->...i", quat_to_rotmat(q_nb), np.asarray(v_frd, dtype=float))


def rotate_ned_to_frd(q_nb: ArrayLike, v_ned: ArrayLike) -> Array:
    """Express NED vectors in the body (FRD) frame."""
    return np.einsum("...ji,...j->...i", quat_to_rotmat(q_nb), np.asarray(v_ned, dtype=float))


def quat_from_euler(roll_rad: ArrayLike, pitch_rad: ArrayLike, yaw_rad: ArrayLike) -> Array:
    """Quaternion ``q_nb`` from roll, pitch, yaw (rad, Z-Y-X intrinsic, as PX4)."""
    r = np.asarray(roll_rad, dtype=float) * 0.5
    p = np.asarray(pitch_rad, dtype=float) * 0.5
    y = np.asarray(yaw_rad, dtype=float) * 0.5
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    q = np.stack(
        (
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ),
        axis=-1,
    )
    return quat_normalize(q)


def quat_from_euler_scalar(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """``quat_from_euler`` for one attitude on Python floats (w, x, y, z; w >= 0): the telemetry
    aligner's per-message path, where numpy's per-call cost exceeds the formula itself."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    if w < 0.0:
        return -w, -x, -y, -z
    return w, x, y, z


def euler_from_quat(q_nb: ArrayLike) -> Array:
    """Roll, pitch, yaw (rad, ..., 3) from ``q_nb``; pitch clipped to [-pi/2, pi/2]."""
    q = np.asarray(q_nb, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack((roll, pitch, yaw), axis=-1)


def quat_from_rotvec(rotvec: ArrayLike) -> Array:
    """Quaternion of a rotation vector (axis * angle, rad)."""
    v = np.asarray(rotvec, dtype=float)
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(half)/angle -> 0.5 as angle -> 0; the series keeps tiny rotations exact.
    scale = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 1e-8, angle, 1.0), 0.5 - angle**2 / 48.0)
    return np.concatenate((np.cos(half), v * scale), axis=-1)


def quat_to_rotvec(q_nb: ArrayLike) -> Array:
    """Rotation vector (rad) of a unit quaternion, taking the shorter rotation."""
    q = quat_normalize(q_nb)
    w = np.clip(q[..., :1], -1.0, 1.0)
    xyz = q[..., 1:]
    s = np.linalg.norm(xyz, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, w)
    scale = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0)
    return xyz * scale


def attitude_error_frd(q_nb_measured: ArrayLike, q_nb_predicted: ArrayLike) -> Array:
    """Rotation vector (rad, FRD of the prediction) taking the predicted attitude to the measured one."""
    return quat_to_rotvec(quat_multiply(quat_conjugate(q_nb_predicted), q_nb_measured))


def quat_integrate(q_nb: ArrayLike, omega_frd_rad_s: ArrayLike, dt_s: ArrayLike) -> Array:
    """Propagate ``q_nb`` by a constant body rate over ``dt_s`` (exact for constant rate)."""
    dt = np.asarray(dt_s, dtype=float)[..., None]
    dq = quat_from_rotvec(np.asarray(omega_frd_rad_s, dtype=float) * dt)
    return quat_normalize(quat_multiply(q_nb, dq))


quat_multiply_unit = kernel.quat_multiply_unit
"""Scalar ``normalize(a * b)`` with a non-negative scalar part, on floats (``aw, ax, ay, az, bw, bx, by, bz``):
the streaming twin of ``quat_normalize(quat_multiply(a, b))``, compiled in ``kernel`` (numpy's per-call
overhead on one quaternion costs more than the arithmetic)."""


def as_scipy_rotation(q_nb: ArrayLike):
    """``scipy.spatial.transform.Rotation`` of ``q_nb`` (converts scalar-first to scalar-last)."""
    from scipy.spatial.transform import Rotation  # scipy.spatial only for this helper (start-up cost)

    q = np.asarray(q_nb, dtype=float)
    return Rotation.from_quat(np.concatenate((q[..., 1:], q[..., :1]), axis=-1))
