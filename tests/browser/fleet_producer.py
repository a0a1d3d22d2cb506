"""A fake monitor for the fleet page: several vehicles' snapshots at a steady rate, one of them drifting into a warning."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace


class FakeFleet:
    """Feeds ``sink.on_status`` every ``period_s`` with ``n`` vehicles (system ids 1..n).

    Vehicle 2's SD climbs by ``ramp`` of T per tick; once SD has been above T for 5 ticks
    it is in warning and ``sink.on_warning`` is called once (group ``attitude``).  Vehicle
    3 starts with its window filling, then scores.
    """

    def __init__(self, sink, n: int = 3, period_s: float = 0.1, ramp: float = 0.05, threshold: float = 0.9) -> None:
        self.sink, self.n, self.period_s, self.ramp, self.threshold = sink, n, period_s, ramp, threshold
        self.tick = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fake-fleet", daemon=True)

    def start(self) -> "FakeFleet":
        self.sink.on_event("link_up", None, "udpin:127.0.0.1:14550 (fake producer)")
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def _vehicle(self, sysid: int, above_ticks: list[int]) -> dict:
        k = self.tick
        thr = self.threshold
        state, sd, reason, warned = "nominal", thr * (0.55 + 0.05 * ((k + sysid) % 5) / 4), None, 0
        if sysid == 2:
            sd = thr * min(0.5 + self.ramp * k, 2.5)
            above_ticks[0] = above_ticks[0] + 1 if sd > thr else 0
            if above_ticks[0] >= 5:
                state, warned = "warning", 1
        if sysid == 3 and k < 15:
            state, sd, reason = "filling", float("nan"), "SD window filling"
        return {"sysid": sysid, "state": state, "sd": sd, "threshold": thr, "samples": 50 * k + sysid, "warnings": warned,
                "link": {"rate_hz": 50.0, "drops": sysid - 1}, "notes": [], "last_warning": None, "not_scored_reason": reason}

    def _run(self) -> None:
        above = [0]
        warned = False
        while not self._stop.is_set():
            vehicles = tuple(self._vehicle(s, above) for s in range(1, self.n + 1))
            self.sink.on_status(SimpleNamespace(t_unix_s=time.time(), latency_p99_ms=3.0 + 0.1 * (self.tick % 7), vehicles=vehicles))
            v2 = vehicles[1] if self.n >= 2 else None
            if v2 is not None and v2["state"] == "warning" and not warned:
                warned = True
                self.sink.on_warning({"sysid": 2, "t_s": self.tick * self.period_s, "sd": v2["sd"], "threshold": v2["threshold"],
                                      "group": "attitude"})
            self.tick += 1
            self._stop.wait(self.period_s)
