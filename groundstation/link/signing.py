"""MAVLink 2 signing for the vehicle link: pymavlink's own signing plus one guard, and the key file.

pymavlink 2.4.50 (`MAVLink.check_signature` in dialects/v20/common.py) stores a stream's timestamp
*before* it checks the signature, so one forged frame with a high timestamp and any signature makes
every later genuine frame of that stream (link id, sysid, compid) look like a replay: the link is
locked out. The guard checks the signature first, in constant time, and only then lets pymavlink
check and store the timestamp, the order of the MAVLink C library (`mavlink_signature_check`).

The key file holds exactly 32 bytes and is readable by its owner only (`groundstation keygen FILE`).
The key is never logged or printed; the config holds only the file's path.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
from collections.abc import Iterable, MutableMapping

from groundstation.config import ConfigError

KEY_LEN = 32
SIGNATURE_LEN = 6  # the last 6 bytes of a signed frame: SHA-256(key + frame up to them)[:6]
COUNTERS = ("bad_signature", "replayed", "unsigned_rejected")


def signature_ok(key: bytes, frame: bytes | bytearray) -> bool:
    """Whether a signed MAVLink 2 frame carries the signature `key` gives it (constant time)."""
    expected = hashlib.sha256(key + bytes(frame[:-SIGNATURE_LEN])).digest()[:SIGNATURE_LEN]
    return hmac.compare_digest(expected, bytes(frame[-SIGNATURE_LEN:]))


class Signing:
    """Sign everything `conn` sends; accept only frames signed with the key (or of `allow_unsigned`).

    Rejections are counted in `counters`: bad_signature (wrong key, forged or corrupted),
    replayed (right signature, timestamp not newer than the stream's last), unsigned_rejected.
    A rejected frame comes out of pymavlink's parser as BAD_DATA "Invalid signature".
    """

    def __init__(self, conn, key: bytes, counters: MutableMapping[str, int], link_id: int = 0,
                 allow_unsigned: Iterable[int] = ()):
        if float(conn.WIRE_PROTOCOL_VERSION) < 2.0:
            raise ConfigError("MAVLink signing needs MAVLink 2 (MAVLINK20=1 before pymavlink is imported)")
        self.counters = counters
        for name in COUNTERS:
            counters.setdefault(name, 0)
        self._allow = frozenset(allow_unsigned)
        self._signature_failed = False
        conn.first_byte = False  # pymavlink would otherwise swap conn.mav (and lose the signing state)
        conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=self._allow_unsigned, link_id=link_id)
        stock_check = conn.mav.check_signature

        def check_signature(frame, src_system, src_component):  # the guard
            if not signature_ok(key, frame):
                counters["bad_signature"] += 1
            elif not stock_check(frame, src_system, src_component):  # timestamp check, then stored
                counters["replayed"] += 1
            else:
                return True
            self._signature_failed = True
            return False

        conn.mav.check_signature = check_signature  # the parser calls self.check_signature(...)

    def _allow_unsigned(self, mav, msg_id: int) -> bool:
        # pymavlink asks this for unsigned frames and for signed ones that failed the check
        failed, self._signature_failed = self._signature_failed, False
        if msg_id in self._allow:
            return True
        if not failed:
            self.counters["unsigned_rejected"] += 1
        return False


def read_key(path: str) -> bytes:
    """The 32-byte key in `path`; ConfigError (one line, never the key) if it is unusable."""
    where = f"[link] signing_key_file = {path!r}"
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        raise ConfigError(f"{where}: no such file (create one with `groundstation keygen FILE`)") from None
    except OSError as exc:
        raise ConfigError(f"{where}: {exc.strerror}") from None
    with os.fdopen(fd, "rb") as fh:
        mode = os.fstat(fh.fileno()).st_mode
        if not stat.S_ISREG(mode):
            raise ConfigError(f"{where}: not a regular file")
        if mode & 0o077:
            raise ConfigError(f"{where}: accessible by group or others (mode {stat.S_IMODE(mode):04o}); "
                              f"chmod 600 it")
        key = fh.read(KEY_LEN + 1)
    if len(key) != KEY_LEN:
        raise ConfigError(f"{where}: must hold exactly {KEY_LEN} bytes, holds {'more' if len(key) > KEY_LEN else len(key)}")
    return key


def write_new_key(path: str) -> None:
    """Create `path` with 32 random bytes, mode 0600; never overwrites (ConfigError if it exists)."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600)
    except FileExistsError:
        raise ConfigError(f"{path}: already exists; refusing to overwrite a signing key") from None
    except OSError as exc:
        raise ConfigError(f"{path}: {exc.strerror}") from None
    try:
        os.fchmod(fd, 0o600)  # exactly 0600, whatever the umask
        if os.write(fd, secrets.token_bytes(KEY_LEN)) != KEY_LEN:
            raise ConfigError(f"{path}: short write")
        os.fsync(fd)
    finally:
        os.close(fd)
