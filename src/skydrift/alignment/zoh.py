"""Zero-order-hold alignment of per-topic log arrays onto a state timeline (ULog and DataFlash).

Flight logs (PX4 ULog, ArduPilot DataFlash) store every topic with its own
time stamps (µs, vehicle clock).  The timeline is the state topic: the full
state is only new when position and velocity are.  Every other topic is
sampled at those times by zero-order hold: its latest message at or before the
state time, used only if it is fresh — no older than ``MAX_AGE_INTERVALS``
intervals of the state or of that topic, whichever is longer.  No value is
interpolated, no time stamp smoothed.  Damaged, duplicated and out-of-order
stamps are dropped first (``monotonic_keep``), counted per topic.  Segments
(``segment_ids``): a dropped sample, an interval above ``GAP_FACTOR`` nominal
intervals or a logger dropout starts a new one; segments are never bridged.
"""

from __future__ import annotations

from bisect import bisect_left
from typing import Any

import numpy as np
from numpy.typing import NDArray

DROPPED_STAMPS = "_dropped_non_increasing"
"""Suffix of the per-topic counts of the stamps ``Stream`` dropped (``stats["<TOPIC>" + DROPPED_STAMPS]``)."""
GAP_FACTOR = 3.0
MAX_AGE_INTERVALS = 3.0


def monotonic_keep(t: NDArray) -> NDArray[np.bool_]:
    """Which time stamps to keep so that time strictly increases, losing as few as possible.

    An isolated damaged stamp (one far ahead or behind both neighbours, which
    agree with each other) is dropped on its own; then, when stamps are still out
    of order (duplicates, reordering, several damaged stamps in a row), the longest
    strictly increasing run of stamps is kept (``longest_increasing``).  Dropping
    whatever is not above the running maximum instead would let two damaged stamps
    far ahead hide every later record of the log.
    """
    t = np.asarray(t)
    n = len(t)
    keep = np.ones(n, dtype=bool)
    if n > 2:
        prev, cur, nxt = t[:-2], t[1:-1], t[2:]
        spike = (cur > nxt) & (prev < nxt)
        dip = (cur < prev) & (nxt > prev)
        keep[1:-1] &= ~(spike | dip)
        if t[0] > t[1] and t[1] < t[2]:
            keep[0] = False
    idx = np.flatnonzero(keep)
    tk = t[idx]
    if len(tk) > 1 and not (tk[1:] > tk[:-1]).all():
        if (tk[1:] >= tk[:-1]).all():  # repeated stamps only: the first of each stays (no search needed)
            keep[idx[1:][tk[1:] == tk[:-1]]] = False
        else:
            keep[idx[~longest_increasing(tk)]] = False
    return keep


def longest_increasing(t: NDArray) -> NDArray[np.bool_]:
    """A longest strictly increasing subsequence of ``t`` (patience sorting, O(n log n)), as a mask.

    Written here because neither numpy nor scipy has one; only called on a stream whose stamps
    go back somewhere (damage, reordering; repeated stamps alone are dropped without it), so the
    Python loop runs on such logs only (about 1 s per million stamps).  Of repeated stamps the
    first is kept.
    """
    values = t.tolist()
    n = len(values)
    tails: list = []          # tails[j]: the smallest last stamp of an increasing run of length j + 1
    tail_at: list[int] = []   # its index
    back = [-1] * n           # the previous index of the run ending at i
    for i, x in enumerate(values):
        j = bisect_left(tails, x)
        if j == len(tails):
            tails.append(x)
            tail_at.append(i)
        elif tails[j] == x:  # a repeated stamp: the first of them stays
            continue
        else:
            tails[j] = x
            tail_at[j] = i
        back[i] = tail_at[j - 1] if j > 0 else -1
    mask = np.zeros(n, dtype=bool)
    i = tail_at[-1] if tail_at else -1
    while i >= 0:
        mask[i] = True
        i = back[i]
    return mask


