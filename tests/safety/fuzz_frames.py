"""Seeded generators of bad input: MAVLink 2 (and 1) frames built with pymavlink from every message of
the dialect with random field values, then left unsigned, signed with a wrong key (also forging the
genuine peer's stream with a high timestamp), truncated, bit-flipped, or replaced by random bytes;
and mocap datagrams (docs/sim_mocap_protocol.md) that are malformed or name another rigid body.

Every datagram made here is one that a receiver with the real signing key must reject: none is
validly signed, and the message ids PX4 accepts unsigned (HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE,
COLLISION) are left out, so "every bad packet counted" can be checked exactly.
"""

from __future__ import annotations

import math
import os
import random
import struct

from safety_helpers import mavlink, signing_now

UNSIGNED_OK = {0, 109, 246, 247}
INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1), "uint8_t": (0, 2**8 - 1), "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1), "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255),
}
FLOATS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e38, -1e38, 1e-38)
MESSAGES = sorted((cls for msg_id, cls in mavlink.mavlink_map.items() if msg_id not in UNSIGNED_OK), key=lambda c: c.id)
MOCAP = struct.Struct("<4sBBHIId3d4d")


def _value(rng: random.Random, kind: str):
    if kind in ("float", "double"):
        return rng.choice(FLOATS) if rng.random() < 0.3 else rng.uniform(-1e4, 1e4)
    lo, hi = INT_RANGES[kind]
    return rng.choice((lo, hi, 0, 1)) if rng.random() < 0.3 else rng.randint(lo, hi)


def random_message(rng: random.Random, target_system: int):
    """A message of a random type of the dialect, every field random (targeting `target_system` mostly)."""
    cls = rng.choice(MESSAGES)
    args = []
    for name, kind in zip(cls.fieldnames, cls.fieldtypes):
        length = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        if kind == "char":
            args.append(bytes(rng.randrange(256) for _ in range(rng.randint(0, max(length, 1)))))
        elif length:
            args.append([_value(rng, kind) for _ in range(length)])
        elif name == "target_system" and rng.random() < 0.8:
            args.append(target_system)
        else:
            args.append(_value(rng, kind))
    return cls(*args)


class MavlinkFuzzer:
    """Bad MAVLink datagrams for a receiver whose genuine peer is (peer_sysid, peer_compid, link 0)."""

    def __init__(self, seed: int, peer: tuple[int, int], target_system: int):
        self.rng = random.Random(seed)
        self.peer = peer
        self.target_system = target_system
        self.mav = mavlink.MAVLink(None)
        self.kinds: dict[str, int] = {}

    def _frame(self, signed: bool) -> bytes:
        rng, mav = self.rng, self.mav
        if rng.random() < 0.5:
            mav.srcSystem, mav.srcComponent = self.peer  # pretend to be the genuine peer
        else:
            mav.srcSystem, mav.srcComponent = rng.randrange(256), rng.randrange(256)
        mav.seq = rng.randrange(256)
        mav.signing.sign_outgoing = signed
        if signed:
            mav.signing.secret_key = os.urandom(32)  # not the key: a bad signature
            forge = rng.random() < 0.5
            mav.signing.link_id = 0 if forge else rng.randrange(256)
            ahead = rng.choice((0, 1, 10**5, 10**9, 2**47)) if forge else rng.randrange(2**20)
            mav.signing.timestamp = min(signing_now() + ahead, 2**48 - 2)
        while True:
            msg = random_message(rng, self.target_system)
            try:
                return msg.pack(mav, force_mavlink1=(not signed and msg.id < 256 and rng.random() < 0.1))
            except (struct.error, OverflowError, TypeError, ValueError):
                continue

    def datagram(self) -> bytes:
        rng = self.rng
        r = rng.random()
        if r < 0.3:
            kind, data = "unsigned", self._frame(False)
        elif r < 0.6:
            kind, data = "wrong_key", self._frame(True)
        elif r < 0.75:
            frame = self._frame(rng.random() < 0.5)
            kind, data = "truncated", frame[: rng.randrange(1, len(frame))]
        elif r < 0.9:
            frame = bytearray(self._frame(rng.random() < 0.5))
            for _ in range(rng.randint(1, 8)):
                frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
            kind, data = "bit_flipped", bytes(frame)
        else:
            data = bytearray(rng.randbytes(rng.randint(1, 300)))
            if rng.random() < 0.5:
                data[0] = rng.choice((0xFD, 0xFE))
            kind, data = "random_bytes", bytes(data)
        self.kinds[kind] = self.kinds.get(kind, 0) + 1
        return data


def _mocap_parses_as(datagram: bytes) -> str | None:
    """The body a datagram names if it is well formed (docs/sim_mocap_protocol.md), else None."""
    if len(datagram) < MOCAP.size:
        return None
    magic, version, _, name_len, _, _, *numbers = MOCAP.unpack_from(datagram)
    if magic != b"GSMC" or version != 1 or len(datagram) < MOCAP.size + name_len:
        return None
    if not all(math.isfinite(v) for v in numbers):
        return None
    try:
        return datagram[MOCAP.size:MOCAP.size + name_len].decode("utf-8")
    except UnicodeDecodeError:
        return None


class MocapFuzzer:
    """Mocap datagrams the ground station must drop: malformed, or for a body it does not follow."""

    def __init__(self, seed: int, body: str = "quad1"):
        self.rng = random.Random(seed)
        self.body = body
        self.kinds: dict[str, int] = {}

    def _valid(self, name: bytes, t_unix: float) -> bytes:
        rng = self.rng
        pos = [rng.uniform(-5, 5) for _ in range(3)]
        q = [rng.uniform(-1, 1) for _ in range(4)]
        return MOCAP.pack(b"GSMC", 1, rng.choice((0, 1)), len(name), rng.randrange(2**32), 0, t_unix, *pos, *q) + name

    def datagram(self, t_unix: float) -> bytes:
        rng = self.rng
        while True:
            r = rng.random()
            if r < 0.2:
                kind = "other_body"
                name = rng.choice((b"quad2", b"wand", b"quad1 ", b"QUAD1", "h\u00e4nd".encode()))
                data = self._valid(name, t_unix)
            else:
                data = bytearray(self._valid(self.body.encode(), t_unix))
                if r < 0.35:
                    kind, data = "truncated", data[: rng.randrange(0, len(data))]
                elif r < 0.45:
                    kind = "bad_magic_or_version"
                    data[rng.choice((0, 1, 2, 3, 4))] ^= 1 << rng.randrange(8)
                elif r < 0.6:
                    kind = "non_finite"
                    struct.pack_into("<d", data, 16 + 8 * rng.randrange(8), rng.choice((math.nan, math.inf, -math.inf)))
                elif r < 0.7:
                    kind = "bad_name"
                    data[6:8] = struct.pack("<H", rng.choice((len(self.body) + 1, 200, 65535)))
                    data += b"\xff\xfe" if rng.random() < 0.5 else b""
                elif r < 0.85:
                    kind = "bit_flipped"
                    for _ in range(rng.randint(1, 8)):
                        data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
                else:
                    kind, data = "random_bytes", rng.randbytes(rng.randint(0, 200))
            data = bytes(data)
            named = _mocap_parses_as(data)
            if named is None or named != self.body:  # never a well-formed pose of the body we fly
                self.kinds[kind] = self.kinds.get(kind, 0) + 1
                return data
