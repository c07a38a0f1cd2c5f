"""The computer the ground station runs on: how soon its CPUs wake up ([host] cpu_latency_us), and
whether its processes run ahead of everything else on it ([host] realtime_priority).

A tick starts when a mocap datagram wakes the process. An idle CPU that has halted takes its time
to come back, and in a virtual machine its halt is an exit to the host, after which the tick runs
on cold caches: on the 2-core benchmark VM every part of a tick cost 2.5-3.5 times what it costs
in a hot loop (BENCHMARKS.md). Linux's PM QoS interface bounds that: while a process holds
/dev/cpu_dma_latency open with a value written to it, no CPU enters an idle state slower to leave
than that many µs; at 0 idle CPUs poll instead of halting (what cyclictest and PREEMPT_RT set-ups
do). The kernel drops the request when the file is closed, by `release()` or by the process
ending however it ends, so a crashed daemon never leaves the machine spinning.

A tick also waits when its datagram arrives while another process has the CPU: Linux's fair
scheduler lets that one finish its slice (milliseconds) before the woken daemon runs, and a
worker's vehicles wait in turn. Under SCHED_FIFO the daemon preempts every normal process the
moment its datagram wakes it (the policy PX4's own SITL threads, cyclictest and ros2_control
use); the kernel's RT throttling still leaves ordinary processes 5 % of each CPU
(/proc/sys/kernel/sched_rt_runtime_us), so a saturated fleet makes the rest of the machine slow,
the operator's screen with it. Each process of a fleet asks for itself, SCHED_RESET_ON_FORK set:
nothing the daemon starts inherits it.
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


def request_realtime(priority: int) -> str:
    """Run this process under SCHED_FIFO at `priority` (1-99) from now on; 0 asks nothing. The line
    the daemon logs ("" when nothing was asked); the process keeps its policy when refused."""
    if priority <= 0:
        return ""
    if not hasattr(os, "SCHED_FIFO"):
        return f"[host] realtime_priority = {priority}: this system has no SCHED_FIFO; normal scheduling"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
    except PermissionError:
        return (f"[host] realtime_priority = {priority}: refused (needs root, CAP_SYS_NICE or an rtprio limit, "
                "e.g. /etc/security/limits.conf); normal scheduling")
    except OSError as exc:
        return f"[host] realtime_priority = {priority}: refused ({exc.strerror}); normal scheduling"
    return f"real-time priority {priority} (SCHED_FIFO): ticks preempt the machine's other processes"
