"""Live MAVLink links: open, wait for a vehicle, timestamp at arrival, record.

A link is opened from the connection strings MAVProxy and pymavlink users know
(``udpin:0.0.0.0:14550``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, ``/dev/ttyACM0``
or ``/dev/ttyUSB0,57600`` for a serial device).  pymavlink's connection object
is used for the raw transport only; decoding is done here (``FastParser``: the
same pymavlink message objects, with the CRC computed in C), so that every
message of one read carries the same *arrival* timestamp.  For UDP the arrival
time is the kernel's receive timestamp (``SO_TIMESTAMP``), so time a datagram
spends queued in the socket buffer while the process is busy is not hidden;
other transports use the host clock at read time.

UDP receive buffer: a monitor of many vehicles should ask for a large one
(``rcvbuf_bytes``, ``skydrift monitor --rcvbuf``, default 8 MiB) so that a burst
or a short stall does not overflow it.  Linux caps the request at
``net.core.rmem_max`` (``sysctl -w net.core.rmem_max=8388608`` raises the cap);
the size obtained is in ``LinkStats.rcvbuf_bytes`` and a smaller one is logged.

Recording (``--record FILE.tlog``) writes each received message exactly as it
came, prefixed by the same 8-byte big-endian microsecond UNIX timestamp that the
monitor used as its arrival time: replaying the tlog with
``mavutil.mavlink_connection(path)`` gives messages whose ``_timestamp`` equals
the live ``t_arrival_s`` bit for bit (both are ``t_us * 1.0e-6``).

The only things a link ever sends are MAV_CMD_SET_MESSAGE_INTERVAL requests and
STATUSTEXT messages; with ``read_only=True`` it sends nothing at all.
"""

from __future__ import annotations

import binascii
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
from typing import Iterable

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ..errors import TelemetryError

log = logging.getLogger(__name__)

#: MAV_COMP_ID_MISSIONPLANNER: the component id a ground-station tool uses for its requests.
GCS_COMPONENT_ID = 190
#: MAV_COMP_ID_ONBOARD_COMPUTER: the component id STATUSTEXT warnings are sent from.
MONITOR_COMPONENT_ID = 191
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
_UDP_MAX_PACKET_LEN = 65535
# Linux: SO_TIMESTAMP (= SCM_TIMESTAMP) is 29 on the common architectures; Python has no constant.
_SO_TIMESTAMP = getattr(socket, "SO_TIMESTAMP", 29)
_TIMEVAL = struct.Struct("@ll")
_TLOG_STAMP = struct.Struct(">Q")


# -- fast decoding ---------------------------------------------------------------------------------
# X.25 (CRC-16/MCRF4XX) is the bit-reflected twin of CRC-16/CCITT, which binascii computes in C:
# reflect every input byte, run crc_hqx, reflect the 16-bit result.
_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def _rev16(x: int) -> int:
    return (_REV8[x & 0xFF] << 8) | _REV8[x >> 8]


def x25_crc(data: bytes) -> int:
    """CRC-16/MCRF4XX of ``data`` (MAVLink's checksum), computed in C via ``binascii.crc_hqx``."""
    return _rev16(binascii.crc_hqx(data.translate(_REV8), 0xFFFF))


