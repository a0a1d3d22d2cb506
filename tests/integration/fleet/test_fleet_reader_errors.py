"""The fleet's readers and parts against a broker they cannot use as asked: clear errors (exit 2), no mix-ups."""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import time

import pytest
from typer.testing import CliRunner

from skydrift.cli import app

from .conftest import NATS_SERVER, _need


def _publish(url: str, items: list[tuple[str, dict]]) -> None:
    import nats

    from skydrift.fleet.broker import ensure_streams

    async def go():
        nc = await nats.connect(url)
        js = nc.jetstream()
        await ensure_streams(js)
        for subject, d in items:
            await js.publish(subject, json.dumps(d).encode())
        await nc.close()

    asyncio.run(go())


def _read(url: str, *args: str) -> tuple[int, list[dict], str]:
    r = CliRunner().invoke(app, ["warnings", "--nats", url, *args])
    lines = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
    return r.exit_code, lines, r.output


def test_warnings_and_events_have_their_own_default_readers_and_a_shared_name_is_refused(nats_server):
    """Before: both used one durable consumer, so `warnings` printed events (counted as warnings) or
    nothing at all, and acknowledged them for the other reader."""
    _publish(nats_server.url, [("skydrift.warnings.1", {"kind": "warning", "sysid": 1, "n": k}) for k in range(3)]
             + [("skydrift.events.1", {"kind": "link_lost", "sysid": 1, "n": k}) for k in range(2)])
    code, events, _ = _read(nats_server.url, "--events")
    assert code == 0 and [e["kind"] for e in events] == ["link_lost"] * 2
    code, warnings, _ = _read(nats_server.url)
    assert code == 0 and [w["n"] for w in warnings] == [0, 1, 2] and all(w["kind"] == "warning" for w in warnings)
    # one name for both: the second use is refused, naming what the consumer reads
    assert _read(nats_server.url, "--durable", "ops")[0] == 0
    code, got, out = _read(nats_server.url, "--durable", "ops", "--events")
    assert code == 2 and not got
    said = " ".join(out.split())
    assert "durable consumer 'ops' reads the fleet's warnings" in said and "another --durable name" in said


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_broker_without_jetstream_is_a_clear_error_not_an_internal_one(tmp_path):
    """`nats-server` started without -js: exit 2 saying so (before: exit 3, 'a bug in skydrift')."""
    _need(NATS_SERVER is not None, "nats-server is not installed (apt-get install nats-server)")
    port = _free_port()
    proc = subprocess.Popen([NATS_SERVER, "-a", "127.0.0.1", "-p", str(port)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 20
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                assert time.monotonic() < deadline, "nats-server did not start"
                time.sleep(0.05)
        url = f"nats://127.0.0.1:{port}"
        code, _, out = _read(url)
        said = " ".join(out.split())
        assert code == 2 and "has no JetStream" in said and "nats-server -js" in said, out
        from skydrift.calibration import calibrate
        from skydrift.synthetic import model_flight

        profiles = tmp_path / "profiles"
        profiles.mkdir()
        calibrate([model_flight(300, seed=s, noise_scale=0.003) for s in range(2)], window_samples=10).save(profiles / "default.json")
        for cmd in (["worker", "--nats", url, "--profiles", str(profiles)], ["ingest", f"udpin:127.0.0.1:{_free_port()}", "--nats", url]):
            r = CliRunner().invoke(app, cmd)
            assert r.exit_code == 2 and "has no JetStream" in " ".join(r.output.split()), (cmd, r.output)
    finally:
        proc.kill()
        proc.wait()


def test_an_unreachable_broker_says_why(tmp_path):
    pytest.importorskip("nats")
    code, _, out = _read(f"nats://127.0.0.1:{_free_port()}")
    said = " ".join(out.split())
    assert code == 2 and "cannot connect to NATS" in said
    assert ": (is" not in said  # a reason, never an empty one


def test_a_worker_started_before_any_ingest_waits_as_long_as_told(nats_server, tmp_path):
    from skydrift.calibration import calibrate
    from skydrift.synthetic import model_flight

    profiles = tmp_path / "profiles"
    profiles.mkdir()
    calibrate([model_flight(300, seed=s, noise_scale=0.003) for s in range(2)], window_samples=10).save(profiles / "default.json")
    r = CliRunner().invoke(app, ["worker", "--nats", nats_server.url, "--profiles", str(profiles), "--wait-config", "1"])
    said = " ".join(r.output.split())
    assert r.exit_code == 2 and "no ingest declared the shards within 1 s" in said, r.output
    r = CliRunner().invoke(app, ["worker", "--nats", nats_server.url, "--profiles", str(profiles), "--wait-config", "0"])
    assert r.exit_code == 2 and "--wait-config must be > 0 s" in r.output
