"""The live run loop: read the link, feed the monitor, housekeeping, status to the sinks, stop cleanly.

``run(link, monitor)`` reads batches of ``(msg, t_arrival_s, source)`` from the
link (2-tuples ``(msg, t_arrival_s)`` from older links are accepted: source
unknown), feeds ``Monitor.update``, calls ``Monitor.check`` ten times per
second and ``Monitor.publish_status`` a few times per second.  SIGTERM and
SIGHUP (a closed terminal, a service manager's reload) stop it like Ctrl-C:
the loop ends, the monitor flushes what its aligners hold, and the caller
writes the recording and the statistics and exits 0.
"""

from __future__ import annotations

import gc
import signal
import time
from dataclasses import dataclass
from typing import Any, Callable

from ..errors import TelemetryError
from .monitor import Monitor

STOP_SIGNALS = tuple(s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)) if s is not None)
"""Signals that end the loop cleanly (as Ctrl-C does)."""


def few_gc_passes() -> tuple[int, int, int]:
    """Set the garbage collector for a live loop; returns the thresholds to restore (``usual_gc_passes``).

    Latency: passes of the cyclic garbage collector over many live objects stall the loop for
    tens of ms.  The monitor's own objects form no cycles and are freed by reference counting,
    so: never walk the start-up objects again, and collect less often.
    """
    gc.collect()
    gc.freeze()
    old = gc.get_threshold()
    gc.set_threshold(10_000, 20, 100)
    return old


def usual_gc_passes(threshold: tuple[int, int, int]) -> None:
    """Undo ``few_gc_passes``."""
    gc.set_threshold(*threshold)
    gc.unfreeze()


@dataclass(frozen=True)
class RunResult:
    """Why and when the loop ended.

    Attributes
    ----------
    reason : "signal", "interrupted", "duration", "idle" or "stopped".
    signal_name : the signal that stopped it ("SIGTERM", "SIGHUP") or "".
    link_errors : transport errors survived.
    duration_s : wall time in the loop (s).
    """

    reason: str
    signal_name: str
    link_errors: int
    duration_s: float


def run(
    link: Any,
    monitor: Monitor,
    *,
    duration_s: float = 0.0,
    exit_on_idle_s: float = 0.0,
    on_tick: Callable[[], None] | None = None,
    on_link_error: Callable[[Exception], None] | None = None,
    check_period_s: float = 0.1,
    status_period_s: float = 0.25,
    recv_timeout_s: float = 0.05,
    should_stop: Callable[[], bool] | None = None,
) -> RunResult:
    """Run the monitor on a link until a stop condition (see the module docstring).

    Parameters
    ----------
    link : MavlinkLink-like (``recv(timeout_s)`` returning a list of 2- or 3-tuples).
    monitor : the Monitor to feed.
    duration_s : stop after this long (s); 0 = no limit.
    exit_on_idle_s : stop after this long without any message (s); 0 = keep waiting.
    on_tick : called with each housekeeping pass (e.g. request rates of new vehicles).
    on_link_error : called with the first transport error of a run of them.
    check_period_s, status_period_s : housekeeping and status periods (s, wall clock).
    recv_timeout_s : longest wait for a batch (s).
    should_stop : polled each pass; True ends the loop ("stopped").
    """
    caught: dict[str, str] = {}

    def _on_signal(signum, frame):  # noqa: ARG001
        caught["name"] = signal.Signals(signum).name

    previous = {}
    for sig in STOP_SIGNALS:
        try:
            previous[sig] = signal.signal(sig, _on_signal)
        except ValueError:  # not the main thread: the caller handles signals
            break
    old_threshold = few_gc_passes()
    t_start = time.monotonic()
    last_msg = t_start
    last_check = last_status = 0.0
    link_errors = 0
    failing = False
    reason = "stopped"
    update = monitor.update
    skip = getattr(link, "skip_undecoded", None)
    if skip is not None:
        # the fallback streams a vehicle's pipeline no longer takes are checked and counted by
        # the link but not decoded (``Monitor.refused_by_sysid``): about a quarter of a PX4 stream
        skip(monitor.refused_by_sysid)
    try:
        while True:
            if caught:
                reason = "signal"
                break
            if should_stop is not None and should_stop():
                break
            try:
                batch = link.recv(timeout_s=recv_timeout_s)
                failing = False
            except (TelemetryError, OSError) as exc:
                # the transport failed (e.g. a TCP peer went away): report, wait, retry;
                # the monitor reports the link loss and the gap when data comes back
                link_errors += 1
                if on_link_error is not None and not failing:
                    on_link_error(exc)
                failing = True
                time.sleep(0.5)
                batch = []
            now_m = time.monotonic()
            if batch:
                last_msg = now_m
                for item in batch:
                    msg, t, *rest = item
                    update(msg, t, rest[0] if rest else None)
            if now_m - last_check >= check_period_s:
                last_check = now_m
                if on_tick is not None:
                    on_tick()
                monitor.check()
            if now_m - last_status >= status_period_s:
                last_status = now_m
                monitor.publish_status()
            if duration_s > 0 and now_m - t_start >= duration_s:
                reason = "duration"
                break
            if exit_on_idle_s > 0 and now_m - last_msg >= exit_on_idle_s:
                reason = "idle"
                break
    except KeyboardInterrupt:
        reason = "interrupted"
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        usual_gc_passes(old_threshold)
    monitor.flush()
    monitor.publish_status()
    return RunResult(reason=reason, signal_name=caught.get("name", ""), link_errors=link_errors,
                     duration_s=time.monotonic() - t_start)
