"""Live MAVLink links: open, wait for a vehicle, timestamp at arrival, count loss, record, reply.

A link is opened from the connection strings MAVProxy and pymavlink users know
(``udpin:0.0.0.0:14550``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, ``/dev/ttyACM0``
or ``/dev/ttyUSB0,57600`` for a serial device).  UDP sockets are made here (see
*Binding*); TCP and serial use pymavlink's transport.  Decoding is done by
``mavlink_frames.FastParser`` (pymavlink's message objects, CRC in C, linear time on
any input).

Arrival and source.  ``recv()`` returns ``Received(msg, t_arrival_s, source)``
triples.  ``source`` identifies the sender: the ``(host, port)`` of the UDP datagram,
the endpoint string for TCP and serial.  Each UDP datagram is decoded on its own (a
frame never continues into the next datagram, which may come from another sender),
and all its messages carry the datagram's kernel receive time (``SO_TIMESTAMP``), so
time spent queued in the socket buffer while the process is busy is not hidden.
Streams keep one decode buffer per connection (no frame lost at read boundaries) and
use the host clock at read time.

Loss.  ``LinkStats`` counts the kernel's UDP drops for a full receive buffer
(``SO_RXQ_OVFL``, Linux), MAVLink sequence gaps, duplicates and reorders per
(source, sysid, compid), and the frames dropped by reason (bad CRC, unknown
incompatibility flags, unsigned, bad signature, truncated).  A monitor of many
vehicles should ask for a large receive buffer (``rcvbuf_bytes``, default 8 MiB
from the CLI); Linux caps it at ``net.core.rmem_max`` and the size obtained is in
``LinkStats.rcvbuf_bytes``.

Binding.  ``udpin`` binds exclusively: a port another socket holds gives a
``TelemetryError`` instead of silently sharing it (with ``SO_REUSEADDR`` Linux
delivers a unicast stream to one of the sockets only, so sharing steals the stream
from a ground station, or from us).  ``reuse_port=True`` asks for sharing explicitly.
Port 0 with ``udpin`` picks a free port (``local_address`` tells which).

Sending.  The only things a link ever sends are MAV_CMD_SET_MESSAGE_INTERVAL
requests and STATUSTEXT messages, both under the monitor's own identity
(``system_id``/``component_id``, default 255/191: MAV_COMP_ID_ONBOARD_COMPUTER on
the ground-station system id, never the vehicle's) with a running sequence number.
A request goes only to a system that has sent an autopilot HEARTBEAT on this link,
and with ``udpin`` only to the address that heartbeat came from; STATUSTEXT goes to
the *peer*: with ``udpin`` the address of the vehicle found by ``wait_heartbeat``
(or set by ``set_peer``), never to every address that sent a byte.  With
``read_only=True`` nothing at all is sent.

Signing.  With ``signing_key`` (32 bytes; ``signing.load_signing_key`` reads a key
file) only frames with a valid MAVLink 2 signature are accepted, and everything
sent is signed (link id ``signing_link_id``).

Recording (``record=FILE.tlog``) writes each accepted message exactly as it came,
prefixed by the same 8-byte big-endian microsecond UNIX timestamp that the monitor
used as its arrival time: replaying the tlog with ``mavutil.mavlink_connection(path)``
gives messages whose ``_timestamp`` equals the live ``t_arrival_s`` bit for bit.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import select
import socket
import struct
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Hashable, Iterable, NamedTuple

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ..errors import TelemetryError
from .mavlink_frames import DROP_REASONS, FastParser, RawFrame, x25_crc
from .signing import SignatureVerifier, check_key, enable_outgoing_signing

__all__ = [
    "FastParser", "RawFrame", "x25_crc", "MavlinkLink", "LinkStats", "Received", "HeartbeatInfo", "TlogRecorder",
    "is_vehicle_heartbeat", "message_id", "parse_endpoint", "MONITOR_SYSTEM_ID", "MONITOR_COMPONENT_ID",
]

log = logging.getLogger(__name__)

#: System id the monitor sends under (255: the ground-station convention; never a vehicle's).
MONITOR_SYSTEM_ID = 255
#: MAV_COMP_ID_ONBOARD_COMPUTER: the component id of everything the monitor sends.
MONITOR_COMPONENT_ID = 191
#: MAV_COMP_ID_MISSIONPLANNER (kept for callers that name it).
GCS_COMPONENT_ID = 190
#: HEARTBEAT types that are not vehicles (GCS, onboard controller, gimbal, ADSB, camera, ...).
_NON_VEHICLE_TYPES = frozenset(
    {
        mavlink2.MAV_TYPE_GCS,
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink2.MAV_TYPE_GIMBAL,
        mavlink2.MAV_TYPE_ADSB,
        mavlink2.MAV_TYPE_CAMERA,
        mavlink2.MAV_TYPE_CHARGING_STATION,
        mavlink2.MAV_TYPE_FLARM,
        mavlink2.MAV_TYPE_SERVO,
        mavlink2.MAV_TYPE_ODID,
        mavlink2.MAV_TYPE_ANTENNA_TRACKER,
    }
)
_HEARTBEAT = mavlink2.MAVLink_heartbeat_message
_UDP_MAX_PACKET_LEN = 65535
# Linux socket options Python has no constants for (asm-generic/socket.h; the same on x86 and arm).
_SO_TIMESTAMP = getattr(socket, "SO_TIMESTAMP", 29)
_SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)
_TIMEVAL = struct.Struct("@ll")
_U32 = struct.Struct("@I")
_TLOG_STAMP = struct.Struct(">Q")
_ANC_BUFSIZE = socket.CMSG_SPACE(_TIMEVAL.size) + socket.CMSG_SPACE(_U32.size)
#: At most this many sources and (sysid, compid) per source get their own counters (spoofed
#: UDP senders are free to invent addresses); the rest are summed under ``"other"``.
MAX_TRACKED_SOURCES = 256
MAX_TRACKED_SYSTEMS = 32


class Received(NamedTuple):
    """One message as it arrived: the pymavlink message, its arrival time (s, UNIX), its sender."""

    msg: object
    t_arrival_s: float
    source: Hashable


# ``Received(m, t, source)`` without the Python-level ``__new__`` a NamedTuple call goes through
# (the same tuple; once per message on the link's hot path)
_received = tuple.__new__
_NO_IDS: frozenset[int] = frozenset()

_MAV_TYPES = frozenset(mavlink2.enums["MAV_TYPE"]) - {max(mavlink2.enums["MAV_TYPE"])}  # minus the _ENUM_END entry
_MAV_AUTOPILOTS = frozenset(mavlink2.enums["MAV_AUTOPILOT"]) - {max(mavlink2.enums["MAV_AUTOPILOT"])}
_MAV_STATES = frozenset(mavlink2.enums["MAV_STATE"]) - {max(mavlink2.enums["MAV_STATE"])}


def is_vehicle_heartbeat(msg) -> bool:
    """True for a HEARTBEAT sent by an autopilot (not a GCS, camera, gimbal, ...).

    Its fields must also be plausible: ``mavlink_version`` 3 (set by every MAVLink
    library), ``type``, ``autopilot`` and ``system_status`` values the protocol defines.
    A 16-bit CRC lets about one in 65,536 junk start markers pass as a frame; a flood of
    junk thus yields HEARTBEATs from random sysids, and these checks keep them from
    passing as vehicles (nothing is ever sent to a system on such a heartbeat).
    """
    return (
        msg.get_type() == "HEARTBEAT"
        and msg.mavlink_version == 3
        and msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID
        and msg.autopilot in _MAV_AUTOPILOTS
        and msg.type in _MAV_TYPES
        and msg.type not in _NON_VEHICLE_TYPES
        and msg.system_status in _MAV_STATES
    )


def message_id(name: str) -> int:
    """MAVLink message id of a message name (``"ATTITUDE"`` -> 30); raises ``TelemetryError``."""
    mid = getattr(mavlink2, f"MAVLINK_MSG_ID_{name.upper()}", None)
    if mid is None:
        raise TelemetryError(f"unknown MAVLink message name {name!r}")
    return int(mid)


def source_label(source: Hashable) -> str:
    """A source as text (``'127.0.0.1:14550'``; a stream's endpoint string as it is)."""
    if isinstance(source, tuple) and len(source) == 2:
        return f"{source[0]}:{source[1]}"
    return str(source)


@dataclass(frozen=True)
class HeartbeatInfo:
    """The vehicle a link locked onto (from its first autopilot HEARTBEAT)."""

    sysid: int
    compid: int
    mav_type: int
    autopilot: int
    t_arrival_s: float
    source: Hashable = None

    @property
    def description(self) -> str:
        """Human-readable ``'sysid 1 (PX4, QUADROTOR)'``."""
        ap = mavlink2.enums["MAV_AUTOPILOT"].get(self.autopilot)
        ty = mavlink2.enums["MAV_TYPE"].get(self.mav_type)
        ap_name = ap.name.replace("MAV_AUTOPILOT_", "") if ap else str(self.autopilot)
        ty_name = ty.name.replace("MAV_TYPE_", "") if ty else str(self.mav_type)
        return f"sysid {self.sysid} ({ap_name}, {ty_name})"


@dataclass
class SequenceCounts:
    """MAVLink sequence accounting of one (source, sysid, compid) stream."""

    frames: int = 0
    lost: int = 0
    duplicates: int = 0
    reordered: int = 0
    last_seq: int = -1

    def update(self, seq: int) -> None:
        """Count one frame of sequence number ``seq`` (0..255).

        A jump of 2..128 counts the frames skipped as lost; the same number again is a
        duplicate; a step back (jump > 128) is a frame arriving late (reordered), which
        does not move the expected sequence.
        """
        self.frames += 1
        last = self.last_seq
        if last < 0:
            self.last_seq = seq
            return
        d = (seq - last) & 0xFF
        if d == 1:
            self.last_seq = seq
        elif d == 0:
            self.duplicates += 1
        elif d <= 128:
            self.lost += d - 1
            self.last_seq = seq
        else:
            self.reordered += 1


@dataclass
class SourceStats:
    """Counters of one sender (UDP address, or the stream)."""

    reads: int = 0
    bytes: int = 0
    frames: int = 0
    bad_data: int = 0
    systems: dict = field(default_factory=dict)  # (sysid, compid) -> SequenceCounts

    def to_dict(self) -> dict:
        """Plain dict (for JSON output)."""
        tot = SequenceCounts()
        for c in self.systems.values():
            tot.lost += c.lost
            tot.duplicates += c.duplicates
            tot.reordered += c.reordered
        return {
            "reads": self.reads, "bytes": self.bytes, "frames": self.frames, "bad_data": self.bad_data,
            "seq_lost": tot.lost, "seq_duplicates": tot.duplicates, "seq_reordered": tot.reordered,
            "systems": {
                (f"{k[0]}/{k[1]}" if isinstance(k, tuple) else str(k)): {
                    "frames": c.frames, "lost": c.lost, "duplicates": c.duplicates, "reordered": c.reordered}
                for k, c in self.systems.items()
            },
        }


@dataclass
class LinkStats:
    """Counters of one link (all since it was opened).

    ``drops`` counts frames refused by reason (``mavlink_frames.DROP_REASONS``),
    ``bad_data`` stretches of bytes that were not frames (``bytes_skipped`` bytes),
    ``kernel_drops`` datagrams the kernel dropped for a full receive buffer
    (``SO_RXQ_OVFL``; None where unsupported), ``seq_lost``/``seq_duplicates``/
    ``seq_reordered`` the MAVLink sequence accounting summed over ``sources``.
    ``sends_refused`` counts messages not sent because their target had not sent an
    autopilot heartbeat (or no peer was known).
    """

    reads: int = 0
    bytes_received: int = 0
    messages: int = 0
    not_decoded: int = 0
    bad_data: int = 0
    bytes_skipped: int = 0
    parse_errors: int = 0
    drops: dict = field(default_factory=lambda: dict.fromkeys(DROP_REASONS, 0))
    kernel_drops: int | None = None
    messages_sent: int = 0
    sends_refused: int = 0
    heartbeat_conflicts: int = 0
    recorded: int = 0
    rcvbuf_bytes: int | None = None
    kernel_timestamps: bool = False
    signing: bool = False
    sources: dict = field(default_factory=dict)  # source -> SourceStats

    def source(self, source: Hashable) -> SourceStats:
        """The counters of ``source`` (created on first use; beyond MAX_TRACKED_SOURCES: ``"other"``)."""
        st = self.sources.get(source)
        if st is None:
            if len(self.sources) >= MAX_TRACKED_SOURCES:
                source = "other"
                st = self.sources.get(source)
            if st is None:
                st = self.sources[source] = SourceStats()
        return st

    def to_dict(self) -> dict:
        """Plain dict (for JSON output); sources keyed by ``'host:port'`` text."""
        d = {k: v for k, v in self.__dict__.items() if k != "sources"}
        d["drops"] = dict(self.drops)
        srcs = {source_label(k): v.to_dict() for k, v in self.sources.items()}
        d["seq_lost"] = sum(s["seq_lost"] for s in srcs.values())
        d["seq_duplicates"] = sum(s["seq_duplicates"] for s in srcs.values())
        d["seq_reordered"] = sum(s["seq_reordered"] for s in srcs.values())
        d["frames_dropped"] = sum(self.drops.values())
        d["sources"] = srcs
        return d


class TlogRecorder:
    """Write received messages to a .tlog: 8-byte big-endian µs UNIX timestamp, then the raw packet.

    Parameters
    ----------
    path : str or Path
        Output file (overwritten).
    flush_interval_s : float
        Buffered bytes are flushed to disk at least this often (s), so a killed
        monitor loses at most this much of the recording.
    """

    def __init__(self, path: str | Path, flush_interval_s: float = 1.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb", buffering=1 << 20)
        self._flush_interval_s = float(flush_interval_s)
        self._last_flush = time.monotonic()
        self.n_messages = 0

    def write(self, t_us: int, packet: bytes) -> None:
        """Append one packet received at ``t_us`` (µs since the UNIX epoch)."""
        self._f.write(_TLOG_STAMP.pack(t_us))
        self._f.write(packet)
        self.n_messages += 1

    def maybe_flush(self) -> None:
        """Flush if the flush interval has passed (cheap to call often)."""
        now = time.monotonic()
        if now - self._last_flush >= self._flush_interval_s:
            self._f.flush()
            self._last_flush = now

    def close(self) -> None:
        """Flush and close the file."""
        if not self._f.closed:
            self._f.flush()
            self._f.close()


# -- endpoints -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string: ``kind`` is udpin, udpout, udpbcast, tcp, tcpin or serial."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0


_NET_KINDS = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "udpbcast": "udpbcast", "tcp": "tcp", "tcpin": "tcpin"}


def parse_endpoint(endpoint: str, baud: int = 57600) -> Endpoint:
    """Parse a MAVProxy-style connection string; ``TelemetryError`` with a clear message if malformed.

    Ports are 1..65535; ``udpin`` also takes 0 (any free port).
    """
    ep = str(endpoint).strip()
    if not ep:
        raise TelemetryError("empty connection string")
    kind, sep, rest = ep.partition(":")
    if sep and kind in _NET_KINDS:
        kind = _NET_KINDS[kind]
        host, sep2, port_s = rest.rpartition(":")
        if not sep2:
            raise TelemetryError(f"connection string {endpoint!r} needs a port: {kind}:HOST:PORT")
        try:
            port = int(port_s)
        except ValueError as exc:
            raise TelemetryError(f"bad port {port_s!r} in {endpoint!r}: expected a number 1..65535") from exc
        lo = 0 if kind == "udpin" else 1
        if not lo <= port <= 65535:
            raise TelemetryError(f"port {port} in {endpoint!r} is out of range {lo}..65535")
        if kind != "udpin" and not host:
            raise TelemetryError(f"connection string {endpoint!r} needs a host: {kind}:HOST:PORT")
        if any(c.isspace() for c in host) or ":" in host:
            raise TelemetryError(f"bad host {host!r} in {endpoint!r}")
        return Endpoint(kind, host or "0.0.0.0", port)
    if ":" in ep.split(",")[0] and not ep.upper().startswith("COM") and not ep.startswith("/"):
        raise TelemetryError(
            f"unsupported connection string {endpoint!r}; use udpin:HOST:PORT, udpout:HOST:PORT, "
            "tcp:HOST:PORT, tcpin:HOST:PORT or a serial device like /dev/ttyUSB0,57600"
        )
    if ep.lower().endswith((".tlog", ".bin", ".log", ".ulg")):
        raise TelemetryError(f"{endpoint!r} is a log file; use `skydrift analyze` for logs")
    dev, _, b = ep.partition(",")
    if b:
        try:
            baud = int(b)
        except ValueError as exc:
            raise TelemetryError(f"bad baud rate in {endpoint!r}") from exc
    if baud <= 0:
        raise TelemetryError(f"bad baud rate {baud} in {endpoint!r}")
    return Endpoint("serial", device=dev, baud=int(baud))


def _resolve(host: str, port: int, endpoint: str) -> tuple[str, int]:
    try:
        return socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4][:2]
    except (OSError, UnicodeError) as exc:
        raise TelemetryError(f"cannot resolve host {host!r} of {endpoint!r}: {exc}") from exc


