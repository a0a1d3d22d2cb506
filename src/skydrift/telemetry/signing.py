"""MAVLink 2 message signing: the secret key, checking incoming signatures, signing what we send.

A signed MAVLink 2 frame carries 13 more bytes: link id, a 48-bit timestamp (10 µs units
since 2015-01-01 UTC) and the first 6 bytes of SHA-256(secret key + frame up to the
timestamp).  pymavlink implements the rules (``MAVLink.check_signature``: per-stream
timestamps that must grow, a new stream at most one minute behind our clock;
``MAVLink_message.sign_packet``); this module reuses them and adds one guard.

The key file (``load_signing_key``) holds one of:

* 32 raw bytes (the key itself);
* 64 hexadecimal characters (the key, as ArduPilot's ``SETUP_SIGNING`` secret printed in hex);
* anything else: a passphrase, turned into the key as MAVProxy's ``signing setup PASSPHRASE``
  does it, ``SHA-256(passphrase)`` (MAVProxy encodes it as ASCII; here UTF-8, which is
  the same bytes for an ASCII passphrase).  Surrounding whitespace and the final newline
  are not part of the passphrase.
"""

from __future__ import annotations

import hashlib
import hmac
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ..errors import TelemetryError

KEY_LEN = 32
#: 2015-01-01T00:00:00Z as a UNIX time (s): the epoch of MAVLink signing timestamps.
SIGNING_EPOCH_UNIX_S = 1420070400


def passphrase_to_key(passphrase: str) -> bytes:
    """The 32-byte signing key of a passphrase, as MAVProxy derives it: SHA-256 of its bytes."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def load_signing_key(path: str | Path) -> bytes:
    """Read a signing key file: 32 raw bytes, 64 hex characters or a passphrase (see module doc).

    Raises
    ------
    TelemetryError
        The file cannot be read or holds an empty passphrase.
    """
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise TelemetryError(f"cannot read signing key {str(path)!r}: {exc}") from exc
    if len(raw) == KEY_LEN:
        return raw
    try:
        text = raw.decode("utf-8").strip()
    except UnicodeDecodeError as exc:
        raise TelemetryError(
            f"signing key {str(path)!r}: {len(raw)} bytes that are not text; expected 32 raw bytes, "
            "64 hex characters or a passphrase"
        ) from exc
    if not text:
        raise TelemetryError(f"signing key {str(path)!r} is empty")
    if len(text) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass  # 64 characters that are not hex: a passphrase
    return passphrase_to_key(text)


def check_key(key: bytes) -> bytes:
    """``key`` as bytes if it is a 32-byte signing key; TelemetryError otherwise."""
    if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_LEN:
        raise TelemetryError(f"a MAVLink signing key is {KEY_LEN} bytes (load one with load_signing_key)")
    return bytes(key)


def signing_timestamp_now() -> int:
    """The current time as a MAVLink signing timestamp (10 µs units since 2015-01-01 UTC)."""
    return (time.time_ns() // 10_000) - SIGNING_EPOCH_UNIX_S * 100_000


class SignatureVerifier:
    """Checks the signature of incoming MAVLink 2 frames with one secret key.

    Parameters
    ----------
    key : bytes
        The 32-byte secret key.

    Notes
    -----
    pymavlink's ``check_signature`` stores a stream's timestamp *before* comparing the
    signature, so a single forged frame with a far-future timestamp would make every
    genuine frame of that stream look replayed.  The HMAC is therefore checked here
    first, and only authentic frames reach pymavlink's timestamp rules.
    """

    def __init__(self, key: bytes) -> None:
        self._key = check_key(key)
        self._mav = mavlink2.MAVLink(None)
        self._mav.signing.secret_key = self._key
        self._mav.signing.timestamp = signing_timestamp_now()
        self.n_good = 0
        self.n_bad = 0

    @property
    def timestamp(self) -> int:
        """The latest signing timestamp seen or our clock's at start (what we must sign above)."""
        return self._mav.signing.timestamp

    def check(self, frame: bytes, sysid: int, compid: int) -> bool:
        """True when ``frame`` (a whole signed frame, CRC already checked) is authentic and not replayed."""
        if len(frame) < 10 + 2 + 13:
            self.n_bad += 1
            return False
        digest = hashlib.sha256(self._key + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(digest, bytes(frame[-6:])):
            self.n_bad += 1
            return False
        ok = self._mav.check_signature(bytearray(frame), sysid, compid)
        if ok:
            self.n_good += 1
        else:
            self.n_bad += 1
        return ok


def enable_outgoing_signing(mav: mavlink2.MAVLink, key: bytes, link_id: int = 0, timestamp: int | None = None) -> None:
    """Make pymavlink encoder ``mav`` sign every frame it packs (link id ``link_id``)."""
    if not 0 <= int(link_id) <= 255:
        raise TelemetryError(f"signing link id must be 0..255, got {link_id}")
    mav.signing.secret_key = check_key(key)
    mav.signing.sign_outgoing = True
    mav.signing.link_id = int(link_id)
    mav.signing.timestamp = signing_timestamp_now() if timestamp is None else int(timestamp)
