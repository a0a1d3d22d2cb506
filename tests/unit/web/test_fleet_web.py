import json
import threading
import time
import urllib.request
from types import SimpleNamespace

import numpy as np
import pytest

from skydrift.jsonsafe import json_ready as jsonable
from skydrift.live.web import FleetState, FleetWebSink, parse_web_address


def test_parse_web_address():
    assert parse_web_address("127.0.0.1:8080") == ("127.0.0.1", 8080)
    assert parse_web_address("9000") == ("127.0.0.1", 9000)
    assert parse_web_address("[::1]:81") == ("::1", 81)
    for bad in ("host:", "host:http", "1.2.3.4:70000"):
        with pytest.raises(ValueError, match="HOST:PORT"):
            parse_web_address(bad)


def test_jsonable_makes_strict_json():
    w = SimpleNamespace(to_dict=lambda: {"sd": float("nan"), "t": np.float64(2.5), "n": np.int64(3), "v": (1, float("inf"))})
    out = jsonable({"w": w, "a": np.array([1.0, np.nan])})
    assert out == {"w": {"sd": None, "t": 2.5, "n": 3, "v": [1, None]}, "a": [1.0, None]}
    json.dumps(out, allow_nan=False)


def _snap(*vehicles, t=1000.0):
    return SimpleNamespace(t_unix_s=t, latency_p99_ms=4.2, vehicles=tuple(vehicles))


def test_state_merges_snapshots_warnings_and_events():
    st = FleetState(max_events=3)
    v0 = st.version
    st.apply_status(_snap({"sysid": 2, "state": "nominal", "sd": 0.5, "threshold": 1.0, "samples": 10, "warnings": 0,
                           "link": "udp", "notes": [], "last_warning": None, "not_scored_reason": None},
                          {"sysid": "x"}))  # a vehicle without a usable id is skipped, not a crash
    st.apply_warning(SimpleNamespace(to_dict=lambda: {"sysid": 2, "t_s": 12.0, "sd": 1.2, "threshold": 1.0, "group": "attitude"}))
    for k in range(4):
        st.apply_event("link_lost", 2, f"e{k}")
    d = st.to_dict()
    assert d["version"] == v0 + 6
    [v] = d["vehicles"]
    assert v["sysid"] == 2 and v["ratio"] == pytest.approx(0.5)
    assert v["last_warning"]["text"] == "skydrift: IMU/attitude inconsistency - land soon"
    assert [e["text"] for e in d["events"]] == ["e3", "e2", "e1"]  # newest first, capped
    # a snapshot's own last warning wins; NaN SD has no ratio
    st.apply_status(_snap({"sysid": 2, "sd": float("nan"), "threshold": 1.0,
                           "last_warning": {"sysid": 2, "t_s": 30.0, "group": "timing"}}))
    v = st.to_dict()["vehicles"][0]
    assert v["ratio"] is None and v["sd"] is None and v["last_warning"]["text"].startswith("skydrift: control timing")
    json.dumps(st.to_dict(), allow_nan=False)


def test_wait_returns_on_change_and_on_timeout():
    st = FleetState()
    v = st.version
    t0 = time.monotonic()
    assert st.wait(v, 0.2) == v and time.monotonic() - t0 >= 0.19
    threading.Timer(0.05, st.apply_event, ("x", None, "y")).start()
    assert st.wait(v, 5.0) == v + 1


@pytest.fixture
def sink():
    s = FleetWebSink("127.0.0.1", 0, min_interval_s=0.05)
    yield s
    s.close()


def test_http_page_state_and_event_stream(sink):
    page = urllib.request.urlopen(sink.url, timeout=5).read().decode()
    assert "<table id=\"fleet\">" in page and "fleet.js" in page and "http" not in page.split("<body>")[1]
    js = urllib.request.urlopen(sink.url + "fleet.js", timeout=5).read().decode()
    assert "EventSource" in js and "innerHTML =" not in js
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(sink.url + "nope", timeout=5)
    assert e.value.code == 404
    sink.on_status(_snap({"sysid": 1, "state": "nominal", "sd": 0.4, "threshold": 0.9, "samples": 5}))
    state = json.loads(urllib.request.urlopen(sink.url + "state.json", timeout=5).read())
    assert state["vehicles"][0]["sysid"] == 1 and state["latency_p99_ms"] == 4.2

    stream = urllib.request.urlopen(sink.url + "events", timeout=5)
    assert stream.headers["Content-Type"] == "text/event-stream"

    def next_data():
        while True:
            line = stream.readline().decode()
            assert line, "stream ended"
            if line.startswith("data: "):
                return json.loads(line[6:])

    first = next_data()
    assert first["vehicles"][0]["samples"] == 5
    sink.on_status(_snap({"sysid": 1, "state": "warning", "sd": 1.3, "threshold": 0.9, "samples": 9},
                         {"sysid": 4, "state": "filling", "samples": 1}))
    second = next_data()
    assert [v["sysid"] for v in second["vehicles"]] == [1, 4] and second["vehicles"][0]["state"] == "warning"
    assert second["version"] > first["version"]
    stream.close()


def test_close_ends_open_streams_and_frees_the_port(sink):
    stream = urllib.request.urlopen(sink.url + "events", timeout=5)
    stream.readline()
    t0 = time.monotonic()
    sink.close()
    stream.read()  # returns only when the server ends the stream (else the 5 s socket timeout raises)
    assert time.monotonic() - t0 < 5.0
    sink.close()  # idempotent
    again = FleetWebSink("127.0.0.1", sink.port)  # the port is free again
    assert again.port == sink.port
    again.close()
