"""VehicleClock: the vehicle's boot clock mapped onto ours from TIMESYNC round trips, drift included."""

import numpy as np
import pytest

from groundstation.link.timesync import VehicleClock

BOOT_OFFSET_S = -40.5  # the vehicle booted 40.5 s after our monotonic clock's origin


def exchange(clock, host_s, skew, rng, queue_s=0.0):
    """One request sent at host_s, answered by a vehicle whose clock runs (1 + skew) as fast."""
    out = rng.uniform(0.0002, 0.0004) + queue_s
    back = rng.uniform(0.0002, 0.0004)
    vehicle_s = (host_s + out) * (1 + skew) + BOOT_OFFSET_S
    return clock.on_reply(int(vehicle_s * 1e9), int(host_s * 1e9), int((host_s + out + back) * 1e9))


def test_not_synced_until_a_reply():
    clock = VehicleClock()
    assert not clock.synced and clock.to_local_s(10.0) is None
    assert not clock.on_reply(0, 1, 2)  # a request, not a reply
    assert not clock.synced


@pytest.mark.parametrize("skew_ppm", [0.0, 1600.0, -800.0])
def test_drift_is_tracked_for_minutes(skew_ppm):
    rng = np.random.default_rng(4)
    clock = VehicleClock()
    skew = skew_ppm * 1e-6
    errors = []
    for k in range(600):  # 1 Hz for ten minutes, with queueing spikes now and then
        host = 1000.0 + k
        exchange(clock, host, skew, rng, queue_s=0.02 if k % 7 == 3 else 0.0)
        if k >= 5:
            vehicle = host * (1 + skew) + BOOT_OFFSET_S
            errors.append(clock.to_local_s(vehicle) - host)
    assert np.max(np.abs(errors)) < 0.001  # a pose's age right to a millisecond
    assert clock.skew_ppm == pytest.approx(skew_ppm, abs=20)


def test_queueing_spikes_do_not_move_the_offset():
    rng = np.random.default_rng(5)
    clock = VehicleClock()
    for k in range(20):
        exchange(clock, 50.0 + 0.1 * k, 0.0, rng)
    before = clock.to_local_s(60.0 + BOOT_OFFSET_S)
    for k in range(5):
        exchange(clock, 52.0 + 0.1 * k, 0.0, rng, queue_s=0.05)  # five late replies
    assert clock.to_local_s(60.0 + BOOT_OFFSET_S) == pytest.approx(before, abs=2e-4)
