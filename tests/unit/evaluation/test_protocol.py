from collections import Counter

import numpy as np
import pytest

from skydrift.evaluation.protocol import ALL_SCENARIOS, PAPER_SCENARIOS, build_protocol, run_seed, wind_model


def test_full_protocol_matches_the_issue():
    p = build_protocol()
    nominal = Counter(r.scenario for r in p.runs if r.is_nominal)
    assert all(nominal[sc] >= 20 for sc in ALL_SCENARIOS)
    # issues 9 and 12: >= 100 held-out nominal flights, aggressive and gusty ones included, and
    # a calibration that covers every regime the held-out flights fly
    heldout = p.select(role="heldout")
    assert len(heldout) >= 100 and all(r.is_nominal for r in heldout)
    assert any(r.scenario == "aggressive" for r in heldout) and any(r.wind == "gusty" for r in heldout)
    calibrated = {r.regime for r in p.select(role="calibration")}
    assert {r.regime for r in heldout} <= calibrated
    assert {"aggressive", "aggressive+gusty", "square+gusty"} <= calibrated
    assert not any(r.envelope_calibration for r in p.runs)
    assert all(r.role == "attack" for r in p.runs if not r.is_nominal)
    bias = p.select(attack="imu_bias")
    assert {r.variant for r in bias} == {"accel", "gyro"}
    assert len({r.intensity for r in bias}) >= 2 and len({r.intensity for r in p.select(attack="timing_jitter")}) >= 2
    for att in ("imu_bias", "timing_jitter"):
        assert {r.scenario for r in p.select(attack=att)} == set(PAPER_SCENARIOS)
        assert len({r.seed for r in p.select(attack=att)}) == len(p.select(attack=att))
        assert {r.wind for r in p.select(attack=att)} == {"default"}
    seeds = [r.seed for r in p.runs]
    assert len(set(seeds)) == len(seeds)
    assert len({r.run_id for r in p.runs}) == len(p.runs)
    assert all(0 < r.onset_s < r.duration_s for r in p.runs if not r.is_nominal)


def test_default_wind_runs_keep_their_ids_and_seeds():
    # the default-wind regimes keep the run ids (hence seeds, hence flights) of earlier releases
    p = build_protocol(seed=2)
    r = next(x for x in p.runs if x.run_id == "square/nominal/07")
    assert r.wind == "default" and r.regime == "square" and r.seed == run_seed(2, "square/nominal/07")
    g = next(x for x in p.runs if x.run_id == "square+gusty/nominal/07")
    assert g.scenario == "square" and g.wind == "gusty" and g.regime == "square+gusty"


def test_wind_conditions_build_wind_models():
    calm, gusty = wind_model("default"), wind_model("gusty")
    assert gusty.gust_m_s > 0 and gusty.turbulence_m_s > calm.turbulence_m_s and calm.gust_m_s == 0
    with pytest.raises(ValueError):
        wind_model("hurricane")
    with pytest.raises(ValueError):
        build_protocol(regimes=(("square", "hurricane"),))
    with pytest.raises(ValueError):
        build_protocol(regimes=(("loop", "default"),))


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
