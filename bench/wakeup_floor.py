"""What this machine charges a process for being woken by a datagram and answering it.

A bare asyncio receiver, the daemon's shape with nothing in its tick: a sender process sends a
60-byte UDP datagram at `rate_hz`, the receiver (its own process) reads each one from the event
loop and sends 40 bytes back. Its CPU time per datagram is the floor under the daemon's CPU per
tick at that rate: the wake-up, the event loop's turn, a recvfrom and a sendto, and on a virtual
machine the cost of leaving and re-entering idle, which is most of it. tick_latency reports it
beside the daemon's figure, measured in the same run.

Run: python -m bench.wakeup_floor [RATE_HZ] [WINDOW_S]   (prints the figures as JSON)
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import subprocess
import sys
import time

PAYLOAD, REPLY = b"m" * 60, b"s" * 40
SETTLE_S = 0.5


def measure(rate_hz: float, window_s: float = 3.0) -> dict:
    """{rate_hz, window_s, datagrams, cpu_ms_per_datagram}, from a fresh process."""
    out = subprocess.run([sys.executable, "-m", "bench.wakeup_floor", str(rate_hz), str(window_s)],
                         capture_output=True, text=True, timeout=window_s + 30, check=True)
    return json.loads(out.stdout)


def _send(port: int, rate_hz: float, back: socket.socket) -> None:
    """The sender, in a child: datagrams on an absolute schedule, replies drained."""
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    back.setblocking(False)
    period, t = 1.0 / rate_hz, time.monotonic()
    while True:
        t += period
        time.sleep(max(0.0, t - time.monotonic()))
        out.sendto(PAYLOAD, ("127.0.0.1", port))
        try:
            while True:
                back.recv(64)
        except BlockingIOError:
            pass


async def _receive(sock: socket.socket, reply_to, window_s: float) -> dict:
    loop = asyncio.get_running_loop()
    count = [0]

    def on_readable() -> None:
        while True:
            try:
                sock.recvfrom(128)
            except BlockingIOError:
                return
            sock.sendto(REPLY, reply_to)
            count[0] += 1

    sock.setblocking(False)
    loop.add_reader(sock.fileno(), on_readable)
    await asyncio.sleep(SETTLE_S)
    n0, cpu0, t0 = count[0], time.process_time(), time.monotonic()
    await asyncio.sleep(window_s)
    cpu, wall, n = time.process_time() - cpu0, time.monotonic() - t0, count[0] - n0
    return {"window_s": round(wall, 2), "datagrams": n, "cpu_ms_per_datagram": round(1e3 * cpu / max(n, 1), 4)}


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    rate_hz = float(args[0]) if args else 200.0
    window_s = float(args[1]) if len(args) > 1 else 3.0
    recv = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    recv.bind(("127.0.0.1", 0))
    back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    back.bind(("127.0.0.1", 0))
    child = os.fork()
    if child == 0:
        try:
            _send(recv.getsockname()[1], rate_hz, back)
        finally:
            os._exit(0)
    try:
        result = asyncio.run(_receive(recv, back.getsockname(), window_s))
    finally:
        os.kill(child, 9)
        os.waitpid(child, 0)
    print(json.dumps({"rate_hz": rate_hz, **result}))


if __name__ == "__main__":
    main()
