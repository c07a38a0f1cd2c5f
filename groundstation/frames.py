"""Rotations and frames: the one place for quaternion maths and frame conversions.

Conventions used everywhere in the ground station:
- world frame NED (x north, y east, z down), body frame FRD (x forward, y right, z down);
- quaternions are (w, x, y, z) arrays, Hamilton product, and `q` rotates body FRD vectors into the
  world NED frame: v_ned = R(q) v_frd;
- rotation vectors (axis * angle, rad) parametrise small attitude errors in the body frame:
  q = q_ref ⊗ exp(δθ).
All functions accept arrays with leading batch dimensions (..., 4) / (..., 3) so the estimator can
push every sigma point through one call. A single quaternion or vector takes a plain-float path
(same formulas): numpy costs ~5 µs per call on 4 numbers, which the per-tick controller would pay
dozens of times.
"""

from __future__ import annotations

import math

import numpy as np
from numba.extending import register_jitable

# The plain-float helpers below are also callable from compiled code (the estimator's kernel, the
# position law): the same source, compiled where the caller is, Python everywhere else.
_jitable = register_jitable(error_model="numpy")

E3 = np.array([0.0, 0.0, 1.0])  # world "down" in NED; gravity acts along +E3
GRAVITY_M_S2 = 9.80665


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.ndim == 1 and b.ndim == 1:
        return np.array(quat_mul_f(a.tolist(), b.tolist()))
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


def quat_conj(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with w >= 0 (the hemisphere is fixed so differences never wrap by 2π)."""
    q = np.asarray(q, float)
    if q.ndim == 1:
        return np.array(quat_normalize_f(q.tolist()))
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternion of a rotation vector (rad), exact for any angle."""
    v = np.asarray(rotvec, float)
    if v.ndim == 1:
        return np.array(quat_exp_f(*v.tolist()))
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(x/2)/x with its series near 0, so tiny angles keep full precision
    small = angle < 1e-8
    scale = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / np.where(small, 1.0, angle))
    return np.concatenate((np.cos(half), v * scale), axis=-1)


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector (rad) of a unit quaternion, angle in [0, π] (q and −q give the same)."""
    q = np.asarray(q, float)
    if q.ndim == 1:
        return np.array(quat_log_f(q.tolist()))
    q = quat_normalize(q)
    w = np.clip(q[..., :1], -1.0, 1.0)
    vec = q[..., 1:]
    s = np.linalg.norm(vec, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, w)
    # near the identity angle/s → 2/w (w ≈ 1 there, so neither division can blow up)
    small = s < 1e-8
    scale = np.where(small, 2.0 / np.where(small, w, 1.0), angle / np.where(small, 1.0, s))
    return vec * scale


def rotmat_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method, stable for any angle)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(r, float).tolist()
    tr = m00 + m11 + m22
    i = max(range(4), key=(tr, m00, m11, m22).__getitem__)
    if i == 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = [0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s]
    elif i == 1:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = [(m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s]
    elif i == 2:
        s = 2.0 * math.sqrt(1.0 - m00 + m11 - m22)
        q = [(m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s]
    else:
        s = 2.0 * math.sqrt(1.0 - m00 - m11 + m22)
        q = [(m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s]
    return quat_normalize(np.array(q))


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (..., 3, 3) taking body FRD vectors to world NED."""
    q = np.asarray(q, float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        (
            np.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)), -1),
            np.stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), -1),
            np.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), -1),
        ),
        axis=-2,
    )


def rotate(q: np.ndarray, v_body: np.ndarray) -> np.ndarray:
    """v_ned = R(q) v_frd."""
    return np.einsum("...ij,...j->...i", quat_to_rotmat(q), v_body)


def body_z_ned(q: np.ndarray) -> np.ndarray:
    """The body FRD z axis (pointing down through the vehicle's belly) expressed in NED: R(q) e3."""
    q = np.asarray(q, float)
    if q.ndim == 1:
        w, x, y, z = q.tolist()
        return np.array((2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)))
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack((2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)), axis=-1)