def _open_udp(ep: Endpoint, endpoint: str, reuse_port: bool) -> tuple[socket.socket, tuple[str, int] | None]:
    """A non-blocking UDP socket: bound (udpin) or with a destination (udpout)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        if ep.kind == "udpin":
            if reuse_port:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                if hasattr(socket, "SO_REUSEPORT"):
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            addr = _resolve(ep.host, ep.port, endpoint)
            try:
                sock.bind(addr)
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    raise TelemetryError(
                        f"cannot listen on {endpoint!r}: UDP port {ep.port} is already in use by another socket "
                        "(a ground station, a router or another monitor). Listen on another port and have the "
                        "router forward to it, or ask explicitly to share it (--reuse-port; MavlinkLink(reuse_port=True)): the "
                        "kernel then delivers the stream to one of the sockets only."
                    ) from exc
                raise TelemetryError(f"cannot listen on {endpoint!r}: {exc}") from exc
            dest = None
        else:
            dest = _resolve(ep.host, ep.port, endpoint)
            if ep.kind == "udpbcast":
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        sock.setblocking(False)
    except BaseException:
        sock.close()
        raise
    return sock, dest


def _open_stream(ep: Endpoint, endpoint: str):
    """pymavlink transport for tcp, tcpin and serial."""
    if ep.kind == "serial":
        try:
            import serial  # noqa: F401  (pymavlink needs pyserial for serial ports)
        except ImportError as exc:
            raise TelemetryError(f"serial link {ep.device!r} needs pyserial: pip install pyserial") from exc
        if not os.path.exists(ep.device) and not ep.device.upper().startswith("COM"):
            raise TelemetryError(f"serial device {ep.device!r} does not exist")
        target = ep.device
    else:
        target = f"{ep.kind}:{ep.host}:{ep.port}"
    try:
        return mavutil.mavlink_connection(
            target, baud=ep.baud or 57600, autoreconnect=True, source_system=MONITOR_SYSTEM_ID,
            source_component=MONITOR_COMPONENT_ID,
        )
    except (OSError, ValueError, OverflowError) as exc:
        raise TelemetryError(f"cannot open {endpoint!r}: {exc}") from exc


class MavlinkLink:
    """A live MAVLink connection that timestamps messages at arrival and knows who sent them.

    Parameters
    ----------
    endpoint : str
        pymavlink/MAVProxy connection string: ``udpin:0.0.0.0:14550``, ``udpout:HOST:PORT``,
        ``udp:`` (= udpin), ``udpbcast:``, ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``, or a serial
        device ``/dev/ttyUSB0`` / ``/dev/ttyUSB0,57600`` / ``COM3``.
    baud : int
        Serial baud rate (bit/s) when ``endpoint`` is a device without ``,BAUD``.
    read_only : bool
        Send nothing at all (no rate requests, no STATUSTEXT).
    record : str or Path, optional
        Record every accepted message to this .tlog (see module docstring).
    rcvbuf_bytes : int, optional
        Ask for this UDP socket receive buffer (bytes); the size obtained is in
        ``stats.rcvbuf_bytes``.
    system_id, component_id : int
        The identity of everything this link sends (default 255 / 191
        MAV_COMP_ID_ONBOARD_COMPUTER).  ``gcs_system_id`` is the old name of ``system_id``.
    decode_only : iterable of str, optional
        Decode only these message types (HEARTBEAT always); the others are still
        CRC-checked, counted and recorded but not returned by ``recv`` (saves CPU).
    signing_key : bytes, optional
        32-byte MAVLink 2 signing key: accept only validly signed frames, sign what is sent.
    signing_link_id : int
        Link id (0..255) in the signatures of what is sent.
    reuse_port : bool
        ``udpin`` only: share the port with other sockets (SO_REUSEADDR/SO_REUSEPORT)
        instead of failing when it is taken.
    raw : bool
        Decode nothing: ``recv`` returns CRC-checked (and, with a key, signature-checked)
        ``RawFrame`` objects, those of the ``decode_only`` types (every frame without it),
        for a relay that forwards frames without reading them (``skydrift ingest``).

    Notes
    -----
    ``recv`` returns ``Received(msg, t_arrival_s, source)``: ``t_arrival_s`` is s since the
    UNIX epoch, a whole number of microseconds (the value written to the tlog).
    """

    def __init__(
        self,
        endpoint: str,
        *,
        baud: int = 57600,
        read_only: bool = False,
        record: str | Path | None = None,
        rcvbuf_bytes: int | None = None,
        system_id: int | None = None,
        component_id: int = MONITOR_COMPONENT_ID,
        gcs_system_id: int | None = None,
        decode_only: Iterable[str] | None = None,
        signing_key: bytes | None = None,
        signing_link_id: int = 0,
        reuse_port: bool = False,
        raw: bool = False,
    ) -> None:
        self.endpoint = endpoint
        self.read_only = bool(read_only)
        self.stats = LinkStats()
        sid = system_id if system_id is not None else (gcs_system_id if gcs_system_id is not None else MONITOR_SYSTEM_ID)
        for name, v in (("system_id", sid), ("component_id", component_id)):
            if not 1 <= int(v) <= 255:
                raise TelemetryError(f"{name} must be 1..255, got {v}")
        self.system_id = int(sid)
        self.component_id = int(component_id)
        self._signing_key = check_key(signing_key) if signing_key is not None else None
        self._signing_link_id = int(signing_link_id)
        if not 0 <= self._signing_link_id <= 255:
            raise TelemetryError(f"signing_link_id must be 0..255, got {signing_link_id}")
        self._verifier = SignatureVerifier(self._signing_key) if self._signing_key is not None else None
        self.stats.signing = self._verifier is not None
        ep = parse_endpoint(endpoint, baud)
        self._ep = ep
        self._sock: socket.socket | None = None
        self._conn = None
        self._dest: tuple[str, int] | None = None
        if ep.kind.startswith("udp"):
            self._sock, self._dest = _open_udp(ep, endpoint, reuse_port)
            self._setup_udp_socket(rcvbuf_bytes)
        else:
            self._conn = _open_stream(ep, endpoint)
        ids = None
        if decode_only is not None:
            ids = {message_id(n) for n in decode_only if getattr(mavlink2, f"MAVLINK_MSG_ID_{n.upper()}", None) is not None}
            ids.add(mavlink2.MAVLINK_MSG_ID_HEARTBEAT)
        self._raw_ids: frozenset[int] | None = None
        if raw:
            self._raw_ids = frozenset(ids) if ids is not None else None
            self._raw = True
            ids = set()
        else:
            self._raw = False
        self._parser = FastParser(ids, verifier=self._verifier)
        self._encoders: dict[tuple[int, int], mavlink2.MAVLink] = {}
        self._recorder = TlogRecorder(record) if record is not None else None
        self._backlog: list[Received] = []
        self._logged_parse_error = False
        self._logged_refusals: set = set()
        # sysid -> where its first autopilot heartbeat came from (where requests to it go)
        self._vehicle_sources: dict[int, Hashable] = {}
        # where STATUSTEXT goes: udpin learns it from the vehicle's heartbeat (or set_peer)
        self._peer: Hashable = None if ep.kind == "udpin" else (self._dest if self._sock is not None else endpoint)
        if self.read_only and ep.kind == "udpout":
            log.warning("read-only udpout link: the remote end may not send anything until it hears from us")

    # -- transport -------------------------------------------------------------------------
    def _setup_udp_socket(self, rcvbuf_bytes: int | None) -> None:
        sock = self._sock
        assert sock is not None
        if rcvbuf_bytes:
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(rcvbuf_bytes))
            except (OSError, OverflowError) as exc:  # pragma: no cover - platform dependent
                log.warning("could not set SO_RCVBUF=%d: %s", rcvbuf_bytes, exc)
        self.stats.rcvbuf_bytes = int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
        if rcvbuf_bytes and self.stats.rcvbuf_bytes < int(rcvbuf_bytes):
            log.warning(
                "UDP receive buffer is %d bytes (asked %d); raise net.core.rmem_max to get more",
                self.stats.rcvbuf_bytes,
                rcvbuf_bytes,
            )
        if sys.platform.startswith("linux"):
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMP, 1)
                self.stats.kernel_timestamps = True
            except OSError:  # pragma: no cover - platform dependent
                self.stats.kernel_timestamps = False
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
                self.stats.kernel_drops = 0
            except OSError:  # pragma: no cover - platform dependent
                self.stats.kernel_drops = None

    @property
    def connection(self):
        """The pymavlink connection of a TCP/serial link (None for UDP: the socket is ours)."""
        return self._conn

    @property
    def local_address(self) -> tuple[str, int] | None:
        """(host, port) the UDP socket is bound to, else None."""
        if self._sock is None:
            return None
        return self._sock.getsockname()

    @property
    def peer(self) -> Hashable:
        """Where STATUSTEXT goes: the vehicle's address (udpin), the destination (udpout), the stream."""
        return self._peer

    def set_peer(self, source: Hashable) -> None:
        """Send STATUSTEXT (and requests to systems heard from ``source``) to ``source`` only.

        ``source`` is a ``Received.source``: a UDP ``(host, port)`` (udpin).  On other links
        the peer is fixed (the udpout destination, the stream) and this is a no-op.
        """
        if self._ep.kind == "udpin":
            self._peer = tuple(source) if isinstance(source, (tuple, list)) else source

    def vehicle_source(self, sysid: int) -> Hashable:
        """Where the first autopilot HEARTBEAT of ``sysid`` came from (None if none yet)."""
        return self._vehicle_sources.get(int(sysid))

    def _read_udp(self) -> tuple[bytes, int, Hashable]:
        """One datagram, its kernel arrival time (µs) and sender; (b'', 0, None) when none is waiting."""
        sock = self._sock
        assert sock is not None
        try:
            data, anc, _flags, addr = sock.recvmsg(_UDP_MAX_PACKET_LEN, _ANC_BUFSIZE)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                return b"", 0, None
            raise TelemetryError(f"link {self.endpoint}: {exc}") from exc
        t_us = 0
        for level, kind, payload in anc:
            if level != socket.SOL_SOCKET:
                continue
            if kind == _SO_TIMESTAMP and len(payload) >= _TIMEVAL.size:
                sec, usec = _TIMEVAL.unpack_from(payload)
                t_us = sec * 1_000_000 + usec
            elif kind == _SO_RXQ_OVFL and len(payload) >= _U32.size:
                # the kernel's running count of datagrams dropped for a full buffer on this socket
                self.stats.kernel_drops = _U32.unpack_from(payload)[0]
        if t_us == 0:
            t_us = time.time_ns() // 1000
        return data, t_us, (addr[0], addr[1])

    def _read_stream(self) -> tuple[bytes, int, Hashable]:
        try:
            # pymavlink prints reconnect notices; keep stdout for the JSON lines of --jsonl -
            with contextlib.redirect_stdout(sys.stderr):
                data = self._conn.recv(4096)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                return b"", 0, None
            raise TelemetryError(f"link {self.endpoint}: {exc}") from exc
        if not data:
            return b"", 0, None
        return bytes(data), time.time_ns() // 1000, self.endpoint

    def read_chunk(self) -> list[Received]:
        """Read what one non-blocking read returns; decode; count; record; return ``Received`` triples."""
        if self._sock is not None:
            data, t_us, source = self._read_udp()
            final = True
        else:
            data, t_us, source = self._read_stream()
            final = False
        if not data:
            return []
        stats = self.stats
        stats.reads += 1
        stats.bytes_received += len(data)
        src = stats.source(source)
        src.reads += 1
        src.bytes += len(data)
        parser = self._parser
        bad_before = parser.bad_data
        skipped_before = parser.bytes_skipped
        try:
            msgs = parser.parse(data, final=final)
        except Exception as exc:  # noqa: BLE001 - a bad packet never kills the monitor
            stats.parse_errors += 1
            parser.reset()
            if not self._logged_parse_error:
                log.warning("undecodable data on %s (%s); such data is skipped and counted", self.endpoint, exc)
                self._logged_parse_error = True
            return []
        nbad = parser.bad_data - bad_before
        stats.bad_data += nbad
        src.bad_data += nbad
        stats.bytes_skipped += parser.bytes_skipped - skipped_before
        for k, v in parser.drops.items():
            stats.drops[k] = v
        t_s = t_us * 1.0e-6  # exactly what mavutil computes when it reads the tlog back
        out = []
        rec = self._recorder
        systems = src.systems
        skm = parser.skip_by_sysid
        src.frames += len(msgs)
        raw_ids = self._raw_ids if self._raw else _NO_IDS
        last_key = counts = None
        for m in msgs:
            raw = type(m) is RawFrame
            if raw:
                key = (m.sysid, m.compid)
                seq = m.seq
            else:
                h = m._header
                key = (h.srcSystem, h.srcComponent)
                seq = h.seq
            if key != last_key:  # a datagram's frames are mostly one component's: one lookup
                last_key = key
                counts = systems.get(key)
                if counts is None:
                    if len(systems) >= MAX_TRACKED_SYSTEMS:
                        key = "other"
                        counts = systems.get(key)
                    if counts is None:
                        counts = systems[key] = SequenceCounts()
            last = counts.last_seq
            if last >= 0 and (seq - last) & 0xFF == 1:  # the in-order frame: SequenceCounts.update, inline
                counts.frames += 1
                counts.last_seq = seq
            else:
                counts.update(seq)
            if raw:
                if rec is not None:
                    rec.write(t_us, m.msgbuf)
                if raw_ids is None or m.msgid in raw_ids:
                    out.append(_received(Received, (m, t_s, source)))
                elif skm and m.msgid in skm.get(m.sysid, ()):
                    out.append(_received(Received, (m, t_s, source)))  # left undecoded on the consumer's word: it counts it
                else:
                    stats.not_decoded += 1
                continue
            if rec is not None:
                rec.write(t_us, m.get_msgbuf())
            if isinstance(m, _HEARTBEAT) and is_vehicle_heartbeat(m):
                self._note_vehicle(m.get_srcSystem(), source)
            out.append(_received(Received, (m, t_s, source)))
        stats.messages += len(out)
        return out

    def _note_vehicle(self, sysid: int, source: Hashable) -> None:
        known = self._vehicle_sources.get(sysid)
        if known is None:
            self._vehicle_sources[sysid] = source
        elif known != source:
            self.stats.heartbeat_conflicts += 1
            if self.stats.heartbeat_conflicts == 1:
                log.warning(
                    "a second source %s sends autopilot heartbeats as sysid %d (first heard from %s); "
                    "replies keep going to %s only",
                    source_label(source), sysid, source_label(known), source_label(known),
                )

    def recv(self, timeout_s: float = 0.1, max_reads: int = 256, max_batch_s: float = 0.005) -> list[Received]:
        """Messages received within ``timeout_s`` (s): waits for the first read, then drains.

        Returns a list of ``Received(msg, t_arrival_s, source)``; messages kept back while
        waiting for a heartbeat come first.  At most ``max_reads`` reads are made per call,
        and reading stops once ``max_batch_s`` (s, wall clock) has passed, so that a
        flooded link still returns control to the caller and the messages already decoded
        are scored without waiting for the junk queued behind them (the latency a flood
        adds stays near ``max_batch_s``).
        """
        if self._backlog:
            out, self._backlog = self._backlog, []
            return out
        out = self.read_chunk()
        if not out and timeout_s > 0:
            if not self.wait_readable(timeout_s):
                self._maybe_flush()
                return []
            out = self.read_chunk()
        t_end = time.perf_counter() + max_batch_s
        for _ in range(max_reads - 1):
            if time.perf_counter() > t_end:
                break
            more = self.read_chunk()
            if not more:
                # a read that gave no message (junk, or nothing waiting): stop if nothing waits
                if not self._readable_now():
                    break
                continue
            out.extend(more)
        self._maybe_flush()
        return out

    def skip_undecoded(self, by_sysid: dict[int, frozenset[int]]) -> None:
        """Leave frames undecoded per vehicle: ``by_sysid`` maps a system id to message ids whose
        valid frames ``recv`` returns as ``RawFrame`` (CRC- and signature-checked, counted,
        recorded, not decoded).  The mapping is read at every frame, so the caller may keep
        updating it (``Monitor.refused_by_sysid``: the fallback streams each vehicle's
        pipeline no longer takes).  Messages already decoded (kept while waiting for a
        heartbeat) are returned as they are."""
        self._parser.skip_by_sysid = by_sysid

    @property
    def datagrams_available(self) -> bool:
        """True when ``recv_datagrams`` can be used: a UDP link without signing."""
        return self._sock is not None and self._verifier is None

    def recv_datagrams(self, timeout_s: float = 0.1, max_reads: int = 256) -> list[tuple[bytes, float, Hashable]]:
        """Whole UDP datagrams ``(data, t_arrival_s, source)`` as received, neither split nor checked
        (kernel arrival time, sender), for a relay that forwards them to a decoder elsewhere
        (``skydrift ingest``).  Only when ``datagrams_available``; counts reads and bytes."""
        if not self.datagrams_available:
            raise TelemetryError(f"link {self.endpoint}: whole datagrams need a UDP link without signing")
        out = []
        stats = self.stats
        for k in range(max_reads):
            data, t_us, source = self._read_udp()
            if not data:
                if k == 0 and timeout_s > 0 and self.wait_readable(timeout_s):
                    continue
                if out and self._readable_now():
                    continue
                break
            stats.reads += 1
            stats.bytes_received += len(data)
            out.append((data, t_us * 1.0e-6, source))
        return out

    def _fileno(self) -> int | None:
        if self._sock is not None:
            return self._sock.fileno()
        return getattr(self._conn, "fd", None)

    def _readable_now(self) -> bool:
        fd = self._fileno()
        if fd is None:
            return False
        try:
            r, _, _ = select.select([fd], [], [], 0)
        except (OSError, ValueError):
            return False
        return bool(r)

    def wait_readable(self, timeout_s: float) -> bool:
        """Block until data may be read or ``timeout_s`` (s) passed."""
        fd = self._fileno()
        if fd is None:
            time.sleep(min(timeout_s, 0.05))
            return True
        try:
            r, _, _ = select.select([fd], [], [], timeout_s)
        except (OSError, ValueError):
            return False
        return bool(r)

    def _maybe_flush(self) -> None:
        if self._recorder is not None:
            self._recorder.maybe_flush()
            self.stats.recorded = self._recorder.n_messages

    def flush(self) -> None:
        """Write the recording to disk now (e.g. on a signal)."""
        if self._recorder is not None and not self._recorder._f.closed:
            self._recorder._f.flush()
            self.stats.recorded = self._recorder.n_messages

    # -- start-up ------------------------------------------------------------------------------
    def wait_heartbeat(self, timeout_s: float = 10.0, sysid: int | Iterable[int] | None = None) -> HeartbeatInfo:
        """Wait for an autopilot HEARTBEAT (of ``sysid``, or of any of several, if given) and return who sent it.

        Everything received meanwhile is kept and returned first by ``recv`` (so the
        monitor sees the link from its first message, as the recording does).  With
        ``udpin`` the heartbeat's sender becomes the peer (``set_peer``) unless one was set.

        Raises
        ------
        TelemetryError
            No matching heartbeat within ``timeout_s`` (s); the message says what was heard.
        """
        deadline = time.monotonic() + float(timeout_s)
        wanted = None if sysid is None else ({int(sysid)} if isinstance(sysid, int) else {int(s) for s in sysid})
        seen: dict[int, str] = {}
        kept: list[Received] = []
        found: HeartbeatInfo | None = None
        while found is None:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            if not self.wait_readable(min(left, 0.2)):
                continue
            for _ in range(256):
                chunk = self.read_chunk()
                if not chunk:
                    if not self._readable_now():
                        break
                    continue
                kept.extend(chunk)
                for m, t, source in chunk:
                    if m.get_type() != "HEARTBEAT":
                        continue
                    src = m.get_srcSystem()
                    seen.setdefault(src, f"sysid {src} type {m.type} autopilot {m.autopilot} from {source_label(source)}")
                    if found is None and is_vehicle_heartbeat(m) and (wanted is None or src in wanted):
                        found = HeartbeatInfo(src, m.get_srcComponent(), int(m.type), int(m.autopilot), t, source)
        self._backlog = kept + self._backlog
        self._maybe_flush()
        if found is None:
            heard = ", ".join(seen.values()) or "no HEARTBEAT at all"
            who = f"from sysid {' or '.join(map(str, sorted(wanted)))}" if wanted is not None else "from an autopilot"
            refused = ""
            if self._verifier is not None:
                refused = (f"; signing: {self.stats.drops['unsigned']} unsigned and "
                           f"{self.stats.drops['bad_signature']} badly signed frames refused")
            raise TelemetryError(
                f"no HEARTBEAT {who} on {self.endpoint} within {timeout_s:g} s "
                f"({self.stats.messages} messages received; heard: {heard}{refused})"
            )
        if self._ep.kind == "udpin" and self._peer is None:
            self._peer = found.source
        return found

    # -- sending (the only two things we ever send) ----------------------------------------
    def _encoder(self, sysid: int, compid: int) -> mavlink2.MAVLink:
        key = (sysid, compid)
        enc = self._encoders.get(key)
        if enc is None:
            enc = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
            if self._signing_key is not None:
                enc_ts = self._verifier.timestamp if self._verifier is not None else None
                enable_outgoing_signing(enc, self._signing_key, self._signing_link_id, enc_ts)
            self._encoders[key] = enc
        return enc

    def _refuse(self, why: str) -> bool:
        self.stats.sends_refused += 1
        if why not in self._logged_refusals:
            self._logged_refusals.add(why)
            log.warning("not sending: %s", why)
        return False

    def _send(self, msg, dest: Hashable, system_id: int | None = None) -> bool:
        if self.read_only:
            return False
        enc = self._encoder(self.system_id if system_id is None else system_id, self.component_id)
        if self._verifier is not None:  # a signing timestamp above everything we heard
            enc.signing.timestamp = max(enc.signing.timestamp, self._verifier.timestamp + 1)
        buf = msg.pack(enc)
        enc.seq = (enc.seq + 1) % 256  # pack() does not advance it (MAVLink.send would)
        try:
            if self._sock is not None:
                self._sock.sendto(buf, dest)
            else:
                self._conn.write(buf)
        except OSError as exc:
            log.warning("could not send %s on %s: %s", msg.get_type(), self.endpoint, exc)
            return False
        self.stats.messages_sent += 1
        return True

    def request_message_interval(self, target_sysid: int, target_compid: int, msg_id: int, rate_hz: float) -> bool:
        """Send MAV_CMD_SET_MESSAGE_INTERVAL for one message at ``rate_hz`` (Hz, > 0, finite).

        Sent only to a system that has sent an autopilot HEARTBEAT on this link, and with
        ``udpin`` only to the address it came from.  False if not sent (read-only, refused).
        """
        if self.read_only:
            return False
        if not (isinstance(rate_hz, (int, float)) and 0 < rate_hz < float("inf")):
            return self._refuse(f"message interval for a rate of {rate_hz!r} Hz (must be a finite number > 0)")
        source = self._vehicle_sources.get(int(target_sysid))
        if source is None:
            return self._refuse(f"requests to sysid {target_sysid}: no autopilot HEARTBEAT from it on this link")
        dest = source if self._ep.kind == "udpin" else self._peer
        interval_us = float(round(1e6 / rate_hz))
        msg = mavlink2.MAVLink_command_long_message(
            target_sysid,
            target_compid,
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
            0,
            float(msg_id),
            interval_us,
            0,
            0,
            0,
            0,
            0,
        )
        return self._send(msg, dest)

    def request_streams(self, target_sysid: int, target_compid: int, names: Iterable[str], rate_hz: float) -> list[str]:
        """Request each named stream at ``rate_hz`` (Hz); return the names requested (none if read-only)."""
        done = []
        for name in names:
            try:
                mid = message_id(name)
            except TelemetryError:
                log.warning("not requesting unknown message %s", name)
                continue
            if self.request_message_interval(target_sysid, target_compid, mid, rate_hz):
                done.append(name)
        return done

    def send_statustext(self, text: str, severity: int = mavlink2.MAV_SEVERITY_WARNING, sysid: int | None = None,
                        compid: int | None = None, *, as_system: int | None = None) -> bool:
        """Send one STATUSTEXT (text cut to 50 characters) to the peer; False if read-only or no peer.

        It goes out under the link's own ``system_id``/``component_id`` with the link's
        running sequence: ``sysid`` and ``compid`` are accepted for old callers and ignored
        (a warning under the vehicle's own sysid would impersonate the vehicle).
        ``as_system`` (1..255) is the one explicit exception: the system id to send this
        text under, still with the link's ``component_id`` (QGroundControl lists a
        STATUSTEXT only under the system id of a vehicle it knows; component 191 keeps it
        apart from the autopilot's own texts).
        """
        if self.read_only:
            return False
        if self._peer is None:
            return self._refuse("STATUSTEXT: no peer yet (no vehicle heartbeat on this udpin link)")
        if as_system is not None and not 1 <= int(as_system) <= 255:
            return self._refuse(f"STATUSTEXT as system {as_system!r} (must be 1..255)")
        raw = text.encode("ascii", "replace")[:50]
        msg = mavlink2.MAVLink_statustext_message(severity, raw)
        return self._send(msg, self._peer, None if as_system is None else int(as_system))

    def close(self) -> None:
        """Close the recording and the connection."""
        if self._recorder is not None:
            self._recorder.close()
            self.stats.recorded = self._recorder.n_messages
        try:
            if self._sock is not None:
                self._sock.close()
            else:
                self._conn.close()
        except Exception:  # noqa: BLE001 - closing a dead link is not an error
            pass

    def __enter__(self) -> "MavlinkLink":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
