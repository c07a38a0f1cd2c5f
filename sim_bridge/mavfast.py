"""MAVLink 2 framing without pymavlink's per-message objects, for the high-rate unsigned traffic.

A simulated vehicle sends ~140 telemetry messages a second and receives ~200 (setpoints and
ODOMETRY at the ground station's rate); pymavlink spends ~20 µs building or parsing each one. For a
fleet in one process that is most of the cost, so the streamed messages are packed here and the two
high-rate incoming ones (SET_ATTITUDE_TARGET, ODOMETRY) decoded here, byte for byte as pymavlink
does (the tests compare both): same header, payload truncation of trailing zeros, CRC with the
message's crc_extra, the connection's sequence number and counters. Anything else (signing on, a
signed or MAVLink 1 frame, other messages, a bad CRC, anywhere in a datagram) goes to pymavlink as
before, the whole datagram.
"""

from __future__ import annotations

import struct
from typing import Any

from fastcrc.crc16 import mcrf4xx

MAGIC_V2 = 0xFD
HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid low 16, high 8
HEADER_LEN = 10
CRC = struct.Struct("<H")


class FastEncoder:
    """Packs and sends messages of one pymavlink message class on one connection (unsigned only)."""

    __slots__ = ("msg_id", "_struct", "_extra", "_id_low", "_id_high")

    def __init__(self, msg_class: Any) -> None:
        self.msg_id = msg_class.id
        self._struct = msg_class.unpacker  # the payload in wire order (fields sorted by size)
        self._extra = bytes([msg_class.crc_extra])
        self._id_low, self._id_high = msg_class.id & 0xFFFF, msg_class.id >> 16

    def pack(self, mav: Any, *wire_values: Any) -> bytes:
        """The frame pymavlink's `msg.pack(mav)` makes (values in wire order, arrays flattened)."""
        payload = self._struct.pack(*wire_values).rstrip(b"\0") or b"\0"
        header = HEADER.pack(MAGIC_V2, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, self._id_low, self._id_high)
        body = header + payload
        return body + CRC.pack(mcrf4xx(self._extra, mcrf4xx(memoryview(body)[1:], 0xFFFF)))

    def send(self, conn: Any, *wire_values: Any) -> None:
        """`conn.mav.send(msg)` for an unsigned link: write the frame, advance seq and the counters."""
        mav = conn.mav
        buf = self.pack(mav, *wire_values)
        conn.write(buf)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)


class FastDecoder:
    """Decodes single unsigned MAVLink 2 frames of a few message ids into wire-order value tuples."""

    def __init__(self, msg_classes: list[Any]) -> None:
        self._types = {cls.id: (cls.unpacker, bytes([cls.crc_extra])) for cls in msg_classes}

    def decode(self, data: bytes) -> list[tuple[int, int, int, tuple]] | None:
        """[(msg_id, sysid, compid, payload values in wire order), ...] of a datagram that is one or
        several valid unsigned MAVLink 2 frames of known ids, back to back (a ground station may send
        a tick's setpoint and ODOMETRY in one datagram, as PX4 batches its own); None if any part of
        it is anything else (pymavlink's job, the whole datagram)."""
        frames = []
        start, n = 0, len(data)
        while start < n:
            decoded = self._frame(data, start)
            if decoded is None:
                return None
            frames.append(decoded[0])
            start = decoded[1]
        return frames or None

    def _frame(self, data: bytes, start: int) -> tuple[tuple[int, int, int, tuple], int] | None:
        """The frame at `start` and where the next begins, or None."""
        if len(data) - start < HEADER_LEN + 3 or data[start] != MAGIC_V2 or data[start + 2] != 0:
            return None
        plen = data[start + 1]
        end = start + HEADER_LEN + plen + 2
        if end > len(data):
            return None
        msg_id = data[start + 7] | (data[start + 8] << 8) | (data[start + 9] << 16)
        known = self._types.get(msg_id)
        if known is None:
            return None
        unpacker, extra = known
        if plen > unpacker.size:
            return None
        view = memoryview(data)
        body_end = start + HEADER_LEN + plen
        if mcrf4xx(extra, mcrf4xx(view[start + 1:body_end], 0xFFFF)) != CRC.unpack_from(data, body_end)[0]:
            return None
        payload = data[start + HEADER_LEN:body_end]
        if plen < unpacker.size:
            payload += bytes(unpacker.size - plen)
        return (msg_id, data[start + 5], data[start + 6], unpacker.unpack(payload)), end
