"""[host] cpu_latency_us: the PM QoS request the daemon holds, and [host] realtime_priority
(groundstation/host.py). The kernel's side in a real fleet (the request held by its parent and
given back; each process under SCHED_FIFO) is in tests/fleet/test_workers.py."""

from __future__ import annotations

import os
import struct
import subprocess
import sys

import pytest

from groundstation import config
from groundstation.host import request_cpu_latency


def test_a_request_writes_the_binary_value_and_is_given_back(tmp_path):
    device = tmp_path / "cpu_dma_latency"  # stands in for the character device: same open/write/close
    device.write_bytes(b"")
    request, line = request_cpu_latency(25, str(device))
    assert request is not None and request.held and "held at 25 µs" in line
    assert struct.unpack("=i", device.read_bytes()) == (25,)
    request.release()
    assert not request.held
    request.release()  # twice is harmless


def test_no_request_and_a_clear_line_when_the_device_cannot_be_opened(tmp_path):
    assert request_cpu_latency(-1, str(tmp_path / "absent")) == (None, "")  # off: nothing asked, nothing said
    request, line = request_cpu_latency(0, str(tmp_path / "absent"))
    assert request is None
    assert "[host] cpu_latency_us = 0" in line and "not opened" in line and "keep their idle states" in line


@pytest.mark.parametrize("value", ["-2", "100001", "0.5", "'zero'"])
def test_a_bad_value_names_the_key(value):
    with pytest.raises(config.ConfigError, match=r"\[host\] cpu_latency_us"):
        config.load(overrides=[f"host.cpu_latency_us={value}"])


REALTIME_PROBE = r"""
import os, subprocess, sys
from groundstation.host import request_realtime
print(repr(request_realtime(int(sys.argv[1]))))
print(os.sched_getscheduler(0))
print(subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                     capture_output=True, text=True, check=True).stdout.strip())
"""


def test_realtime_priority_is_this_process_alone_and_nothing_it_starts():
    """In a process of its own (the kernel's real answer): SCHED_FIFO with SCHED_RESET_ON_FORK where
    this user may, a child it starts back under the normal policy; else a clear line, nothing changed."""
    out = subprocess.run([sys.executable, "-c", REALTIME_PROBE, "3"], capture_output=True, text=True, check=True)
    line, policy, child = out.stdout.splitlines()
    if "SCHED_FIFO" in line:
        assert int(policy) == os.SCHED_FIFO | os.SCHED_RESET_ON_FORK
    else:
        assert "refused" in line and "[host] realtime_priority = 3" in line and int(policy) == os.SCHED_OTHER
    assert int(child) == os.SCHED_OTHER
    off = subprocess.run([sys.executable, "-c", REALTIME_PROBE, "0"], capture_output=True, text=True, check=True)
    assert off.stdout.splitlines() == ["''", str(os.SCHED_OTHER), str(os.SCHED_OTHER)]  # 0: nothing asked


@pytest.mark.parametrize("value, why", [("-1", "must be >= 0"), ("100", "must be <= 99"), ("1.5", "expected an integer")])
def test_a_bad_realtime_priority_names_the_key(value, why):
    with pytest.raises(config.ConfigError, match=rf"\[host\] realtime_priority = {value}: {why}"):
        config.load(overrides=[f"host.realtime_priority={value}"])