class _Layout:
    """How to turn one message type's wire payload into a pymavlink message (as pymavlink's decode does)."""

    __slots__ = ("cls", "unpack", "unpack_from", "size", "crc_extra", "plain", "orders", "slices", "has_bytes", "names",
                 "template", "direct", "build")

    def __init__(self, cls) -> None:
        self.cls = cls
        self.unpack = cls.unpacker.unpack
        self.unpack_from = cls.unpacker.unpack_from
        self.size = cls.unpacker.size
        self.crc_extra = bytes([cls.crc_extra]).translate(_REV8)
        lengths = cls.lengths
        self.plain = sum(lengths) == len(lengths)
        self.orders = list(cls.orders)
        self.slices = [(sum(lengths[:o]), lengths[o]) for o in cls.orders]
        self.has_bytes = any(f == "char" or f.startswith("char[") for f in cls.fieldtypes)
        self.names = list(cls.fieldnames)
        # The attributes pymavlink's constructors set besides the fields.  Filling the instance
        # dict directly is much faster than the constructor; it is only done for the message
        # types whose constructor provably does nothing else (checked here on a zero payload;
        # text fields, for one, get extra processing).
        self.template = {
            "_payload": None, "_msgbuf": None, "_crc": None, "_fieldnames": cls.fieldnames, "_type": cls.msgname,
            "_signed": False, "_link_id": None, "_instances": None, "_instance_field": cls.instance_field,
            "_instance_offset": cls.instance_offset,
        }
        self.direct = False
        if not self.has_bytes:
            try:
                probe = cls(*self.args(self.unpack(bytes(self.size))))
                d = probe.__dict__
                self.direct = set(d) == set(self.template) | set(self.names) | {"_header"} and all(
                    d[k] == v for k, v in self.template.items() if k not in ("_payload", "_msgbuf", "_crc")
                )
            except Exception:  # noqa: BLE001 - unusual type: use the constructor
                self.direct = False
        self.build = self._compile() if self.direct else None

    def _compile(self):
        """A function: unpacked wire tuple -> the message's instance dict, as one dict display.

        Generated from pymavlink's own field tables (names, wire order, array lengths); this
        is what makes decoding cheap.
        """
        ns = {f"_v{k}": v for k, v in enumerate(self.template.values())}
        items = [f"{k!r}: _v{j}" for j, k in enumerate(self.template)]
        for name, (tip, k) in zip(self.names, self.slices):
            if not name.isidentifier():
                return None
            items.append(f"{name!r}: t[{tip}]" if k == 1 else f"{name!r}: list(t[{tip}:{tip + k}])")
        args = ", ".join(f"_v{k}=_v{k}" for k in range(len(ns)))
        return eval(f"lambda t, {args}: {{{', '.join(items)}}}", ns)  # noqa: S307 - code built from pymavlink's tables

    def args(self, t: tuple) -> list:
        """Constructor arguments from the unpacked wire tuple (wire order -> declaration order, arrays)."""
        if self.plain:
            args = [t[o] for o in self.orders]
        else:
            args = [t[tip] if (k == 1 or isinstance(t[tip], bytes)) else list(t[tip : tip + k]) for tip, k in self.slices]
        if self.has_bytes:
            args = [a.rstrip(b"\x00") if isinstance(a, bytes) else a for a in args]
        return args


class RawFrame:
    """A valid MAVLink frame that was not decoded (its raw bytes, for recording)."""

    __slots__ = ("msgbuf",)

    def __init__(self, msgbuf: bytes) -> None:
        self.msgbuf = msgbuf


