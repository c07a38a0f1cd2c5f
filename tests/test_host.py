"""[host] cpu_latency_us: the PM QoS request the daemon holds (groundstation/host.py). The kernel's
side (the request held by a real daemon, and given back) is in tests/fleet/test_workers.py."""

from __future__ import annotations

import struct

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
