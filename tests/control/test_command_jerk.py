import numpy as np
import pytest

from groundstation.control.command_jerk import CommandJerk, wanted

DT = 0.01


def _run(jerk: CommandJerk, ticks: int, accel_ref, cancelled, ref_jerk=None) -> np.ndarray:
    out = None
    for k in range(ticks):
        out = jerk.update(DT, accel_ref(k * DT), cancelled(k * DT), ref_jerk)
    return out


def test_a_growing_push_is_fed_forward_as_the_jerk_of_the_ask():
    # a_r = f̂/M and the cancelled f̂/m, as a 3 N/s push on a 1 kg vehicle with M = 0.5 asks
    push = np.array([3.0, 0.0, -1.0])
    jerk = CommandJerk(0.1)
    out = _run(jerk, 100, lambda t: push * t / 0.5, lambda t: push * t / 1.0)
    np.testing.assert_allclose(out, push * (1 / 0.5 - 1 / 1.0), rtol=1e-3)  # after 10 filter constants
    # and 1 − 1/e of the way there after one filter constant (first-order)
    fresh = CommandJerk(0.1)
    early = _run(fresh, 11, lambda t: push * t / 0.5, lambda t: push * t / 1.0)
    assert early[0] == pytest.approx(3.0 * (1 - np.exp(-1.0)), rel=0.06)


def test_a_reference_with_its_own_jerk_keeps_it_and_adds_the_cancelled_forces():
    jerk = CommandJerk(0.1)
    own = np.array([0.0, -2.0, 0.0])
    out = _run(jerk, 200, lambda t: np.array([5.0 * t, 0.0, 0.0]), lambda t: np.array([0.0, 0.0, 4.0 * t]), own)
    # the reference's own jerk replaces its derivative (5 m/s³ on x is not added); −d(f̂/m)/dt is
    np.testing.assert_allclose(out, [0.0, -2.0, -4.0], atol=1e-6)


def test_steady_inputs_feed_nothing_and_reset_forgets():
    jerk = CommandJerk(0.1)
    _run(jerk, 50, lambda t: np.array([t, 0.0, 0.0]), lambda t: np.zeros(3))
    jerk.reset()
    # the first tick after a reset has no previous value: no derivative, whatever the step
    out = jerk.update(DT, np.array([9.0, 9.0, 9.0]), np.ones(3), None)
    np.testing.assert_array_equal(out, np.zeros(3))
    out = _run(jerk, 100, lambda t: np.array([9.0, 9.0, 9.0]), lambda t: np.ones(3))
    np.testing.assert_allclose(out, np.zeros(3), atol=1e-12)


@pytest.mark.parametrize("mode, vehicle_kg, expected", [
    ("auto", 0.25, True), ("auto", 0.5, False), ("auto", 1.08, False),
    ("on", 2.0, True), ("off", 0.25, False),
])
def test_auto_feeds_forward_only_on_a_vehicle_lighter_than_the_lightest_m(mode, vehicle_kg, expected):
    on, why = wanted(mode, vehicle_kg, [0.5, 0.5, 0.8])
    assert on is expected
    assert why.startswith(f"jerk feed-forward {'on' if expected else 'off'}")
    assert ("configured" in why) == (mode != "auto")
