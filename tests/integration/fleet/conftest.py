"""Fleet-mode test fixtures: a NATS server with JetStream on a free port (Debian's ``nats-server``),
a calibrated profile, an attacked simulated flight, and a sender that replays it as several vehicles.

Under ``CI=true`` a missing ``nats-server`` or nats-py is an error, never a skip (.ci/run installs them).
"""

from __future__ import annotations

import asyncio
import os
import socket
import sys
import threading
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from skydrift.fleet.server import NatsServer, find_nats_server

NATS_SERVER = find_nats_server()
CI = os.environ.get("CI", "").lower() == "true"


def _need(ok: bool, why: str) -> None:
    if not ok:
        if CI:
            pytest.fail(f"CI=true but {why} (see .ci/run and the 'test' extra)")
        pytest.skip(why)


@pytest.fixture
def nats_server(tmp_path):
    """A ``NatsServer`` (skydrift.fleet.server) started on a free port; ``stop()`` / ``start()`` restart it."""
    _need(NATS_SERVER is not None, "nats-server is not installed (apt-get install nats-server)")
    try:
        import msgpack  # noqa: F401
        import nats  # noqa: F401
    except ModuleNotFoundError as exc:
        _need(False, f"the fleet extra is not installed ({exc.name})")
    b = NatsServer(tmp_path / "jetstream", executable=NATS_SERVER)
    b.start()
    try:
        yield b
    finally:
        b.kill()


def _cli(*args: str) -> None:
    from skydrift.cli import app

    r = CliRunner().invoke(app, list(args))
    assert r.exit_code == 0, r.output


@pytest.fixture(scope="session")
def fleet_flights(tmp_path_factory):
    """(profiles dir holding default.json, attacked flight tlog): the e2e monitor test's flights."""
    d = tmp_path_factory.mktemp("fleet_flights")
    for seed in (1, 2):
        _cli("simulate", "--scenario", "hover", "--seed", str(seed), "--out", str(d / f"nom{seed}"), "--no-progress")
    prof = d / "profiles"
    prof.mkdir()
    _cli("calibrate", str(d / "nom1" / "flight.tlog"), str(d / "nom2" / "flight.tlog"), "-o", str(prof / "default.json"), "--no-progress")
    _cli("simulate", "--scenario", "hover", "--attack", "imu-bias", "--onset", "5", "--accel-rate", "0.3", "--seed", "5",
         "--out", str(d / "attack"), "--no-progress")
    return prof, d / "attack" / "flight.tlog"


def load_packets(tlog: Path) -> list[tuple[float, object]]:
    """(t_rel_s, pymavlink message) of the monitor's message types in a tlog."""
    from pymavlink import mavutil

    from skydrift.fleet.ingest import FORWARDED_TYPES

    wanted = set(FORWARDED_TYPES)
    conn = mavutil.mavlink_connection(str(tlog))
    out, t0 = [], None
    while True:
        m = conn.recv_match()
        if m is None:
            break
        if m.get_type() not in wanted:
            continue
        t0 = m._timestamp if t0 is None else t0
        out.append((m._timestamp - t0, m))
    return out


def vehicle_cycles(packets, sysids, cycle_s: float = 0.02) -> list[tuple[float, list[bytes]]]:
    """The flight re-sent by each system id: per 20 ms cycle, one datagram per vehicle."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    encs = {s: mavlink2.MAVLink(None, srcSystem=s, srcComponent=1) for s in sysids}
    bins: dict[int, dict[int, list[bytes]]] = {}
    for t, m in packets:
        k = int(t / cycle_s + 1e-6)
        per = bins.setdefault(k, {})
        for s in sysids:
            per.setdefault(s, []).append(m.pack(encs[s], force_mavlink1=False))
    return [(k * cycle_s, [b"".join(v[s]) for s in sysids]) for k, v in sorted(bins.items())]


class Sender(threading.Thread):
    """Replay ``cycles`` to a UDP port at ``speed`` x real time."""

    def __init__(self, cycles, port: int, speed: float) -> None:
        super().__init__(daemon=True)
        self.cycles, self.port, self.speed = cycles, port, speed
        self.started_unix_s = None

    def run(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        t0 = time.monotonic()
        self.started_unix_s = time.time()
        for t, dgrams in self.cycles:
            d = t0 + t / self.speed - time.monotonic()
            if d > 0:
                time.sleep(d)
            for g in dgrams:
                sock.sendto(g, ("127.0.0.1", self.port))
        sock.close()


class InThread(threading.Thread):
    """Run a fleet part's ``run()`` coroutine in its own thread and event loop."""

    def __init__(self, job, **kw) -> None:
        super().__init__(daemon=True)
        self.job, self.kw, self.result, self.error = job, kw, None, None

    def run(self) -> None:
        try:
            self.result = asyncio.run(self.job.run(**self.kw))
        except BaseException as exc:  # noqa: BLE001 - re-raised by the test
            self.error = exc


def skydrift_cmd(*args: str) -> list[str]:
    return [sys.executable, "-c", "from skydrift.cli import main; main()", *args]


async def read_all(url: str, prefix: str) -> list[dict]:
    """Every message of the warnings stream under ``prefix`` (an ephemeral consumer, from the start)."""
    import json

    import nats
    from nats.js import api

    nc = await nats.connect(url)
    js = nc.jetstream()
    out = []
    sub = await js.subscribe(f"{prefix}.>", ordered_consumer=True, deliver_policy=api.DeliverPolicy.ALL)
    while True:
        try:
            m = await sub.next_msg(timeout=1.0)
        except Exception:  # noqa: BLE001 - nats.errors.TimeoutError: the end
            break
        out.append(json.loads(m.data))
    await nc.close()
    return out
