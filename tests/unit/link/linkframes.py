"""MAVLink frames for the link tests, encoded and decoded by pymavlink (the reference)."""

from __future__ import annotations

import socket

from pymavlink.dialects.v20 import ardupilotmega as mavlink2


def pack(msg, sysid: int = 1, compid: int = 1, seq: int = 0, v1: bool = False, key: bytes | None = None,
         link_id: int = 0, timestamp: int = 1) -> bytes:
    """One frame as pymavlink encodes it (optionally MAVLink 1, optionally signed)."""
    enc = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    enc.seq = seq
    if key is not None:
        enc.signing.secret_key = key
        enc.signing.sign_outgoing = True
        enc.signing.link_id = link_id
        enc.signing.timestamp = timestamp
    return msg.pack(enc, force_mavlink1=v1)


def heartbeat(sysid: int = 1, compid: int = 1, seq: int = 0, mav_type=mavlink2.MAV_TYPE_QUADROTOR,
              autopilot=mavlink2.MAV_AUTOPILOT_PX4, **kw) -> bytes:
    return pack(mavlink2.MAVLink_heartbeat_message(mav_type, autopilot, 0, 0, 4, 3), sysid, compid, seq, **kw)


def attitude(k: int, sysid: int = 1, seq: int = 0, **kw) -> bytes:
    return pack(mavlink2.MAVLink_attitude_message(k, 0.01 * k, 0.0, 0.0, 0.0, 0.0, 0.0), sysid, 1, seq, **kw)


def recv_all(sock: socket.socket) -> list:
    """Every MAVLink message that arrives on ``sock`` until its timeout, decoded by pymavlink."""
    parser = mavlink2.MAVLink(None)
    out = []
    while True:
        try:
            out += parser.parse_buffer(sock.recv(4096)) or []
        except socket.timeout:
            return out
