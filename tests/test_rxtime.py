"""Kernel receive times: a datagram read 20 ms after it arrived still says when it arrived."""

import select
import socket
import struct
import time

from groundstation import rxtime


def test_a_datagram_read_late_carries_the_time_it_arrived():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        rx.bind(("127.0.0.1", 0))
        if not rxtime.SUPPORTED:  # not Linux, or one of the machines that number the option otherwise
            assert not rxtime.enable(rx)
            return
        assert rxtime.enable(rx)
        poller = select.poll()
        poller.register(rx, select.POLLIN)
        before_ns = time.time_ns()
        tx.sendto(b"x", rx.getsockname())
        # queued: usually within sendto, but on a loaded machine the kernel may deliver loopback
        # traffic later (20 ms seen in the suite); the stamp is taken when it is queued
        assert poller.poll(1000)
        queued_ns = time.time_ns()
        time.sleep(0.02)
        read_ns = time.time_ns()
        data, ancillary, _, _ = rx.recvmsg(64, rxtime.ANCILLARY_BYTES)
        stamp = rxtime.stamp_ns(ancillary)
    assert data == b"x" and stamp is not None
    assert before_ns - 1_000_000 <= stamp <= queued_ns + 1_000_000
    assert read_ns - stamp > 15_000_000


def test_without_the_option_a_datagram_carries_no_stamp():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        rx.bind(("127.0.0.1", 0))
        tx.sendto(b"x", rx.getsockname())
        _, ancillary, _, _ = rx.recvmsg(64, rxtime.ANCILLARY_BYTES)
    assert rxtime.stamp_ns(ancillary) is None


def test_the_arrival_is_the_stamp_but_never_after_the_read():
    stamped = [(socket.SOL_SOCKET, rxtime.SO_TIMESTAMPNS_NEW, struct.pack("=qq", 100, 500_000_000))]
    assert rxtime.arrival_unix_s(stamped, 101.0) == 100.5
    assert rxtime.arrival_unix_s(stamped, 100.2) == 100.2  # the clock stepped back between the two
    assert rxtime.arrival_unix_s([], 101.0) == 101.0
