"""The live fleet page: a sink that serves every vehicle's state, SD/T and last warning to a browser.

``FleetWebSink("127.0.0.1", 8080)`` is a monitor sink (``on_status``, ``on_warning``,
``on_event``, ``close``).  It keeps the latest fleet state (``FleetState``) and serves,
from a background thread:

* ``/``            the page (``static/fleet.html`` + ``static/fleet.js``, no external resource),
* ``/state.json``  the current state as JSON,
* ``/events``      the same state as Server-Sent Events, pushed on every change (at most
  every ``min_interval_s``) with a keep-alive comment when nothing changes.

The standard library's ``ThreadingHTTPServer`` is enough: one small page, a few viewers
on a ground-station laptop, one-way updates (which is what SSE is for; no WebSocket
dependency needed).  The sink never calls back into the monitor: it only stores what it
is given, so a slow or vanished browser cannot stall the monitor.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

from ..alerts import Stage, pilot_text
from ..jsonsafe import json_ready

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).with_name("static")
"""The page's files (package data)."""
KEEPALIVE_S = 10.0
"""An SSE comment this often keeps proxies and the browser from closing an idle stream."""
VEHICLE_KEYS = ("sysid", "state", "sd", "threshold", "rule", "test", "statistic", "limit", "alarm_ratio", "samples", "warnings", "link",
                "notes", "last_warning", "not_scored_reason")
"""What the page shows per vehicle (the monitor snapshot's keys)."""