class Stream:
    """One topic: strictly increasing stamps (µs) and its columns, ready for zero-order hold.

    Parameters
    ----------
    t_us : array of int
        Time stamps (µs, vehicle clock), as logged.
    columns : dict of name -> array
        The topic's fields, one value per stamp.
    name : str
        For the counters in ``stats``.
    stats : dict
        ``<name>_dropped_non_increasing`` is added when stamps are dropped.
    """

    def __init__(self, t_us, columns: dict[str, Any], name: str, stats: dict[str, Any]) -> None:
        t = np.asarray(t_us, dtype=np.int64).reshape(-1)
        keep = monotonic_keep(t)
        dropped = int((~keep).sum())
        if dropped:
            stats[f"{name}{DROPPED_STAMPS}"] = dropped
        self.name = name
        self.t_us = t[keep]
        self.data = {k: np.asarray(v)[keep] for k, v in columns.items() if len(v) == len(t)}
        d = np.diff(self.t_us)
        self.dt_us = float(np.median(d)) if d.size else np.inf

    def __len__(self) -> int:
        return len(self.t_us)

    def has(self, *fields: str) -> bool:
        """All of ``fields`` are columns of this topic."""
        return all(f in self.data for f in fields)

    def col(self, f: str) -> NDArray[np.float64]:
        """A column as float."""
        return np.asarray(self.data[f], dtype=float)

    def at(self, t_us: NDArray[np.int64], state_dt_us: float) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Index of the latest message at or before each time, and whether it is fresh."""
        if not len(self.t_us):
            return np.zeros(len(t_us), dtype=np.int64), np.zeros(len(t_us), dtype=bool)
        idx = np.searchsorted(self.t_us, t_us, side="right") - 1
        ok = idx >= 0
        idx = np.clip(idx, 0, None)
        own = self.dt_us if np.isfinite(self.dt_us) else 0.0
        ok &= (t_us - self.t_us[idx]) <= MAX_AGE_INTERVALS * max(state_dt_us, own)
        return idx, ok

    def hold(self, fields: tuple[str, ...], t_us: NDArray[np.int64], state_dt_us: float) -> NDArray[np.float64]:
        """Columns ``fields`` held at ``t_us`` (N, len(fields)); NaN where missing or stale."""
        if not self.has(*fields) or not len(self.t_us):
            return np.full((len(t_us), len(fields)), np.nan)
        i, ok = self.at(t_us, state_dt_us)
        v = np.stack([self.col(f) for f in fields], axis=1)[i]
        return np.where(ok[:, None], v, np.nan)

    def latest(self, t_us: NDArray[np.int64], f: str, missing: float = -1) -> NDArray[np.float64]:
        """Column ``f`` held at ``t_us`` with no freshness limit (states reported on change), ``missing`` before the first."""
        i = np.searchsorted(self.t_us, t_us, side="right") - 1
        return np.where(i >= 0, self.col(f)[np.clip(i, 0, None)], missing)


def segment_ids(t_us: NDArray[np.int64], keep: NDArray[np.bool_], dropouts_us=(),
                stats: dict[str, Any] | None = None) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Segments and intervals of the kept state samples.

    Parameters
    ----------
    t_us : state stamps (µs), all of them.
    keep : which state samples became samples.
    dropouts_us : logger dropout times (µs): the first sample after each starts a segment.

    Returns
    -------
    segment : int array, one id per kept sample.
    dt_s : interval to the previous kept sample (s), NaN at a segment start.
    """
    tk = np.asarray(t_us)[keep]
    seg_start = np.zeros(len(tk), dtype=bool)
    if len(tk):
        seg_start[0] = True
        kept_idx = np.flatnonzero(keep)
        seg_start[1:] |= np.diff(kept_idx) > 1  # a dropped sample between two kept ones
        d = np.diff(tk).astype(float)
        gap = np.zeros(len(tk), dtype=bool)
        if d.size:
            gap[1:] = d > GAP_FACTOR * float(np.median(d))
        if stats is not None:
            stats["gaps"] = int(gap.sum())
        seg_start |= gap
        dts = np.asarray(list(dropouts_us), dtype=np.int64)
        if dts.size:
            j = np.searchsorted(tk, dts, side="right")
            j = j[(j > 0) & (j < len(tk))]
            seg_start[j] = True
    segment = (np.cumsum(seg_start) - 1).astype(np.int64)
    dt = np.full(len(tk), np.nan)
    dt[1:] = np.diff(tk) * 1e-6
    dt[seg_start] = np.nan
    return segment, dt