def euler_frd(q: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) in rad, aerospace ZYX order, as MAVLink's ATTITUDE reports them."""
    q = np.asarray(q, float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack((roll, pitch, yaw), axis=-1)


def quat_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Unit quaternion from ZYX (yaw, then pitch, then roll) Euler angles in rad."""
    qz = quat_exp(np.array([0.0, 0.0, yaw]))
    qy = quat_exp(np.array([0.0, pitch, 0.0]))
    qx = quat_exp(np.array([roll, 0.0, 0.0]))
    return quat_normalize(quat_mul(quat_mul(qz, qy), qx))


def yaw_of(q: np.ndarray) -> float:
    return float(euler_frd(q)[..., 2])


def wrap_pi(angle: np.ndarray | float) -> np.ndarray | float:
    """Angle wrapped into [−π, π)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


# ---- motion-capture frames --------------------------------------------------------------------
# A mocap system's world and body axes, expressed in NED / FRD: v_ned = C v_mocap. Both are proper
# rotations (det +1), so a rigid body defined in the mocap software with its axes along the world's
# (vehicle level, nose along the mocap +x axis) gets the same matrix for its body axes (→ FRD).
Z_UP_TO_NED = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # x fwd, y left, z up (Qualisys, Vicon)
Y_UP_TO_NED = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # x, y up, z (OptiTrack Motive default)


def mocap_to_ned(c: np.ndarray, position: np.ndarray, q_body_to_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A mocap pose (position and body→world quaternion in the system's axes) in NED / FRD.

    p_ned = C p and R_frd→ned = C R C^T, i.e. q' = q_C ⊗ q ⊗ q_C*: for a proper C this keeps w and
    rotates the quaternion's vector part by C (PX4's Y-up recipe x=x, y=z, z=−y on both)."""
    c = np.asarray(c, float)
    q_c = rotmat_to_quat(c)
    q = quat_mul(quat_mul(q_c, np.asarray(q_body_to_world, float)), quat_conj(q_c))
    return c @ np.asarray(position, float), quat_normalize(q)


# ---- plain-float forms for the per-tick controller ---------------------------------------------
# The same formulas as quat_mul / quat_normalize / quat_log / rotmat_to_quat above, on tuples of
# Python floats: the controller calls a dozen of these per tick, and building a 3- or 4-element
# numpy array costs more than the arithmetic (~1 µs each, against ~0.1 µs for a tuple).

@_jitable
def quat_mul_f(a: tuple, b: tuple) -> tuple[float, float, float, float]:
    """quat_mul for 4-tuples of floats."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


@_jitable
def quat_exp_f(x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """quat_exp for a rotation vector given as three floats."""
    angle = math.sqrt(x * x + y * y + z * z)
    scale = 0.5 - angle * angle / 48.0 if angle < 1e-8 else math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), x * scale, y * scale, z * scale)


@_jitable
def quat_normalize_f(q: tuple) -> tuple[float, float, float, float]:
    """quat_normalize (w >= 0) for a 4-tuple of floats."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    n = -n if w / n < 0.0 else n
    return (w / n, x / n, y / n, z / n)


@_jitable
def quat_log_f(q: tuple) -> tuple[float, float, float]:
    """quat_log for a 4-tuple of floats (normalized first, as quat_log does)."""
    w, x, y, z = quat_normalize_f(q)
    w = min(max(w, -1.0), 1.0)
    s = math.sqrt(x * x + y * y + z * z)
    scale = 2.0 / w if s < 1e-8 else 2.0 * math.atan2(s, w) / s
    return (x * scale, y * scale, z * scale)


@_jitable
def rotmat_to_quat_f(m00: float, m01: float, m02: float, m10: float, m11: float, m12: float,
                     m20: float, m21: float, m22: float) -> tuple[float, float, float, float]:
    """rotmat_to_quat for a matrix given as its nine floats, row by row."""
    tr = m00 + m11 + m22
    i, best = 0, tr  # the largest of (tr, m00, m11, m22), the first of equals (as max() picks)
    if m00 > best:
        i, best = 1, m00
    if m11 > best:
        i, best = 2, m11
    if m22 > best:
        i = 3
    if i == 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif i == 1:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif i == 2:
        s = 2.0 * math.sqrt(1.0 - m00 + m11 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 - m00 - m11 + m22)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    return quat_normalize_f(q)
