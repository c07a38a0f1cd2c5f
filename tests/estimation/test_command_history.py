"""The estimator's record of the commands: exact time averages, each command from when it took effect."""

import pytest

from groundstation.estimation import CommandHistory


def test_the_mean_over_an_interval_weighs_each_command_by_the_time_it_was_in_force():
    h = CommandHistory()
    h.append(0.0, 0.5, (0.0, 0.0, 0.0))
    h.append(1.0, 0.7, (1.0, -1.0, 0.5))
    u, w = h.mean(0.5, 1.5)
    assert u == pytest.approx(0.6) and w == pytest.approx((0.5, -0.5, 0.25))


def test_with_a_delay_each_command_takes_effect_that_much_later():
    h = CommandHistory(delay_s=0.02)
    h.append(0.0, 0.5, (0.0, 0.0, 0.0))
    h.append(1.0, 0.7, (1.0, 0.0, 0.0))
    assert h.mean(0.99, 1.02)[0] == pytest.approx(0.5)  # sent at 1.0, not yet in force
    u, w = h.mean(1.0, 1.04)
    assert u == pytest.approx(0.6) and w[0] == pytest.approx(0.5)


def test_a_shorter_delay_later_never_puts_a_command_before_the_last():
    h = CommandHistory(delay_s=0.05)
    h.append(1.0, 0.5, (0.0, 0.0, 0.0))  # in force from 1.05
    h.delay_s = 0.0
    h.append(1.01, 0.9, (0.0, 0.0, 0.0))  # would be 1.01: held at 1.05
    assert h.mean(1.04, 1.05)[0] == pytest.approx(0.5)
    assert h.mean(1.05, 1.06)[0] == pytest.approx(0.9)
