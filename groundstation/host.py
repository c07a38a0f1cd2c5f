"""The computer the ground station runs on: how soon its CPUs wake up ([host] cpu_latency_us).

A tick starts when a mocap datagram wakes the process. An idle CPU that has halted takes its time
to come back, and in a virtual machine its halt is an exit to the host, after which the tick runs
on cold caches: on the 2-core benchmark VM every part of a tick cost 2.5-3.5 times what it costs
in a hot loop (BENCHMARKS.md). Linux's PM QoS interface bounds that: while a process holds
/dev/cpu_dma_latency open with a value written to it, no CPU enters an idle state slower to leave
than that many µs; at 0 idle CPUs poll instead of halting (what cyclictest and PREEMPT_RT set-ups
do). The kernel drops the request when the file is closed, by `release()` or by the process
ending however it ends, so a crashed daemon never leaves the machine spinning.
"""

from __future__ import annotations

import os
import struct

CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"


class CpuLatencyRequest:
    """A held PM QoS CPU-latency request (an open /dev/cpu_dma_latency)."""

    def __init__(self, fd: int):
        self._fd: int | None = fd

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        """Give the request back: the CPUs may halt again."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def request_cpu_latency(latency_us: int, device: str = CPU_LATENCY_DEVICE) -> tuple[CpuLatencyRequest | None, str]:
    """Hold "wake within `latency_us` µs" until release(): (the request, or None if it could not
    be made, and the line the daemon logs either way). `latency_us` < 0 asks nothing."""
    if latency_us < 0:
        return None, ""
    try:
        fd = os.open(device, os.O_WRONLY)
    except OSError as exc:
        why = "needs root or a udev rule giving this user write access" if isinstance(exc, PermissionError) \
            else exc.strerror or str(exc)
        return None, (f"[host] cpu_latency_us = {latency_us}: {device} not opened ({why}); "
                      "the CPUs keep their idle states")
    try:
        os.write(fd, struct.pack("=i", latency_us))  # the binary form: a native 32-bit integer
    except OSError as exc:
        os.close(fd)
        return None, f"[host] cpu_latency_us = {latency_us}: {device} refused it ({exc.strerror}); the CPUs keep their idle states"
    what = "idle CPUs poll instead of halting" if latency_us == 0 else f"no idle state slower than {latency_us} µs to leave"
    return CpuLatencyRequest(fd), f"CPU wake-up latency held at {latency_us} µs while flying ({what})"
