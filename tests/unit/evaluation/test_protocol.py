from collections import Counter

import numpy as np
import pytest

from skydrift.evaluation.protocol import ALL_SCENARIOS, PAPER_SCENARIOS, build_protocol, run_seed


def test_full_protocol_matches_the_issue():
    p = build_protocol()
    nominal = Counter(r.scenario for r in p.runs if r.is_nominal)
    assert all(nominal[sc] >= 20 for sc in ALL_SCENARIOS)
    # calibration and held-out parts; aggressive flights never calibrate
    for sc in PAPER_SCENARIOS:
        roles = Counter(r.role for r in p.select(attack=None, scenario=sc))
        assert roles["calibration"] > 0 and roles["heldout"] > 0
    assert not p.select(role="calibration", scenario="aggressive")
    assert all(r.role == "attack" for r in p.runs if not r.is_nominal)
    bias = p.select(attack="imu_bias")
    assert {r.variant for r in bias} == {"accel", "gyro"}
    assert len({r.intensity for r in bias}) >= 2 and len({r.intensity for r in p.select(attack="timing_jitter")}) >= 2
    for att in ("imu_bias", "timing_jitter"):
        assert {r.scenario for r in p.select(attack=att)} == set(PAPER_SCENARIOS)
        assert len({r.seed for r in p.select(attack=att)}) == len(p.select(attack=att))
    seeds = [r.seed for r in p.runs]
    assert len(set(seeds)) == len(seeds)
    assert len({r.run_id for r in p.runs}) == len(p.runs)
    assert all(0 < r.onset_s < r.duration_s for r in p.runs if not r.is_nominal)


def test_quick_is_small_and_covers_everything():
    q = build_protocol(quick=True)
    assert len(q) <= 16
    assert q.select(role="calibration") and q.select(role="heldout") and q.select(attack="imu_bias") and q.select(attack="timing_jitter")
    assert sum(r.duration_s for r in q.runs) < 0.2 * sum(r.duration_s for r in build_protocol().runs)


def test_seeds_depend_on_run_id_and_protocol_seed_only():
    a = {r.run_id: r.seed for r in build_protocol(seed=4).runs}
    b = {r.run_id: r.seed for r in build_protocol(seed=4, quick=True).runs}
    assert all(a[k] == v for k, v in b.items() if k in a)
    assert build_protocol(seed=5).runs[0].seed != build_protocol(seed=4).runs[0].seed
    assert run_seed(1, "x") == run_seed(1, "x")


def test_bad_settings_rejected():
    with pytest.raises(ValueError):
        build_protocol(n_nominal=3, n_calibration=3)
    with pytest.raises(ValueError):
        build_protocol(onset_s=100.0, attack_duration_s=80.0)


def test_seeds_fit_the_simulator_range():
    from skydrift.evaluation.protocol import SEED_RANGE

    for s in (0, 1, 12345):
        p = build_protocol(seed=s)
        seeds = [r.seed for r in p.runs]
        assert all(0 <= x < SEED_RANGE for x in seeds)
        assert len(set(seeds)) == len(seeds)
