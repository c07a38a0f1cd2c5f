"""Each real system's frame conversion on known poses, against expectations computed here with
scipy from the systems' documented axes (typed out below, not taken from groundstation.frames).

NED poses: identity, yawed 90°, rolled 90°, pitched 30°, a combined rotation and a translated one.
Each is written the way the system would stream it, fed through the adapter's conversion, and must
come back as the same NED position and FRD→NED rotation (quaternions compared up to sign).
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from groundstation.mocap import libmotioncapture, natnet, qualisys
from groundstation.mocap.vehicle_telemetry import VehicleTelemetryMocap

# The systems' world axes expressed in NED (columns = the system's x, y, z), from their documentation:
# Qualisys QTM / Vicon: x forward, y left, z up.   OptiTrack Motive (default): x, y up, z (right-handed).
Z_UP = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]], float)  # x→north, y→west, z→up
Y_UP = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)  # x→north, y→up, z→east

POSES = {  # name: (position NED m, rotation FRD→NED as scipy Rotation)
    "identity": ((0.0, 0.0, 0.0), Rotation.identity()),
    "yawed 90": ((0.0, 0.0, 0.0), Rotation.from_euler("ZYX", [90, 0, 0], degrees=True)),
    "rolled 90": ((0.0, 0.0, 0.0), Rotation.from_euler("ZYX", [0, 0, 90], degrees=True)),
    "pitched 30": ((0.0, 0.0, 0.0), Rotation.from_euler("ZYX", [0, 30, 0], degrees=True)),
    "combined": ((0.0, 0.0, 0.0), Rotation.from_euler("ZYX", [-120, 20, -40], degrees=True)),
    "translated": ((1.2, -0.7, -1.5), Rotation.from_euler("ZYX", [35, -10, 5], degrees=True)),
}


def as_system(c: np.ndarray, p_ned, r_ned: Rotation):
    """The pose as a system with axes C streams it: v_sys = C^T v_ned, R_sys = C^T R_ned C."""
    return c.T @ np.asarray(p_ned), Rotation.from_matrix(c.T @ r_ned.as_matrix() @ c)


def assert_same_pose(p, q_wxyz, p_ned, r_ned: Rotation):
    np.testing.assert_allclose(p, p_ned, atol=1e-6)
    x, y, z, w = r_ned.as_quat()
    expected = np.array([w, x, y, z])
    assert min(np.abs(q_wxyz - expected).max(), np.abs(q_wxyz + expected).max()) < 1e-6, (q_wxyz, expected)


@pytest.mark.parametrize("name", POSES)
def test_qualisys_z_up_mm_and_column_major_matrix(name):
    p_ned, r_ned = POSES[name]
    p_sys, r_sys = as_system(Z_UP, p_ned, r_ned)
    matrix_column_major = r_sys.as_matrix().flatten(order="F")  # QTM's nine floats: m[3 j + i] = R[i, j]
    p, q = qualisys.to_ned(p_sys * 1000.0, matrix_column_major)
    assert_same_pose(p, q, p_ned, r_ned)


@pytest.mark.parametrize("name", POSES)
@pytest.mark.parametrize("up", ["y", "z"])
def test_natnet_quaternion_xyzw(name, up):
    p_ned, r_ned = POSES[name]
    p_sys, r_sys = as_system(Y_UP if up == "y" else Z_UP, p_ned, r_ned)
    p, q = natnet.to_ned(p_sys, r_sys.as_quat(), up)  # NatNet sends qx, qy, qz, qw
    assert_same_pose(p, q, p_ned, r_ned)


@pytest.mark.parametrize("name", POSES)
@pytest.mark.parametrize("up", ["y", "z"])
def test_libmotioncapture_quaternion_wxyz(name, up):
    p_ned, r_ned = POSES[name]
    p_sys, r_sys = as_system(Y_UP if up == "y" else Z_UP, p_ned, r_ned)
    x, y, z, w = r_sys.as_quat()
    p, q = libmotioncapture.to_ned(p_sys, (w, x, y, z), up)
    assert_same_pose(p, q, p_ned, r_ned)


@pytest.mark.parametrize("name", POSES)
def test_px4_y_up_recipe_is_the_same_conversion(name):
    """PX4's OptiTrack recipe: x = x, y = z, z = −y on the position and on the quaternion's vector
    part (w kept). Derived: C_Y is a proper rotation (det +1), so R' = C R Cᵀ has the quaternion
    (w, C v): C v = (vx, vz, −vy). Checked here against the adapter, as numbers."""
    assert np.linalg.det(Y_UP) == pytest.approx(1.0)
    p_ned, r_ned = POSES[name]
    p_sys, r_sys = as_system(Y_UP, p_ned, r_ned)
    qx, qy, qz, qw = r_sys.as_quat()
    p, q = natnet.to_ned(p_sys, (qx, qy, qz, qw), "y")
    np.testing.assert_allclose(p, [p_sys[0], p_sys[2], -p_sys[1]], atol=1e-9)
    recipe = np.array([qw, qx, qz, -qy])
    assert min(np.abs(q - recipe).max(), np.abs(q + recipe).max()) < 1e-9


@pytest.mark.parametrize("name", POSES)
def test_z_up_recipe_x_minus_y_minus_z(name):
    p_ned, r_ned = POSES[name]
    p_sys, r_sys = as_system(Z_UP, p_ned, r_ned)
    qx, qy, qz, qw = r_sys.as_quat()
    p, q = libmotioncapture.to_ned(p_sys, (qw, qx, qy, qz), "z")
    np.testing.assert_allclose(p, [p_sys[0], -p_sys[1], -p_sys[2]], atol=1e-9)
    recipe = np.array([qw, qx, -qy, -qz])
    assert min(np.abs(q - recipe).max(), np.abs(q + recipe).max()) < 1e-9


def test_what_the_axes_mean():
    """Physical checks: a body turned towards a system's +y (left, Z-up) has its nose west in NED;
    Motive's +z (Y-up) is east; a height above the floor is negative down."""
    nose_left = Rotation.from_euler("z", 90, degrees=True)  # in the Z-up system: x → y (left)
    x, y, z, w = nose_left.as_quat()
    p, q = qualisys.to_ned([0.0, 0.0, 1000.0], Rotation.from_quat([x, y, z, w]).as_matrix().flatten(order="F"))
    nose_ned = Rotation.from_quat([q[1], q[2], q[3], q[0]]).apply([1, 0, 0])
    np.testing.assert_allclose(nose_ned, [0, -1, 0], atol=1e-9)  # west
    np.testing.assert_allclose(p, [0, 0, -1], atol=1e-9)  # 1 m up
    p, _ = natnet.to_ned([0.0, 1.0, 2.0], (0, 0, 0, 1), "y")  # 1 m up, 2 m along Motive's z
    np.testing.assert_allclose(p, [0, 2, -1], atol=1e-9)  # 2 m east, 1 m up