def parse_web_address(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``"HOST:PORT"`` or ``"PORT"`` as (host, port); raises ValueError with the expected form."""
    host, sep, port = str(text).strip().rpartition(":")
    if not sep:
        host, port = default_host, text
    try:
        n = int(port)
    except ValueError:
        n = -1
    if not 0 <= n <= 65535:
        raise ValueError(f"web address {text!r}: expected HOST:PORT or PORT with a port 0..65535, e.g. 127.0.0.1:8080")
    return (host.strip("[]") or default_host), n


def _get(obj: Any, key: str, default: Any = None) -> Any:
    return obj.get(key, default) if isinstance(obj, dict) else getattr(obj, key, default)


def _with_text(w: dict[str, Any] | None) -> dict[str, Any] | None:
    """A warning record with the pilot's text added (from its group)."""
    if not w:
        return None
    w = dict(w)
    w.setdefault("text", pilot_text(w.get("group") or w.get("dominant"), Stage.WARNING))
    return w


class FleetState:
    """The latest state of the fleet, thread-safe; ``version`` grows with every change.

    Parameters
    ----------
    max_events : how many recent events (warnings, link events) are kept for the page.
    """

    def __init__(self, max_events: int = 50) -> None:
        self._lock = threading.Condition()
        self._vehicles: dict[int, dict[str, Any]] = {}
        self._last_warning: dict[int, dict[str, Any]] = {}
        self._events: deque[dict[str, Any]] = deque(maxlen=max_events)
        self._t_unix_s: float | None = None
        self._latency_p99_ms: float | None = None
        self.version = 0
        self.closed = False

    def _changed(self) -> None:
        self.version += 1
        self._lock.notify_all()

    def apply_status(self, snapshot: Any) -> None:
        """Take a monitor snapshot (``t_unix_s``, ``latency_p99_ms``, ``vehicles``: dicts by ``VEHICLE_KEYS``)."""
        vehicles = {}
        for v in _get(snapshot, "vehicles", ()) or ():
            rec = {k: json_ready(_get(v, k)) for k in VEHICLE_KEYS}
            try:
                sysid = int(rec["sysid"])
            except (TypeError, ValueError):
                log.warning("fleet page: vehicle without a system id in the snapshot, skipped: %r", v)
                continue
            rec["sysid"] = sysid
            vehicles[sysid] = rec
        with self._lock:
            self._vehicles = vehicles
            self._t_unix_s = json_ready(_get(snapshot, "t_unix_s"))
            self._latency_p99_ms = json_ready(_get(snapshot, "latency_p99_ms"))
            self._changed()

    def apply_warning(self, warning: Any) -> None:
        """Record a warning (an object with ``to_dict()`` or a dict with ``sysid``, ``t_s``, ``sd``, ``threshold``, ``group``)."""
        w = _with_text(json_ready(warning))
        sysid = w.get("sysid") if w else None
        with self._lock:
            if isinstance(sysid, int):
                self._last_warning[sysid] = w
            self._events.appendleft({"t_unix_s": time.time(), "kind": "warning", "sysid": sysid, "text": w.get("text", "") if w else ""})
            self._changed()

    def apply_event(self, kind: str, sysid: int | None, text: str) -> None:
        """Record a link/vehicle event."""
        with self._lock:
            self._events.appendleft({"t_unix_s": time.time(), "kind": str(kind), "sysid": sysid, "text": str(text)})
            self._changed()

    def close(self) -> None:
        """Wake every waiting stream so that it ends."""
        with self._lock:
            self.closed = True
            self._changed()

    def to_dict(self) -> dict[str, Any]:
        """The page's data: vehicles sorted by system id, each with its last warning and its alarm ratio."""
        with self._lock:
            vehicles = []
            for sysid in sorted(set(self._vehicles) | set(self._last_warning)):
                v = dict(self._vehicles.get(sysid) or {"sysid": sysid, "state": "unknown"})
                v["last_warning"] = _with_text(v.get("last_warning")) if isinstance(v.get("last_warning"), dict) else self._last_warning.get(sysid)
                ar = v.get("alarm_ratio")
                if isinstance(ar, (int, float)):  # what the rule decides on (``Monitor.vehicle_status``)
                    v["ratio"] = ar
                else:
                    sd, thr = v.get("sd"), v.get("threshold")
                    v["ratio"] = sd / thr if isinstance(sd, (int, float)) and isinstance(thr, (int, float)) and thr > 0 else None
                vehicles.append(v)
            return {"version": self.version, "t_unix_s": self._t_unix_s, "latency_p99_ms": self._latency_p99_ms,
                    "vehicles": vehicles, "events": list(self._events)}

    def wait(self, seen_version: int, timeout_s: float) -> int:
        """Block until ``version`` differs from ``seen_version`` (or timeout / close); return ``version``."""
        with self._lock:
            self._lock.wait_for(lambda: self.version != seen_version or self.closed, timeout=timeout_s)
            return self.version


def _handler(state: FleetState, min_interval_s: float) -> type[BaseHTTPRequestHandler]:
    files = {"/": ("fleet.html", "text/html; charset=utf-8"), "/index.html": ("fleet.html", "text/html; charset=utf-8"),
             "/fleet.js": ("fleet.js", "text/javascript; charset=utf-8")}

    class Handler(BaseHTTPRequestHandler):
        server_version = "skydrift-fleet"

        def log_message(self, fmt: str, *args: Any) -> None:  # keep the monitor's console clean
            log.debug("fleet page: " + fmt, *args)

        def _send(self, body: bytes, ctype: str, status: HTTPStatus = HTTPStatus.OK) -> None:
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def do_GET(self) -> None:  # noqa: N802 (http.server's name)
            path = self.path.split("?", 1)[0]
            if path in files:
                name, ctype = files[path]
                self._send((STATIC_DIR / name).read_bytes(), ctype)
            elif path == "/state.json":
                self._send(json.dumps(state.to_dict(), allow_nan=False, default=str).encode(), "application/json")
            elif path == "/events":
                self._stream()
            else:
                self._send(b"not found\n", "text/plain", HTTPStatus.NOT_FOUND)

        def _stream(self) -> None:
            self.send_response(HTTPStatus.OK)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.close_connection = True  # the stream's end is the connection's end
            seen = -1
            try:
                while not state.closed:
                    if state.version != seen:
                        seen = state.version
                        data = json.dumps(state.to_dict(), allow_nan=False, default=str)
                        self.wfile.write(f"retry: 1000\ndata: {data}\n\n".encode())
                        self.wfile.flush()
                        time.sleep(min_interval_s)  # throttle: a fast monitor must not flood the browser
                    elif state.wait(seen, KEEPALIVE_S) == seen and not state.closed:
                        self.wfile.write(b": keep-alive\n\n")
                        self.wfile.flush()
            except (BrokenPipeError, ConnectionResetError, TimeoutError):
                pass  # the browser went away

    return Handler


class FleetWebSink:
    """Monitor sink serving the live fleet page (see the module docstring).

    Parameters
    ----------
    host, port : where to listen (port 0 = any free port; read ``port`` / ``url``).  Keep
        the default loopback host unless the page must be seen from another machine:
        it has no authentication.
    min_interval_s : shortest interval between two pushes to one browser (s).
    max_events : how many recent events the page lists.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 8080, *, min_interval_s: float = 0.2, max_events: int = 50) -> None:
        self.state = FleetState(max_events=max_events)
        self._server = ThreadingHTTPServer((host, port), _handler(self.state, min_interval_s))
        self._server.daemon_threads = True
        self.host, self.port = self._server.server_address[:2]
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.2},
                                        name=f"fleet-web-{self.port}", daemon=True)
        self._thread.start()
        log.info("fleet page on %s", self.url)

    @property
    def url(self) -> str:
        """The page's address."""
        return f"http://{self.host}:{self.port}/"

    def on_status(self, snapshot: Any) -> None:
        """Take the monitor's periodic snapshot."""
        self.state.apply_status(snapshot)

    def on_warning(self, warning: Any) -> None:
        """Take a warning (shown as the vehicle's last warning and in the event list)."""
        self.state.apply_warning(warning)

    def on_event(self, kind: str, sysid: int | None, text: str) -> None:
        """Take a link/vehicle event (event list)."""
        self.state.apply_event(kind, sysid, text)

    def refresh(self, monitor: Any) -> None:
        """The pre-snapshot sink interface: nothing to do, the page updates from ``on_status``."""

    def close(self) -> None:
        """End the streams and stop the server (idempotent)."""
        if self.state.closed:
            return
        self.state.close()
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(timeout=5.0)
