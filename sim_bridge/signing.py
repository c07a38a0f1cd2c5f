"""MAVLink 2 signing for the simulated vehicle, as PX4 does it, on pymavlink's own signing.

With a key the vehicle signs everything it sends and obeys only frames signed with the key; like
PX4 (`MavlinkSignControl::accept_unsigned`) it still accepts HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE and
COLLISION unsigned. Rejections are counted in the vehicle's stats: bad_signature (wrong key, forged,
corrupted), replayed (right signature, timestamp not newer than that stream's last one),
unsigned_rejected.

One guard on top of pymavlink 2.4.50: its `MAVLink.check_signature` stores the stream timestamp
before checking the signature, so a single forged frame with a high timestamp would lock out the
genuine ground station. Here the signature is checked first (constant time), then pymavlink's
timestamp check runs, the order of the MAVLink C library. (The ground station has its own copy in
groundstation/link/signing.py: sim_bridge imports nothing from groundstation.)
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
from collections.abc import MutableMapping
from typing import Any

from sim_bridge.params import SimConfigError

KEY_LEN = 32
SIGNATURE_LEN = 6
LINK_ID = 0
# MAVLINK_MSG_ID_ of HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION (PX4's unsigned_messages)
UNSIGNED_OK = frozenset({0, 109, 246, 247})


def signature_ok(key: bytes, frame: bytes | bytearray) -> bool:
    """Whether a signed MAVLink 2 frame carries the signature `key` gives it (constant time)."""
    expected = hashlib.sha256(key + bytes(frame[:-SIGNATURE_LEN])).digest()[:SIGNATURE_LEN]
    return hmac.compare_digest(expected, bytes(frame[-SIGNATURE_LEN:]))


def setup(conn: Any, key: bytes, stats: MutableMapping[str, int]) -> None:
    """Sign what `conn` sends, check what it receives (guarded), count rejections in `stats`."""
    failed = [False]  # set by the guard, read by the unsigned callback pymavlink calls next

    def allow_unsigned(mav: Any, msg_id: int) -> bool:
        was_failed, failed[0] = failed[0], False
        if msg_id in UNSIGNED_OK:
            return True
        if not was_failed:
            stats["unsigned_rejected"] += 1
        return False

    conn.first_byte = False  # pymavlink would otherwise swap conn.mav (and lose the signing state)
    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=allow_unsigned, link_id=LINK_ID)
    stock_check = conn.mav.check_signature

    def check_signature(frame: bytearray, src_system: int, src_component: int) -> bool:
        if not signature_ok(key, frame):
            stats["bad_signature"] += 1
        elif not stock_check(frame, src_system, src_component):  # timestamp check, then stored
            stats["replayed"] += 1
        else:
            return True
        failed[0] = True
        return False

    conn.mav.check_signature = check_signature  # pymavlink's parser calls self.check_signature(...)


def read_key(path: str) -> bytes:
    """The 32-byte key in `path`; SimConfigError (one line, never the key) if it is unusable."""
    where = f"--signing-key {path!r}"
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError as e:
        raise SimConfigError(f"{where}: {e.strerror}") from None
    with os.fdopen(fd, "rb") as fh:
        mode = os.fstat(fh.fileno()).st_mode
        if not stat.S_ISREG(mode):
            raise SimConfigError(f"{where}: not a regular file")
        if mode & 0o077:
            raise SimConfigError(f"{where}: accessible by group or others (mode {stat.S_IMODE(mode):04o}); chmod 600 it")
        key = fh.read(KEY_LEN + 1)
    if len(key) != KEY_LEN:
        raise SimConfigError(f"{where}: must hold exactly {KEY_LEN} bytes, holds {'more' if len(key) > KEY_LEN else len(key)}")
    return key