class _Msg:
    def __init__(self, kind, **fields):
        self._kind = kind
        self.__dict__.update(fields)

    def get_type(self):
        return self._kind


@pytest.mark.parametrize("name", POSES)
def test_vehicle_telemetry_is_already_ned(name):
    """ATTITUDE_QUATERNION + LOCAL_POSITION_NED pass through unchanged (same time_boot_ms)."""
    p_ned, r_ned = POSES[name]
    x, y, z, w = r_ned.as_quat()
    a = VehicleTelemetryMocap("quad1", 100.0)
    a._on_message(_Msg("ATTITUDE_QUATERNION", time_boot_ms=1000, q1=w, q2=x, q3=y, q4=z,
                       rollspeed=0.0, pitchspeed=0.0, yawspeed=0.0))
    a._on_position(_Msg("LOCAL_POSITION_NED", time_boot_ms=1000, x=p_ned[0], y=p_ned[1], z=p_ned[2]), 5.0)
    pose = a._queue._queue.get_nowait()
    assert_same_pose(pose.position_ned_m, pose.q_frd_to_ned, p_ned, r_ned)


def test_vehicle_telemetry_carries_the_attitude_to_the_position_time():
    """An attitude 10 ms older than the position is propagated with its own body rates."""
    a = VehicleTelemetryMocap("quad1", 100.0)
    rates = np.array([0.5, -0.2, 1.0])
    a._on_message(_Msg("ATTITUDE_QUATERNION", time_boot_ms=990, q1=1.0, q2=0.0, q3=0.0, q4=0.0,
                       rollspeed=rates[0], pitchspeed=rates[1], yawspeed=rates[2]))
    a._on_position(_Msg("LOCAL_POSITION_NED", time_boot_ms=1000, x=0.0, y=0.0, z=-1.0), 5.0)
    pose = a._queue._queue.get_nowait()
    assert_same_pose(pose.position_ned_m, pose.q_frd_to_ned, (0, 0, -1), Rotation.from_rotvec(rates * 0.010))
