"""Properties of frames.py's quaternion maths that the error-state filter relies on."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation import frames

component = st.floats(-1.0, 1.0, allow_nan=False)
vec3 = st.tuples(component, component, component).map(np.array)
quat = st.tuples(component, component, component, component).map(np.array).filter(
    lambda q: np.linalg.norm(q) > 1e-3).map(frames.quat_normalize)
# rotation vectors up to just below π, where log is the inverse of exp
rotvec = st.tuples(vec3, st.floats(0.0, np.pi - 1e-6)).map(
    lambda va: va[0] / max(np.linalg.norm(va[0]), 1e-12) * va[1] if np.linalg.norm(va[0]) > 1e-9 else np.zeros(3))
tiny_rotvec = vec3.map(lambda v: v * 1e-9)


def _same_rotation(a, b, tol=1e-9):
    return min(np.abs(a - b).max(), np.abs(a + b).max()) < tol


@given(rotvec)
def test_log_inverts_exp(v):
    np.testing.assert_allclose(frames.quat_log(frames.quat_exp(v)), v, atol=1e-9)


@given(tiny_rotvec)
def test_log_inverts_exp_for_tiny_angles(v):
    np.testing.assert_allclose(frames.quat_log(frames.quat_exp(v)), v, rtol=1e-6, atol=1e-20)


@given(quat)
def test_exp_inverts_log(q):
    assert _same_rotation(frames.quat_exp(frames.quat_log(q)), q)
    assert np.linalg.norm(frames.quat_log(q)) <= np.pi + 1e-12


@given(quat, rotvec)
def test_error_state_round_trip(q_ref, delta):
    """δθ = log(q_ref⁻¹ ⊗ (q_ref ⊗ exp(δθ))): what update measures is what predict stored."""
    q = frames.quat_mul(q_ref, frames.quat_exp(delta))
    np.testing.assert_allclose(frames.quat_log(frames.quat_mul(frames.quat_conj(q_ref), q)), delta, atol=1e-8)


@given(quat, quat, quat)
def test_product_is_associative_and_conj_inverts(a, b, c):
    np.testing.assert_allclose(frames.quat_mul(frames.quat_mul(a, b), c),
                               frames.quat_mul(a, frames.quat_mul(b, c)), atol=1e-12)
    np.testing.assert_allclose(frames.quat_mul(a, frames.quat_conj(a)), [1.0, 0.0, 0.0, 0.0], atol=1e-12)


@given(quat, quat, vec3)
def test_rotation_matrix_matches_product_and_sandwich(a, b, v):
    np.testing.assert_allclose(frames.quat_to_rotmat(frames.quat_mul(a, b)),
                               frames.quat_to_rotmat(a) @ frames.quat_to_rotmat(b), atol=1e-12)
    sandwich = frames.quat_mul(frames.quat_mul(a, np.concatenate(([0.0], v))), frames.quat_conj(a))
    np.testing.assert_allclose(sandwich[1:], frames.rotate(a, v), atol=1e-12)
    np.testing.assert_allclose(frames.body_z_ned(a), frames.rotate(a, frames.E3), atol=1e-12)


@given(vec3, st.floats(-3.0, 3.0))
def test_exp_of_parallel_vectors_adds(axis, k):
    np.testing.assert_allclose(frames.quat_mul(frames.quat_exp(axis), frames.quat_exp(k * axis)),
                               frames.quat_exp((1.0 + k) * axis), atol=1e-12)


@settings(max_examples=25)
@given(st.lists(quat, min_size=2, max_size=6), st.lists(rotvec, min_size=2, max_size=6))
def test_batched_calls_equal_one_by_one(qs, vs):
    """The estimator pushes every sigma point through one call: batching must not change results."""
    n = min(len(qs), len(vs))
    q, v = np.array(qs[:n]), np.array(vs[:n])
    batched = frames.quat_log(frames.quat_mul(q, frames.quat_exp(v)))
    single = np.array([frames.quat_log(frames.quat_mul(q[i], frames.quat_exp(v[i]))) for i in range(n)])
    np.testing.assert_allclose(batched, single, rtol=0, atol=1e-15)