class FastParser:
    """A MAVLink 1/2 frame parser that decodes what pymavlink decodes, several times faster.

    It splits frames, checks the CRC (with the message's CRC extra) in C, and
    builds the same pymavlink message objects (same fields, header, raw
    ``get_msgbuf()``) as ``MAVLink.parse_buffer`` with robust parsing.  Frames it
    does not handle itself (signed frames, unknown message ids) go to pymavlink's
    own decoder (an unknown id is only taken when another frame or the end of the
    data follows it: it has no CRC extra to check).  Bytes that are not a valid
    frame are skipped one by one until the next start marker, and each such
    stretch is counted in ``bad_data``.
    """

    def __init__(self, decode_ids: set[int] | None = None) -> None:
        self._buf = b""
        self._layouts: dict[int, _Layout | None] = {}
        self._decode_ids = None if decode_ids is None else frozenset(decode_ids)
        self._fallback = mavlink2.MAVLink(None)
        self._fallback.robust_parsing = True
        self.bad_data = 0

    def _layout(self, msgid: int) -> _Layout | None:
        cls = mavlink2.mavlink_map.get(msgid)
        lay = _Layout(cls) if cls is not None else None
        self._layouts[msgid] = lay
        return lay

    def _known_frame_inside(self, buf: bytes, start: int, end: int) -> bool:
        """True when a CRC-valid frame of a known message starts in buf[start:end] (then a frame of
        unknown id spanning it is garbage that happens to begin with a start marker)."""
        n = len(buf)
        j = start
        while j < end:
            a, b = buf.find(b"\xfd", j, end), buf.find(b"\xfe", j, end)
            j = min(x for x in (a, b, end) if x >= 0)
            if j >= end:
                return False
            if buf[j] == 0xFD and j + 10 <= n:
                ln, hdr, msgid = buf[j + 1], 10, buf[j + 7] | (buf[j + 8] << 8) | (buf[j + 9] << 16)
            elif buf[j] == 0xFE and j + 6 <= n:
                ln, hdr, msgid = buf[j + 1], 6, buf[j + 5]
            else:
                return False
            lay = self._layouts.get(msgid, 0)
            if lay == 0:
                lay = self._layout(msgid)
            crc_at = j + hdr + ln
            if lay is not None and crc_at + 2 <= n:
                calc = binascii.crc_hqx(lay.crc_extra, binascii.crc_hqx(buf[j + 1 : crc_at].translate(_REV8), 0xFFFF))
                if ((_REV8[calc & 0xFF] << 8) | _REV8[calc >> 8]) == (buf[crc_at] | (buf[crc_at + 1] << 8)):
                    return True
            j += 1
        return False

    def _slow(self, frame: bytes):
        try:
            return self._fallback.decode(bytearray(frame))
        except Exception:  # noqa: BLE001 - a damaged frame: resynchronise
            return None

    def parse(self, data: bytes) -> list:
        """Feed bytes; return the complete messages they finish (a partial frame is kept).

        With ``decode_ids``, frames of other message ids are CRC-checked and returned as
        ``RawFrame`` (raw bytes only, for recording) instead of being decoded.
        """
        buf = self._buf + data if self._buf else data
        decode_ids = self._decode_ids
        out = []
        i = 0
        n = len(buf)
        bad = False
        layouts = self._layouts
        crc_hqx = binascii.crc_hqx
        rev8 = _REV8
        new_header = mavlink2.MAVLink_header.__new__
        header_cls = mavlink2.MAVLink_header
        while i < n:
            stx = buf[i]
            if stx == 0xFD:
                if n - i < 10:
                    break
                ln = buf[i + 1]
                incompat = buf[i + 2]
                end = i + 12 + ln + (13 if incompat & 0x01 else 0)
                if end > n:
                    break
                msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
                hdr = 10
            elif stx == 0xFE:
                if n - i < 6:
                    break
                ln = buf[i + 1]
                incompat = 0
                end = i + 8 + ln
                if end > n:
                    break
                msgid = buf[i + 5]
                hdr = 6
            else:
                if not bad:
                    self.bad_data += 1
                    bad = True
                i += 1
                continue
            lay = layouts.get(msgid, 0)
            if lay == 0:
                lay = self._layout(msgid)
            if lay is None or incompat & 0x01:
                # An unknown message id cannot be CRC-checked (no CRC extra), so a start marker
                # inside garbage would swallow real packets: accept it only when another frame
                # (or the end of the data) follows.
                plausible = (end == n or buf[end] in (0xFD, 0xFE)) and not self._known_frame_inside(buf, i + 1, end)
                m = self._slow(buf[i:end]) if plausible else None
                if m is None or m.get_type() == "BAD_DATA":
                    if not bad:
                        self.bad_data += 1
                        bad = True
                    i += 1
                    continue
                if lay is None:  # pymavlink leaves an unknown message's header empty: fill it in
                    if hdr == 10:
                        m._header = header_cls(msgid, incompat, buf[i + 3], ln, buf[i + 4], buf[i + 5], buf[i + 6])
                    else:
                        m._header = header_cls(msgid, 0, 0, ln, buf[i + 2], buf[i + 3], buf[i + 4])
                out.append(m)
                bad = False
                i = end
                continue
            crc_at = i + hdr + ln
            calc = crc_hqx(lay.crc_extra, crc_hqx(buf[i + 1 : crc_at].translate(rev8), 0xFFFF))
            crc = buf[crc_at] | (buf[crc_at + 1] << 8)
            if ((rev8[calc & 0xFF] << 8) | rev8[calc >> 8]) != crc:
                if not bad:
                    self.bad_data += 1
                    bad = True
                i += 1
                continue
            bad = False
            if decode_ids is not None and msgid not in decode_ids:
                out.append(RawFrame(buf[i:end]))
                i = end
                continue
            size = lay.size
            if ln == size:
                t = lay.unpack_from(buf, i + hdr)
            else:
                payload = buf[i + hdr : crc_at]
                t = lay.unpack(payload + bytes(size - ln) if ln < size else payload[:size])
            msgbuf = bytearray(buf[i:end])
            build = lay.build
            if build is not None:
                m = lay.cls.__new__(lay.cls)
                d = build(t)
                m.__dict__ = d
            else:
                m = lay.cls(*lay.args(t))
                d = m.__dict__
            d["_msgbuf"] = msgbuf
            d["_payload"] = msgbuf[6:-2]
            d["_crc"] = crc
            h = new_header(header_cls)
            if hdr == 10:
                h.__dict__ = {"mlen": ln, "seq": buf[i + 4], "srcSystem": buf[i + 5], "srcComponent": buf[i + 6],
                              "msgId": msgid, "incompat_flags": incompat, "compat_flags": buf[i + 3]}
            else:
                h.__dict__ = {"mlen": ln, "seq": buf[i + 2], "srcSystem": buf[i + 3], "srcComponent": buf[i + 4],
                              "msgId": msgid, "incompat_flags": 0, "compat_flags": 0}
            d["_header"] = h
            out.append(m)
            i = end
        self._buf = buf[i:] if i < n else b""
        return out


