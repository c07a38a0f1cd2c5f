import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from groundstation import frames

vec3 = st.lists(st.floats(-6.0, 6.0), min_size=3, max_size=3).map(np.array)


@settings(max_examples=200, deadline=None)
@given(vec3, vec3)
def test_matches_scipy(a, b):
    qa, qb = frames.quat_exp(a), frames.quat_exp(b)
    ra, rb = Rotation.from_rotvec(a), Rotation.from_rotvec(b)
    np.testing.assert_allclose(frames.quat_to_rotmat(qa), ra.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(frames.quat_to_rotmat(frames.quat_mul(qa, qb)), (ra * rb).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(frames.quat_to_rotmat(frames.rotmat_to_quat(ra.as_matrix())), ra.as_matrix(), atol=1e-12)
    back = frames.quat_to_rotmat(frames.quat_exp(frames.quat_log(qa)))
    np.testing.assert_allclose(back, ra.as_matrix(), atol=1e-12)
    assert np.linalg.norm(frames.quat_log(qa)) <= np.pi + 1e-12


def test_euler_is_zyx_like_mavlink_attitude():
    q = frames.quat_from_euler(0.1, -0.2, 3.0)
    np.testing.assert_allclose(frames.euler_frd(q), [0.1, -0.2, 3.0], atol=1e-12)
    r = Rotation.from_euler("ZYX", [3.0, -0.2, 0.1])
    np.testing.assert_allclose(frames.quat_to_rotmat(q), r.as_matrix(), atol=1e-12)


def test_body_z_points_down_when_level_and_north_when_pitched_down_90():
    np.testing.assert_allclose(frames.body_z_ned(np.array([1.0, 0, 0, 0])), [0, 0, 1])
    q = frames.quat_from_euler(0.0, -np.pi / 2, 0.0)  # nose down 90°: belly faces north... forward
    np.testing.assert_allclose(frames.body_z_ned(q), [-1, 0, 0], atol=1e-12)
