"""When the kernel received a UDP datagram: the time it reached the socket, not the time a busy event
loop got round to reading it (a tick in progress, a fleet's other vehicles).

`enable(sock)` asks the kernel to stamp each datagram it queues; False where it cannot, and callers
then take the time they read it. `stamp_ns(ancillary)` reads the stamp from `recvmsg(…,
ANCILLARY_BYTES)`'s ancillary data: UNIX time (CLOCK_REALTIME) in ns, or None;
`arrival_unix_s(ancillary, read_unix_s)` is that stamp in s, or the read time without one.

Linux's SO_TIMESTAMPNS_NEW (<asm-generic/socket.h>, Linux ≥ 5.1; Python's socket module exports no
name for it) stamps as struct __kernel_timespec, two int64 on every architecture; before 5.1 there
is only SO_TIMESTAMPNS(_OLD), the same two int64 where time_t is 64-bit. Alpha, MIPS, PA-RISC and
SPARC number these options differently: they are asked for only on the machines listed.
"""

from __future__ import annotations

import platform
import socket
import struct
import sys

SO_TIMESTAMPNS_NEW, SO_TIMESTAMPNS_OLD = 64, 35
_MACHINES = ("x86_64", "aarch64", "arm64", "armv7l", "armv8l", "riscv64", "i686", "ppc64le")
SUPPORTED = sys.platform == "linux" and platform.machine() in _MACHINES
_TIMESPEC = struct.Struct("=qq")  # seconds, nanoseconds; the machine's own byte order
_KINDS = (SO_TIMESTAMPNS_NEW, SO_TIMESTAMPNS_OLD) if struct.calcsize("P") == 8 else (SO_TIMESTAMPNS_NEW,)
ANCILLARY_BYTES = socket.CMSG_SPACE(_TIMESPEC.size)


def enable(sock: socket.socket) -> bool:
    """Stamp each datagram `sock` receives; False if this machine or kernel cannot."""
    if not SUPPORTED:
        return False
    for kind in _KINDS:
        try:
            sock.setsockopt(socket.SOL_SOCKET, kind, 1)
            return True
        except OSError:
            continue
    return False


def stamp_ns(ancillary) -> int | None:
    """The receive time (UNIX ns) in recvmsg's ancillary data, None if it carries none."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind in _KINDS and len(data) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(data)
            return sec * 1_000_000_000 + nsec
    return None


def arrival_unix_s(ancillary, read_unix_s: float) -> float:
    """When the datagram arrived (UNIX s): its stamp, never later than `read_unix_s`, when it was
    read (a clock step between the two); `read_unix_s` where it carries none."""
    stamp = stamp_ns(ancillary)
    return read_unix_s if stamp is None else min(stamp * 1e-9, read_unix_s)
