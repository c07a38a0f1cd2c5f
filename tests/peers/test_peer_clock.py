"""The adapters' shared clock mapping and frame accounting, and the MAVSDK URL translation."""

import pytest

from groundstation.link.mavsdk_link import mavsdk_url
from groundstation.mocap.base import MocapStats
from groundstation.mocap.clock import FrameTracker, RemoteClock


def test_remote_clock_takes_the_fastest_frame_and_ignores_late_wakeups():
    clock = RemoteClock(min_latency_s=0.005)
    offset = 1000.0  # our monotonic clock minus the remote one
    delays = [0.004, 0.009, 0.0, 0.030, 0.0, 0.015]  # delay beyond min_latency_s
    for i, d in enumerate(delays):
        remote = 10.0 + 0.01 * i
        t = clock.to_local(remote, remote + offset + 0.005 + d)
        # from the third frame on (the fastest so far), the capture time is exact despite late arrivals
        if i >= 2:
            assert t == pytest.approx(remote + offset, abs=1e-9)


def test_remote_clock_restarts_when_the_remote_clock_jumps():
    clock = RemoteClock()
    clock.to_local(100.0, 5100.0)
    assert clock.to_local(0.5, 5100.6) == pytest.approx(5100.6)  # a new QTM measurement from 0
    assert clock.resets == 1


def test_frame_tracker_counts_gaps_repeats_and_lost_events():
    stats = MocapStats()
    f = FrameTracker(stats)
    assert f.frame(1000) and f.frame(1001) and f.frame(1005)
    assert stats.dropped == 3
    assert not f.frame(1005) and not f.frame(1004)  # repeated, late
    assert f.frame(3)  # far back: the system restarted its numbering, not a drop
    assert stats.dropped == 3
    for tracked in (True, False, False, True, False):
        f.tracking(tracked)
    assert stats.tracking_lost == 2


@pytest.mark.parametrize("url, expected", [
    ("udpin:0.0.0.0:14540", "udpin://0.0.0.0:14540"),
    ("udpin::14540", "udpin://0.0.0.0:14540"),  # MAVSDK rejects udpin://:14540
    ("udpout:10.0.0.2:14550", "udpout://10.0.0.2:14550"),
    ("tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
    ("/dev/ttyACM0,921600", "serial:///dev/ttyACM0:921600"),
    ("udpin://0.0.0.0:14540", "udpin://0.0.0.0:14540"),
])
def test_mavsdk_url(url, expected):
    assert mavsdk_url(url) == expected


@pytest.mark.parametrize("skew", [0.0016, -0.0016, 0.0])
def test_remote_clock_follows_a_drifting_clock(skew):
    """A vehicle clock running 0.16 % slow or fast (PX4 SITL in lockstep), jittery delays: the capture
    time stays right to ~1 ms over minutes, where a fixed offset would be ~30 ms off."""
    import numpy as np

    rng = np.random.default_rng(2)
    clock = RemoteClock()
    worst = 0.0
    for i in range(120 * 50):  # two minutes at 50 Hz
        capture = 500.0 + 0.02 * i  # our clock
        remote = 3.0 + (capture - 500.0) * (1 - skew)
        delay = 0.001 + rng.exponential(0.002)
        t = clock.to_local(remote, capture + delay)
        if i > 50 * 30:
            worst = max(worst, abs(t - capture))
    assert worst < 0.0015