def is_vehicle_heartbeat(msg) -> bool:
    """True for a HEARTBEAT sent by an autopilot (not a GCS, camera, gimbal, ...)."""
    return (
        msg.get_type() == "HEARTBEAT"
        and msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID
        and msg.type not in _NON_VEHICLE_TYPES
    )


def message_id(name: str) -> int:
    """MAVLink message id of a message name (``"ATTITUDE"`` -> 30); raises ``TelemetryError``."""
    mid = getattr(mavlink2, f"MAVLINK_MSG_ID_{name.upper()}", None)
    if mid is None:
        raise TelemetryError(f"unknown MAVLink message name {name!r}")
    return int(mid)


@dataclass(frozen=True)
class HeartbeatInfo:
    """The vehicle a link locked onto (from its first autopilot HEARTBEAT)."""

    sysid: int
    compid: int
    mav_type: int
    autopilot: int
    t_arrival_s: float

    @property
    def description(self) -> str:
        """Human-readable ``'sysid 1 (PX4, QUADROTOR)'``."""
        ap = mavlink2.enums["MAV_AUTOPILOT"].get(self.autopilot)
        ty = mavlink2.enums["MAV_TYPE"].get(self.mav_type)
        ap_name = ap.name.replace("MAV_AUTOPILOT_", "") if ap else str(self.autopilot)
        ty_name = ty.name.replace("MAV_TYPE_", "") if ty else str(self.mav_type)
        return f"sysid {self.sysid} ({ap_name}, {ty_name})"


@dataclass
class LinkStats:
    """Counters of one link (all since it was opened)."""

    reads: int = 0
    bytes_received: int = 0
    messages: int = 0
    not_decoded: int = 0
    bad_data: int = 0
    parse_errors: int = 0
    messages_sent: int = 0
    recorded: int = 0
    rcvbuf_bytes: int | None = None
    kernel_timestamps: bool = False

    def to_dict(self) -> dict:
        """Plain dict (for JSON output)."""
        return dict(self.__dict__)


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


