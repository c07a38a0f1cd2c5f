"""Pushing the simulated vehicle from the keyboard, through `sim-vehicle --hand HOST:PORT`.

A terminal reports key presses and auto-repeats, never releases. So a key counts as held for
`first_hold_s` after its first press (long enough to bridge the terminal's auto-repeat delay) and
for `repeat_hold_s` after each repeat; while any key is held the force (world NED, N) is sent at
`SEND_HZ`, and a zero force is sent once when the last one lapses. The vehicle itself lets go
0.2 s after the last datagram, so a lost packet or a dead UI never leaves a push on.
"""

from __future__ import annotations

import socket
import struct
import time
from typing import Callable

DATAGRAM = struct.Struct("<3d")
SEND_HZ = 20.0
# key -> unit direction, world NED: ↑ north, ↓ south, → east, ← west, PgUp up, PgDn down
KEYS: dict[str, tuple[float, float, float]] = {
    "up": (1.0, 0.0, 0.0), "down": (-1.0, 0.0, 0.0), "right": (0.0, 1.0, 0.0), "left": (0.0, -1.0, 0.0),
    "pageup": (0.0, 0.0, -1.0), "pagedown": (0.0, 0.0, 1.0),
}


def parse_address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host or "127.0.0.1", int(port)


class Hand:
    def __init__(self, address: tuple[str, int], force_n: float = 1.5, first_hold_s: float = 0.6,
                 repeat_hold_s: float = 0.15, clock: Callable[[], float] = time.monotonic):
        self.address = address
        self.force_n = force_n
        self.first_hold_s = first_hold_s
        self.repeat_hold_s = repeat_hold_s
        self._clock = clock
        self._until: dict[str, float] = {}
        self._pushing = False
        self.sent = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)

    def press(self, key: str) -> None:
        now = self._clock()
        held = self._until.get(key, -1.0) > now
        self._until[key] = now + (self.repeat_hold_s if held else self.first_hold_s)
        self.tick()

    def force(self) -> tuple[float, float, float]:
        now = self._clock()
        f = [0.0, 0.0, 0.0]
        for key, until in self._until.items():
            if until > now:
                for i, c in enumerate(KEYS[key]):
                    f[i] += c * self.force_n
        return (f[0], f[1], f[2])

    def tick(self) -> tuple[float, float, float]:
        """Call at SEND_HZ: sends the force while pushing, and one zero when the push ends."""
        f = self.force()
        pushing = any(f)
        if pushing or self._pushing:
            self._send(f)
        self._pushing = pushing
        return f

    def retarget(self, address: tuple[str, int]) -> None:
        """Push another vehicle from now on (a fleet's selection); the previous one is let go first."""
        if address != self.address:
            self.release()
            self.address = address

    def release(self) -> None:
        self._until.clear()
        self._send((0.0, 0.0, 0.0))
        self._pushing = False

    def _send(self, f: tuple[float, float, float]) -> None:
        try:
            self._sock.sendto(DATAGRAM.pack(*f), self.address)
            self.sent += 1
        except OSError:
            pass  # the vehicle is gone; it lets go by itself

    def close(self) -> None:
        try:
            self.release()
        finally:
            self._sock.close()
