"""PX4's control allocation for a quadrotor and its THR_MDL_FAC inverse (sim_bridge.allocation)."""

from __future__ import annotations

import numpy as np
import pytest

from sim_bridge.allocation import ControlAllocator, thrust_model_signal

# PX4's ControlAllocationSequentialDesaturationTest.cpp (MC_AIRMODE 0, roll/pitch/yaw not normalized):
# rotors at (1, 1), (-1, 1), (-1, -1), (1, -1) m with KM 1, -1, 1, -1. (roll, pitch, yaw, thrust) -> motors.
PX4_QUAD_X = ((1, -1, -1, 1), (1, 1, -1, -1), (1, -1, 1, -1))
PX4_VECTORS = [
    ((0.0, 0.0, 0.0, 0.45), (0.45, 0.45, 0.45, 0.45)),
    ((1.0, 0.0, 0.0, 0.5), (0.25, 0.25, 0.75, 0.75)),
    ((0.0, -1.0, 0.0, 0.5), (0.25, 0.75, 0.75, 0.25)),
    ((0.0, 0.0, 1.0, 0.5), (0.75, 0.25, 0.75, 0.25)),
    ((0.0, 1.0, 0.0, 1.0), (1.0, 0.5, 0.5, 1.0)),
    ((0.0, 0.0, 1.0, 1.0), (1.0, 0.7, 1.0, 0.7)),  # yaw kept at 30 % authority at full thrust
    ((0.0, 0.0, 1.0, 3.2), (1.0, 0.7, 1.0, 0.7)),  # thrust reduced for yaw
    ((0.0, 2.0, 0.0, 3.0), (1.0, 0.0, 0.0, 1.0)),  # thrust reduced for pitch
    ((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)),  # no thrust: no axis is allocated
    ((-0.05, 0.0, 0.0, 1.0), (1.0, 1.0, 0.975, 0.975)),
    ((0.05, 0.05, -0.025, 0.1), (0.09375, 0.08125, 0.09375, 0.13125)),
    ((0.2, 0.05, 0.09, 1.0), (0.9225, 0.8525, 0.9975, 0.9775)),
    ((-0.125, 0.02, 0.04, 1.0), (1.0, 0.97, 0.9275, 0.9175)),
    ((1.0, 0.0, 0.0, 0.1), (0.0, 0.0, 0.2, 0.2)),
]


@pytest.mark.parametrize(("control", "expected"), PX4_VECTORS)
def test_allocation_gives_px4s_own_test_vectors(control: tuple, expected: tuple) -> None:
    allocator = ControlAllocator(*PX4_QUAD_X, normalize_rpy=False)
    assert allocator.allocate(*control) == pytest.approx(expected, abs=1e-6)


def test_multirotor_normalization_and_px4s_motor_order() -> None:
    """With roll/pitch/yaw normalized (PX4's multirotor), a square X mixes 0.707 roll and pitch and
    1.0 yaw per unit; + roll lowers the right rotors (0, 3), + pitch raises the front (0, 2), + yaw
    the CCW ones (0, 1)."""
    allocator = ControlAllocator((0.159, -0.159, 0.159, -0.159), (0.159, -0.159, -0.159, 0.159), (0.05, 0.05, -0.05, -0.05))
    hover = [0.5] * 4
    assert allocator.allocate(0.0, 0.0, 0.0, 0.5) == pytest.approx(hover)
    r = 0.5 ** 0.5 * 0.1
    assert allocator.allocate(0.1, 0.0, 0.0, 0.5) == pytest.approx([0.5 - r, 0.5 + r, 0.5 + r, 0.5 - r])
    assert allocator.allocate(0.0, 0.1, 0.0, 0.5) == pytest.approx([0.5 + r, 0.5 - r, 0.5 + r, 0.5 - r])
    assert allocator.allocate(0.0, 0.0, 0.1, 0.5) == pytest.approx([0.6, 0.6, 0.4, 0.4])
    assert allocator.saturated_positive == allocator.saturated_negative == (False, False, False)
    # more yaw than the rotors have at full thrust: flagged for the rate controller's anti-windup
    allocator.allocate(0.0, 0.0, 2.0, 0.95)
    assert allocator.saturated_positive == (False, False, True) and allocator.saturated_negative == (False, False, False)


@pytest.mark.parametrize("factor", [0.0, 0.3, 0.5, 1.0])
def test_thr_mdl_fac_inverse_gives_the_signal_of_the_modelled_thrust(factor: float) -> None:
    for rel_thrust in np.linspace(0.0, 1.0, 21):
        s = thrust_model_signal(float(rel_thrust), factor)
        assert 0.0 <= s <= 1.0
        assert factor * s * s + (1.0 - factor) * s == pytest.approx(rel_thrust, abs=1e-12)
    if factor > 0.0:
        assert thrust_model_signal(0.5, factor) > 0.5  # a curve bent up needs more signal for half thrust




def test_a_geometry_without_yaw_authority_is_refused() -> None:
    with pytest.raises(ValueError, match="cannot make roll, pitch and yaw torque"):
        ControlAllocator((0.2, -0.2, 0.2, -0.2), (0.2, -0.2, -0.2, 0.2), (0.05, 0.05, 0.05, 0.05000000074505806))
