"""Warning sinks: where a live monitor's early warnings go.

The paper's warning "can be consumed by a mission supervisor, a safety module,
or a ground control station"; a sink is one such consumer.  Every sink has the
same small interface, called from the monitor loop, and none may block it:

* ``on_warning(warning)`` — one ``MonitorWarning`` (``warning.to_dict()`` has at least
  ``sysid``, ``t_s`` — seconds since the first message received, the recorded tlog's
  clock — ``sd`` and ``threshold``);
* ``on_event(kind, sysid, text)`` — link lost / resumed, reboot, missing streams, ...;
* ``on_status(snapshot)`` — an immutable ``StatusSnapshot``, a few times per second;
  a sink that shows status throttles itself;
* ``close()``.

Sinks never receive the ``Monitor`` itself and never call back into it.

Sinks here: ``ConsoleSink`` (a rich Live status table: SD, threshold, state per
vehicle), ``JsonlSink`` (one JSON object per warning, to a file or stdout),
``StatustextSink`` (MAVLink STATUSTEXT alerts to the vehicle link and any
``--alert-to`` output, severity escalating with the evidence, pilot text) and ``CommandSink`` (a shell command run in a worker
thread with the warning JSON on stdin and in the environment).
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Any, Protocol

from rich.console import Console
from rich.live import Live
from rich.table import Table

from ..jsonsafe import json_ready
from ..alerts import AlertEscalator, AlertEvent, Severity, SeverityPolicy
from ..telemetry.link import MavlinkLink
from .snapshot import MonitorWarning, StatusSnapshot

log = logging.getLogger(__name__)


class Sink(Protocol):
    """What the monitor calls on each sink (see the module docstring)."""

    def on_warning(self, warning: MonitorWarning) -> None: ...

    def on_event(self, kind: str, sysid: int | None, text: str) -> None: ...

    def on_status(self, snapshot: StatusSnapshot) -> None: ...

    def close(self) -> None: ...


class BaseSink:
    """A sink that ignores everything; subclasses override what they use."""

    def on_warning(self, warning: MonitorWarning) -> None:
        """Handle one warning."""

    def on_event(self, kind: str, sysid: int | None, text: str) -> None:
        """Handle one link/vehicle event (``kind`` e.g. ``"link_lost"``)."""

    def on_status(self, snapshot: StatusSnapshot) -> None:
        """Update a status display (called a few times per second; throttle inside)."""

    def close(self) -> None:
        """Release resources."""


def warning_json(warning: MonitorWarning) -> str:
    """One warning as a single line of strict JSON."""
    return json.dumps(json_ready(warning.to_dict()), default=str, separators=(",", ":"))


class JsonlSink(BaseSink):
    """JSON lines: one object per warning, flushed at once.

    Parameters
    ----------
    target : str, Path or text stream
        A file path (``"-"`` = stdout) or an open text stream.
    """

    def __init__(self, target: str | Path | IO[str]) -> None:
        if isinstance(target, (str, Path)):
            if str(target) == "-":
                self._f: IO[str] = sys.stdout
                self._own = False
            else:
                Path(target).parent.mkdir(parents=True, exist_ok=True)
                self._f = open(target, "w", encoding="utf-8")
                self._own = True
        else:
            self._f = target
            self._own = False
        self.n_written = 0

    def write_dict(self, d: dict) -> None:
        """Write one JSON-ready dict as a line of strict JSON (e.g. an alert)."""
        self._f.write(json.dumps(json_ready(d), default=str, separators=(",", ":")) + "\n")
        self._f.flush()
        self.n_written += 1

    def on_warning(self, warning: MonitorWarning) -> None:
        self._f.write(warning_json(warning) + "\n")
        self._f.flush()
        self.n_written += 1

    def close(self) -> None:
        if self._own and not self._f.closed:
            self._f.close()
        else:
            try:
                self._f.flush()
            except ValueError:  # already closed by its owner
                pass


def decision_numbers(row: dict) -> tuple[float, float, float]:
    """(value, level, alarm ratio) of a status row (``Monitor.vehicle_status``): the test nearest to
    firing (CUSUM S and h, or the excess and its limit, under the default rule; SD and T under the
    paper rule); rows without them (older producers) give SD, T and SD / T."""
    sd, thr = float(row.get("sd", math.nan)), float(row.get("threshold", math.nan))
    stat = row.get("statistic")
    lim = row.get("limit")
    ratio = row.get("alarm_ratio")
    if stat is None or lim is None or ratio is None:
        return sd, thr, (sd / thr if math.isfinite(sd) and math.isfinite(thr) and thr > 0 else math.nan)
    return float(stat), float(lim), float(ratio)


class StatustextSink(BaseSink):
    """MAVLink STATUSTEXT alerts whose severity escalates with the evidence (``alerts.py``).

    One ``AlertEscalator`` per vehicle is fed from every status snapshot (SD, T, the
    detector's warning state) and every warning; each time the evidence escalates
    (drift rising -> warning -> drift still growing) one STATUSTEXT with a pilot's text
    (``alerts.pilot_text``, <= 50 ASCII characters) goes to every output: the vehicle
    link and any explicit alert outputs (``--alert-to``, e.g. the ground station's own
    UDP port).  The numbers behind each alert (SD, T, the alarm ratio, severity, group) go to
    ``on_alert`` callbacks as a JSON-ready dict, never into the text.

    Everything is sent under each link's own system/component id (255/191 by default)
    unless ``as_vehicle`` is set: then the vehicle's system id is used, with the link's
    component id 191 (MAV_COMP_ID_ONBOARD_COMPUTER), because QGroundControl lists a
    STATUSTEXT only under the id of a vehicle it knows.

    Within ``min_interval_s`` of the last text sent for a vehicle, an alert that is not
    louder than that text is held back and counted (``n_suppressed``; the count is in the
    next alert's JSON); a louder one always goes out at once.  The last alert held back goes
    out with the first status snapshot after the interval (its JSON says how long it was held,
    ``held_s``), unless a later alert went out first or the episode it belongs to is over.

    Parameters
    ----------
    link : MavlinkLink or None
        The vehicle link (a read-only link sends nothing); None: alert outputs only.
    min_interval_s : float
        Minimum time between two texts of the same or lower severity for one vehicle (s).
    clock : callable
        Time source (s); injectable for tests.
    policy : alerts.SeverityPolicy, optional
        Severities and alarm-ratio limits of the stages (default ``SeverityPolicy()``).
    outputs : list of (label, link), optional
        Extra alert outputs (``send_statustext`` like ``MavlinkLink``).
    as_vehicle : bool
        Send under the vehicle's system id (see above).
    on_alert : list of callables, optional
        Each gets the alert's dict (``AlertEvent.to_dict`` + ``t_unix_s``, ``sent_to``,
        ``suppressed_before``).
    name_vehicles : bool
        Name the vehicle in the pilot's text (``#2 ...``): the monitor follows several vehicles
        and the alerts go out under its own id (not with ``as_vehicle``).
    """

    def __init__(self, link: "MavlinkLink | None", min_interval_s: float = 5.0, clock=time.monotonic,
                 *, policy: SeverityPolicy | None = None,
                 outputs: list[tuple[str, Any]] | None = None, as_vehicle: bool = False,
                 on_alert: list | None = None, name_vehicles: bool = False) -> None:
        self._outputs: list[tuple[str, Any]] = []
        self.name_vehicles = bool(name_vehicles) and not as_vehicle
        if link is not None:
            self._outputs.append(("vehicle link", link))
        self._outputs.extend(outputs or [])
        self.min_interval_s = float(min_interval_s)
        self._clock = clock
        self.policy = policy or SeverityPolicy()
        self.as_vehicle = bool(as_vehicle)
        self._on_alert = list(on_alert or [])
        self._escalators: dict[int, AlertEscalator] = {}
        self._last_sent: dict[int, tuple[float, Severity]] = {}
        self._suppressed: dict[int, int] = {}
        #: per vehicle the last alert held back: (alert, its sample's t_s, when it was held)
        self._held: dict[int, tuple[AlertEvent, float, float]] = {}
        self.alerts: list[dict] = []
        self.n_sent = 0
        self.n_suppressed = 0

    def _escalator(self, sysid: int) -> AlertEscalator:
        esc = self._escalators.get(sysid)
        if esc is None:
            esc = self._escalators[sysid] = AlertEscalator(self.policy, sysid=sysid, name_vehicle=self.name_vehicles)
        return esc

    def on_warning(self, warning: MonitorWarning) -> None:
        ev = warning.event
        group = getattr(ev, "group", "") or getattr(ev, "dominant", "")
        ratio = getattr(ev, "alarm_ratio", None)
        alert = self._escalator(warning.sysid).update(warning.t_arrival_unix_s, float(ev.sd), float(ev.threshold), True, group,
                                                      ratio=None if ratio is None else float(ratio),
                                                      t_boot_s=float(getattr(ev, "t_boot_s", math.nan)))
        if alert is not None:
            self._deliver(alert, float(getattr(ev, "t_s", math.nan)))

    def on_status(self, snapshot: StatusSnapshot) -> None:
        for row in snapshot.vehicles:
            if row.get("not_scored_reason"):
                continue
            in_warning = row.get("state") == "WARNING"
            last = row.get("last_warning") or {}
            # the group carrying the evidence now; in a warning, the escalator keeps the warning's own
            group = row.get("group") or (last.get("group") or last.get("dominant") or "" if in_warning else "")
            alert = self._escalator(int(row["sysid"])).update(snapshot.t_unix_s, float(row["sd"]), float(row["threshold"]),
                                                              in_warning, group, ratio=decision_numbers(row)[2],
                                                              t_boot_s=float(row.get("t_boot_s", math.nan)))
            if alert is not None:
                self._deliver(alert, float(row.get("t_s", math.nan)))
        self._send_held()

    def _send_held(self) -> None:
        """Send the alerts held back whose interval is over and whose episode still runs (its
        escalator at the alert's stage or beyond); drop those whose episode ended."""
        if not self._held:
            return
        now = self._clock()
        for sysid, (alert, t_s, held_at) in list(self._held.items()):
            esc = self._escalators.get(sysid)
            if esc is None or esc.stage < alert.stage:
                del self._held[sysid]  # the episode is over: a late "drift rising" would mislead
            elif now - self._last_sent[sysid][0] >= self.min_interval_s:
                del self._held[sysid]
                self._deliver(alert, t_s, held_s=now - held_at)

    def _deliver(self, alert: AlertEvent, t_s: float = math.nan, held_s: float = 0.0) -> None:
        """Send ``alert`` (``t_s``: its sample's arrival clock, s since the monitor's first message;
        ``held_s``: how long it was held back), or hold it back (see the class docstring)."""
        now = self._clock()
        sysid = int(alert.sysid) if alert.sysid is not None else 0
        last = self._last_sent.get(sysid)
        if last is not None and now - last[0] < self.min_interval_s and not alert.severity < last[1]:
            self._suppressed[sysid] = self._suppressed.get(sysid, 0) + 1
            self.n_suppressed += 1
            self._held[sysid] = (alert, t_s, now)
            return
        self._held.pop(sysid, None)  # a later alert of this vehicle goes out: the held one is stale
        sent_to = []
        for label, out in self._outputs:
            if out.send_statustext(alert.text, int(alert.severity), as_system=sysid if self.as_vehicle else None):
                sent_to.append(label)
        if sent_to:
            self.n_sent += 1
        self._last_sent[sysid] = (now, alert.severity)
        d = alert.to_dict()
        d["t_unix_s"] = d.pop("t_s")
        d["t_s"] = t_s if math.isfinite(t_s) else None  # the two clocks every output carries (README)
        d["kind"] = "alert"
        d["sent_to"] = sent_to
        d["suppressed_before"] = self._suppressed.pop(sysid, 0)
        d["held_s"] = float(held_s)
        self.alerts.append(d)
        for fn in self._on_alert:
            try:
                fn(d)
            except Exception as exc:  # noqa: BLE001 - a failing consumer must not stop the alerts
                log.warning("alert consumer failed: %s", exc)


def _kill_group(proc: subprocess.Popen, reap: bool = True) -> None:
    """End a command's whole process group (SIGKILL) and, with ``reap``, wait for it (without: the
    thread that runs it is waiting on it already)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass  # already gone
    if not reap:
        return
    try:
        proc.communicate(timeout=5.0)
    except subprocess.TimeoutExpired:  # a grandchild that left the group still holds the pipe
        proc.kill()


class CommandSink(BaseSink):
    """Run a shell command for each warning, in a worker thread (never blocks the monitor).

    The command gets the warning JSON on stdin and in ``SKYDRIFT_WARNING_JSON``,
    plus ``SKYDRIFT_SYSID``, ``SKYDRIFT_T_S``, ``SKYDRIFT_SD`` and ``SKYDRIFT_THRESHOLD``.
    When ``max_queue`` warnings are already waiting, further ones are dropped and
    counted (``n_dropped``); a command running longer than ``timeout_s`` is killed.

    Parameters
    ----------
    command : str
        Shell command line.
    timeout_s : float
        Longest a command may run (s).
    max_queue : int
        Warnings that may wait for the worker.
    """

    def __init__(self, command: str, timeout_s: float = 30.0, max_queue: int = 100) -> None:
        self.command = command
        self.timeout_s = float(timeout_s)
        self._q: queue.Queue = queue.Queue(maxsize=int(max_queue))
        self.n_run = 0
        self.n_failed = 0
        self.n_dropped = 0
        self._logged_failure = False
        self._running: subprocess.Popen | None = None  # the command running now
        self._thread = threading.Thread(target=self._work, name="skydrift-command-sink", daemon=True)
        self._thread.start()

    def on_warning(self, warning: MonitorWarning) -> None:
        payload = warning_json(warning)
        try:
            self._q.put_nowait((warning, payload))
        except queue.Full:
            self.n_dropped += 1
            log.warning("command hook is behind; warning at t=%.3f s not passed to it", warning.event.t_s)

    def _work(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                self._q.task_done()
                return
            warning, payload = item
            env = dict(os.environ)
            env.update(
                SKYDRIFT_WARNING_JSON=payload,
                SKYDRIFT_SYSID=str(warning.sysid),
                SKYDRIFT_T_S=repr(float(warning.event.t_s)),
                SKYDRIFT_SD=repr(float(warning.event.sd)),
                SKYDRIFT_THRESHOLD=repr(float(warning.event.threshold)),
            )
            try:
                # its own process group, so that a timeout ends what the shell started too
                # (subprocess.run's timeout kills the shell only: its commands ran on, orphaned)
                proc = subprocess.Popen(self.command, shell=True, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                        stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)
                self._running = proc
                try:
                    _, err = proc.communicate(payload + "\n", timeout=self.timeout_s)
                except subprocess.TimeoutExpired:
                    _kill_group(proc)
                    self.n_run += 1
                    self._failed(f"killed after {self.timeout_s:g} s")
                else:
                    self.n_run += 1
                    if proc.returncode != 0:
                        self._failed(f"exit status {proc.returncode}: {err.strip()[:200]}")
            except OSError as exc:
                self._failed(str(exc))
            finally:
                self._running = None
                self._q.task_done()

    def _failed(self, why: str) -> None:
        self.n_failed += 1
        if not self._logged_failure:
            log.warning("warning command %r failed (%s); further failures are only counted", self.command, why)
            self._logged_failure = True

    def close(self, wait_s: float = 10.0) -> None:
        """Let queued commands finish (up to ``wait_s`` s), then stop the worker; a command still
        running then is ended with its process group (in a session of its own, a terminal's Ctrl-C
        does not reach it: it would run on after the monitor)."""
        deadline = time.monotonic() + wait_s
        while self._q.unfinished_tasks and time.monotonic() < deadline:
            time.sleep(0.02)
        running = self._running
        if running is not None and running.poll() is None:
            log.warning("warning command still running at exit: ended")
            _kill_group(running, reap=False)  # its worker thread reaps it
        try:
            self._q.put_nowait(None)
        except queue.Full:
            pass
        self._thread.join(timeout=max(0.0, deadline - time.monotonic()) + 0.1)


class CallbackSink(BaseSink):
    """Call ``fn(warning)`` for each warning (in the monitor loop: keep it fast)."""

    def __init__(self, fn) -> None:
        self._fn = fn

    def on_warning(self, warning: MonitorWarning) -> None:
        self._fn(warning)


class ConsoleSink(BaseSink):
    """A live console status with rich: per vehicle SD, threshold, state, counts.

    Warnings and link events are printed above the live table.

    Parameters
    ----------
    console : rich.console.Console, optional
        Where to draw (default: stderr, so stdout stays free for ``--jsonl -``).
    refresh_hz : float
        Table redraws per second (Hz).
    live : bool
        Draw the live table (False: print warnings and events only).
    """

    def __init__(self, console=None, refresh_hz: float = 4.0, live: bool = True) -> None:
        self.console = console if console is not None else Console(stderr=True)
        self._period_s = 1.0 / float(refresh_hz)
        self._last = 0.0
        self._live = None
        self._use_live = bool(live)

    def _ensure_live(self) -> None:
        if self._live is None and self._use_live:
            self._live = Live(console=self.console, auto_refresh=False, transient=False)
            self._live.start()

    def on_warning(self, warning: MonitorWarning) -> None:
        ev = warning.event
        group = getattr(ev, "group", "") or getattr(ev, "dominant", "")
        decided = ev.decision_text() if hasattr(ev, "decision_text") else f"SD {ev.sd:.4g} > T {ev.threshold:.4g}"
        self.console.print(
            f"[bold red]WARNING[/] sysid {warning.sysid}  t={ev.t_s:.2f} s  {decided}" + (f"  group={group}" if group else "")
        )

    def on_event(self, kind: str, sysid: int | None, text: str) -> None:
        who = f"sysid {sysid}: " if sysid is not None else ""
        loud = ("link_lost", "missing_streams", "reboot", "profile_mismatch", "not_scored", "conflict", "error", "waiting")
        style = "bold red" if kind == "not_scored" else ("yellow" if kind in loud else "cyan")
        self.console.print(f"[{style}]{kind}[/] {who}{text}")

    def on_status(self, snapshot: StatusSnapshot, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last < self._period_s:
            return
        self._last = now
        if not self._use_live:
            return
        self._ensure_live()
        self._live.update(self.table(snapshot), refresh=True)

    @staticmethod
    def table(snapshot: StatusSnapshot, max_rows: int = 40):
        """The status table (a rich ``Table``)."""
        rows = list(snapshot.vehicles)
        p99 = snapshot.latency_p99_ms
        title = (
            f"skydrift monitor  {len(rows)} vehicle(s)  {sum(r['samples'] for r in rows)} samples  "
            f"{sum(r['warnings'] for r in rows)} warnings"
            + (f"  latency p99 {p99:.1f} ms" if math.isfinite(p99) else "")
        )
        t = Table(title=title, expand=False)
        numeric = ("value", "level", "alarm ratio", "samples", "warnings")
        for col in ("sysid", "state", "test", "value", "level", "alarm ratio", "samples", "warnings", "link", "notes"):
            t.add_column(col, justify="right" if col in numeric else "left")
        for r in rows[:max_rows]:
            sd, thr, ratio = decision_numbers(r)
            test = {"cusum": "CUSUM", "limit": "excess", "threshold": "SD"}.get(str(r.get("test", "")), "SD")
            state = r["state"]
            style = {"WARNING": "bold red", "NOT SCORED": "bold red", "ok": "green", "warming up": "dim"}.get(state, "yellow")
            t.add_row(
                str(r["sysid"]),
                f"[{style}]{state}[/]",
                test,
                f"{sd:.4g}" if math.isfinite(sd) else "-",
                f"{thr:.4g}" if math.isfinite(thr) else "-",
                f"{ratio:.2f}" if math.isfinite(ratio) else "-",
                str(r["samples"]),
                str(r["warnings"]),
                r["link"],
                r["notes"] if not r.get("not_scored_reason") else f"{r['not_scored_reason']}; {r['notes']}".rstrip("; "),
            )
        if len(rows) > max_rows:
            t.add_row("...", f"{len(rows) - max_rows} more", "", "", "", "", "", "", "", "")
        return t

    def close(self) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None