class MavlinkLink:
    """A live MAVLink connection that timestamps messages at arrival.

    Parameters
    ----------
    endpoint : str
        pymavlink/MAVProxy connection string: ``udpin:0.0.0.0:14550``, ``udpout:HOST:PORT``,
        ``udp:`` (= udpin), ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``, or a serial device
        ``/dev/ttyUSB0`` / ``/dev/ttyUSB0,57600`` / ``COM3``.
    baud : int
        Serial baud rate (bit/s) when ``endpoint`` is a device without ``,BAUD``.
    read_only : bool
        Send nothing at all (no rate requests, no STATUSTEXT).
    record : str or Path, optional
        Record every received message to this .tlog (see module docstring).
    rcvbuf_bytes : int, optional
        Ask for this UDP socket receive buffer (bytes).  Linux caps it at
        ``net.core.rmem_max`` (raise it with ``sysctl -w net.core.rmem_max=N``);
        the size obtained is in ``stats.rcvbuf_bytes``.
    gcs_system_id : int
        System id of the requests this link sends (255 = a ground station).
    decode_only : iterable of str, optional
        Decode only these message types (HEARTBEAT always); the others are still
        CRC-checked and recorded but not returned by ``recv`` (saves CPU on a busy link).

    Notes
    -----
    ``recv`` returns each message with its arrival time ``t_arrival_s`` (s since the
    UNIX epoch, a whole number of microseconds, the value written to the tlog).
    """

    def __init__(
        self,
        endpoint: str,
        *,
        baud: int = 57600,
        read_only: bool = False,
        record: str | Path | None = None,
        rcvbuf_bytes: int | None = None,
        gcs_system_id: int = 255,
        decode_only: Iterable[str] | None = None,
    ) -> None:
        self.endpoint = endpoint
        self.read_only = bool(read_only)
        self.stats = LinkStats()
        self._conn = _open_connection(endpoint, baud)
        self._sock: socket.socket | None = None
        self._udp_server = False
        if isinstance(self._conn, mavutil.mavudp):
            self._sock = self._conn.port
            self._udp_server = bool(self._conn.udp_server)
            self._setup_udp_socket(rcvbuf_bytes)
        ids = None
        if decode_only is not None:
            ids = {message_id(n) for n in decode_only if getattr(mavlink2, f"MAVLINK_MSG_ID_{n.upper()}", None) is not None}
            ids.add(mavlink2.MAVLINK_MSG_ID_HEARTBEAT)
        self._parser = FastParser(ids)
        self._gcs_system_id = int(gcs_system_id)
        self._encoders: dict[tuple[int, int], mavlink2.MAVLink] = {}
        self._recorder = TlogRecorder(record) if record is not None else None
        self._backlog: list[tuple[object, float]] = []
        self._logged_parse_error = False
        if self.read_only and endpoint.startswith("udpout:"):
            log.warning("read-only udpout link: the remote end may not send anything until it hears from us")

    # -- transport -------------------------------------------------------------------------
    def _setup_udp_socket(self, rcvbuf_bytes: int | None) -> None:
        sock = self._sock
        assert sock is not None
        if rcvbuf_bytes:
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(rcvbuf_bytes))
            except OSError as exc:  # pragma: no cover - platform dependent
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

    @property
    def connection(self):
        """The underlying pymavlink connection (transport only)."""
        return self._conn

    @property
    def local_address(self) -> tuple[str, int] | None:
        """(host, port) the UDP socket is bound to, else None."""
        if self._sock is None:
            return None
        return self._sock.getsockname()

    def _read_udp(self) -> tuple[bytes, int]:
        """One datagram and its kernel arrival time (µs); (b'', 0) when none is waiting."""
        sock = self._sock
        assert sock is not None
        try:
            if self.stats.kernel_timestamps:
                data, anc, _flags, addr = sock.recvmsg(_UDP_MAX_PACKET_LEN, 64)
            else:
                data, addr = sock.recvfrom(_UDP_MAX_PACKET_LEN)
                anc = ()
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                return b"", 0
            raise
        t_us = 0
        for level, kind, payload in anc:
            if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMP and len(payload) >= _TIMEVAL.size:
                sec, usec = _TIMEVAL.unpack_from(payload)
                t_us = sec * 1_000_000 + usec
        if t_us == 0:
            t_us = time.time_ns() // 1000
        conn = self._conn
        # Mirror pymavlink's address learning so that what we send reaches the sender.
        if self._udp_server:
            conn.clients.add(addr)
            conn.clients_last_alive[addr] = time.time()
        elif conn.broadcast:
            conn.last_address = addr
        return data, t_us

    def _read_stream(self) -> tuple[bytes, int]:
        try:
            # pymavlink prints reconnect notices; keep stdout for the JSON lines of --jsonl -
            with contextlib.redirect_stdout(sys.stderr):
                data = self._conn.recv(4096)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                return b"", 0
            raise TelemetryError(f"link {self.endpoint}: {exc}") from exc
        if not data:
            return b"", 0
        return bytes(data), time.time_ns() // 1000

    def read_chunk(self) -> list[tuple[object, float]]:
        """Read what one non-blocking read returns; decode; record; return (msg, t_arrival_s) pairs."""
        data, t_us = self._read_udp() if self._sock is not None else self._read_stream()
        if not data:
            return []
        self.stats.reads += 1
        self.stats.bytes_received += len(data)
        bad_before = self._parser.bad_data
        try:
            msgs = self._parser.parse(data)
        except Exception as exc:  # noqa: BLE001 - a bad packet never kills the monitor
            self.stats.parse_errors += 1
            if not self._logged_parse_error:
                log.warning("undecodable data on %s (%s); such data is skipped and counted", self.endpoint, exc)
                self._logged_parse_error = True
            return []
        t_s = t_us * 1.0e-6  # exactly what mavutil computes when it reads the tlog back
        out = []
        rec = self._recorder
        self.stats.bad_data += self._parser.bad_data - bad_before
        for m in msgs:
            if type(m) is RawFrame:
                self.stats.not_decoded += 1
                if rec is not None:
                    rec.write(t_us, m.msgbuf)
                continue
            if rec is not None:
                rec.write(t_us, m.get_msgbuf())
            out.append((m, t_s))
        self.stats.messages += len(out)
        return out

    def recv(self, timeout_s: float = 0.1, max_reads: int = 256) -> list[tuple[object, float]]:
        """Messages received within ``timeout_s`` (s): waits for the first read, then drains.

        Returns a list of ``(msg, t_arrival_s)``; messages kept back while waiting for a
        heartbeat come first.  At most ``max_reads`` reads are made per call so that a
        flooded link still returns control to the caller.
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
        for _ in range(max_reads - 1):
            more = self.read_chunk()
            if not more:
                break
            out.extend(more)
        self._maybe_flush()
        return out

    def wait_readable(self, timeout_s: float) -> bool:
        """Block until data may be read or ``timeout_s`` (s) passed."""
        fd = self._sock.fileno() if self._sock is not None else getattr(self._conn, "fd", None)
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

    # -- start-up ------------------------------------------------------------------------------
    def wait_heartbeat(self, timeout_s: float = 10.0, sysid: int | None = None) -> HeartbeatInfo:
        """Wait for an autopilot HEARTBEAT (of ``sysid`` if given) and return who sent it.

        Everything received meanwhile is kept and returned first by ``recv`` (so the
        monitor sees the link from its first message, as the recording does).

        Raises
        ------
        TelemetryError
            No matching heartbeat within ``timeout_s`` (s); the message says what was heard.
        """
        deadline = time.monotonic() + float(timeout_s)
        seen: dict[int, str] = {}
        kept: list[tuple[object, float]] = []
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
                    break
                kept.extend(chunk)
                for m, t in chunk:
                    if m.get_type() != "HEARTBEAT":
                        continue
                    src = m.get_srcSystem()
                    seen.setdefault(src, f"sysid {src} type {m.type} autopilot {m.autopilot}")
                    if found is None and is_vehicle_heartbeat(m) and (sysid is None or src == sysid):
                        found = HeartbeatInfo(src, m.get_srcComponent(), int(m.type), int(m.autopilot), t)
        self._backlog = kept + self._backlog
        self._maybe_flush()
        if found is None:
            heard = ", ".join(seen.values()) or "no HEARTBEAT at all"
            who = f"from sysid {sysid}" if sysid is not None else "from an autopilot"
            raise TelemetryError(
                f"no HEARTBEAT {who} on {self.endpoint} within {timeout_s:g} s "
                f"({self.stats.messages} messages received; heard: {heard})"
            )
        return found

    # -- sending (the only two things we ever send) ----------------------------------------
    def _encoder(self, sysid: int, compid: int) -> mavlink2.MAVLink:
        key = (sysid, compid)
        enc = self._encoders.get(key)
        if enc is None:
            enc = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
            self._encoders[key] = enc
        return enc

    def _send(self, msg, sysid: int, compid: int) -> bool:
        if self.read_only:
            return False
        buf = msg.pack(self._encoder(sysid, compid))
        try:
            self._conn.write(buf)
        except OSError as exc:
            log.warning("could not send %s on %s: %s", msg.get_type(), self.endpoint, exc)
            return False
        self.stats.messages_sent += 1
        return True

    def request_message_interval(self, target_sysid: int, target_compid: int, msg_id: int, rate_hz: float) -> bool:
        """Send MAV_CMD_SET_MESSAGE_INTERVAL for one message at ``rate_hz`` (Hz); False if read-only."""
        interval_us = float(round(1e6 / rate_hz)) if rate_hz > 0 else -1.0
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
        return self._send(msg, self._gcs_system_id, GCS_COMPONENT_ID)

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

    def send_statustext(self, text: str, severity: int = mavlink2.MAV_SEVERITY_WARNING, sysid: int = 1, compid: int = MONITOR_COMPONENT_ID) -> bool:
        """Send one STATUSTEXT (text cut to 50 characters) as ``sysid``/``compid``; False if read-only."""
        raw = text.encode("ascii", "replace")[:50]
        msg = mavlink2.MAVLink_statustext_message(severity, raw)
        return self._send(msg, sysid, compid)

    def close(self) -> None:
        """Close the recording and the connection."""
        if self._recorder is not None:
            self._recorder.close()
            self.stats.recorded = self._recorder.n_messages
        try:
            self._conn.close()
        except Exception:  # noqa: BLE001 - closing a dead link is not an error
            pass

    def __enter__(self) -> "MavlinkLink":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _open_connection(endpoint: str, baud: int):
    """Open the pymavlink transport for a connection string; TelemetryError with a clear message."""
    ep = endpoint.strip()
    if not ep:
        raise TelemetryError("empty connection string")
    known = ("udpin:", "udpout:", "udp:", "udpbcast:", "tcp:", "tcpin:")
    is_net = ep.startswith(known)
    if not is_net:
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
        try:
            import serial  # noqa: F401  (pymavlink needs pyserial for serial ports)
        except ImportError as exc:
            raise TelemetryError(f"serial link {dev!r} needs pyserial: pip install pyserial") from exc
        if not os.path.exists(dev) and not dev.upper().startswith("COM"):
            raise TelemetryError(f"serial device {dev!r} does not exist")
        ep = dev
    try:
        return mavutil.mavlink_connection(ep, baud=baud, autoreconnect=True, source_system=255, source_component=GCS_COMPONENT_ID)
    except (OSError, ValueError) as exc:
        raise TelemetryError(f"cannot open {endpoint!r}: {exc}") from exc
