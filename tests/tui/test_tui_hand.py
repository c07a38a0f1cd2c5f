"""The push keys: a terminal sends presses and auto-repeats, never releases; the hand bridges that."""

from __future__ import annotations

import socket
import struct

import pytest

from groundstation.tui.hand import DATAGRAM, Hand


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def rx():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(1.0)
    yield s
    s.close()


def received(rx) -> list[tuple[float, float, float]]:
    out = []
    rx.setblocking(False)
    try:
        while True:
            out.append(DATAGRAM.unpack(rx.recv(64)))
    except BlockingIOError:
        pass
    rx.settimeout(1.0)
    return out


def test_a_press_pushes_for_the_first_hold_and_repeats_extend_it(rx):
    clock = Clock()
    hand = Hand(rx.getsockname(), force_n=1.5, first_hold_s=0.6, repeat_hold_s=0.15, clock=clock)
    try:
        hand.press("up")  # north
        assert received(rx) == [(1.5, 0.0, 0.0)]
        clock.t += 0.5  # the terminal's repeat delay: still held
        assert hand.tick() == (1.5, 0.0, 0.0)
        hand.press("up")  # a repeat: held 0.15 s more
        clock.t += 0.1
        assert hand.tick() == (1.5, 0.0, 0.0)
        clock.t += 0.1  # no repeat for 0.2 s: released
        assert hand.tick() == (0.0, 0.0, 0.0)
        assert received(rx)[-1] == (0.0, 0.0, 0.0)  # one explicit zero
        assert hand.tick() == (0.0, 0.0, 0.0) and received(rx) == []  # and then silence
    finally:
        hand.close()


def test_keys_add_up_in_world_ned(rx):
    clock = Clock()
    hand = Hand(rx.getsockname(), force_n=2.0, clock=clock)
    try:
        for key, force in (("right", (0.0, 2.0, 0.0)), ("pageup", (0.0, 2.0, -2.0)), ("down", (-2.0, 2.0, -2.0))):
            hand.press(key)
            assert received(rx)[-1] == force
        hand.release()
        assert received(rx)[-1] == (0.0, 0.0, 0.0) and hand.force() == (0.0, 0.0, 0.0)
        hand.press("left")
        hand.press("pagedown")
        assert received(rx)[-1] == (0.0, -2.0, 2.0)
    finally:
        hand.close()
    assert struct.calcsize("<3d") == DATAGRAM.size == 24
