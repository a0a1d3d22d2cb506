"""Log stamps (ULog, DataFlash): damaged, repeated and out-of-order stamps are dropped, losing as few as possible."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from skydrift.alignment.zoh import Stream, longest_increasing, monotonic_keep


def test_damaged_stamps_far_ahead_in_a_row_do_not_hide_the_rest_of_the_log():
    # two ATT stamps of a bit-flipped DataFlash log: 34452969825 and 4398139948483 us
    t = np.arange(1000, dtype=np.int64) * 100_000
    t[502], t[503] = 34_452_969_825, 4_398_139_948_483
    keep = monotonic_keep(t)
    assert not keep[502] and not keep[503] and keep.sum() == 998   # before: 501 kept, the rest lost
    stats: dict = {}
    s = Stream(t, {"x": np.arange(1000.0)}, "ATT", stats)
    assert stats == {"ATT_dropped_non_increasing": 2} and s.t_us[-1] == t[-1]


def test_a_repeated_stamp_keeps_its_first_record():
    t = np.array([0, 10, 20, 20, 30, 40])
    assert monotonic_keep(t).tolist() == [True, True, True, False, True, True]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(min_value=-50, max_value=50), min_size=0, max_size=60))
def test_the_kept_stamps_increase_and_are_a_longest_such_run(values):
    t = np.array(values, dtype=np.int64)
    mask = longest_increasing(t)
    kept = t[mask]
    assert (np.diff(kept) > 0).all()
    # the length of a longest strictly increasing subsequence, by the quadratic recursion
    best = [1] * len(values)
    for i in range(len(values)):
        for j in range(i):
            if values[j] < values[i]:
                best[i] = max(best[i], best[j] + 1)
    assert mask.sum() == (max(best) if values else 0)
    out = monotonic_keep(t)
    assert (np.diff(t[out]) > 0).all()
