"""Every hostile or damaged profile is refused with the field named (issue: profiles are not validated)."""

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from skydrift.profile import VehicleProfile
from skydrift.calibration import calibrate
from skydrift.synthetic import model_flight, with_imu

PROFILE = calibrate([with_imu(model_flight(600, seed=s, noise_scale=0.003), seed=s) for s in range(2)], window_samples=25)


def _set(d, path, value):
    keys = path.split(".")
    for k in keys[:-1]:
        d = d[int(k)] if isinstance(d, list) else d[k]
    last = keys[-1]
    if isinstance(d, list):
        d[int(last)] = value
    else:
        d[last] = value


BAD = [
    ("mu_sd", 1e308, "mu_sd"),
    ("sigma_sd", 1e308, "sigma_sd"),
    ("min_duration_s", float("nan"), "min_duration_s"),
    ("min_duration_s", float("inf"), "min_duration_s"),
    ("max_gap_s", 0.0, "max_gap_s"),
    ("max_gap_s", -1.0, "max_gap_s"),
    ("model.thrust_accel_m_s2", 1e308, "thrust_accel_m_s2"),
    ("residual_scale", "0.1", "residual_scale"),
    ("alpha", -2.5, "alpha"),
    ("sigma_sd", -1.0, "sigma_sd"),
    ("window_samples", 10_000_000, "window_samples"),
    ("sample_rate_hz", 0.0, "sample_rate_hz"),
    ("model", [1, 2, 3], "model"),
    ("model.rotor_xy_m", [], "rotor_xy_m"),
    ("evidence.alarm.h", float("nan"), "evidence.alarm.h"),
    ("evidence.kappa", -1.0, "evidence.kappa"),
    ("evidence.groups.0.sigma", [0.0, 1.0], "evidence.groups.0.sigma"),
    ("window_samples", 2.5, "window_samples"),
]


@pytest.mark.parametrize("path,value,field", BAD, ids=[f"{p}={v!r}" for p, v, _ in BAD])
def test_bad_field_is_refused_and_named(tmp_path, path, value, field):
    d = json.loads(json.dumps(PROFILE.to_dict()))
    _set(d, path, value)
    p = tmp_path / "p.json"
    p.write_text(json.dumps(d))
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        VehicleProfile.load(p)


def test_deeply_nested_and_huge_files_are_refused(tmp_path):
    p = tmp_path / "deep.json"
    p.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ValueError):
        VehicleProfile.load(p)
    big = tmp_path / "big.json"
    big.write_text(" " * (5 << 20))
    with pytest.raises(ValueError, match="larger"):
        VehicleProfile.load(big)


def test_valid_profile_roundtrips_with_the_evidence(tmp_path):
    p = PROFILE.save(tmp_path / "ok.json")
    back = VehicleProfile.load(p)
    assert back == PROFILE and back.evidence is not None and back.rule == "default"


@given(path=st.sampled_from(["mu_sd", "alpha", "window_samples", "sample_rate_hz", "model.mass_kg", "evidence.z_cap",
                             "residual_scale", "rearm_s", "evidence.alarm.h"]),
       value=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=5), st.none(),
                       st.lists(st.integers(), max_size=3), st.integers(-10**12, 10**12)))
@settings(max_examples=150, deadline=None)
def test_profile_loader_never_crashes(tmp_path_factory, path, value):
    d = json.loads(json.dumps(PROFILE.to_dict()))
    _set(d, path, value)
    p = tmp_path_factory.mktemp("fz") / "p.json"
    p.write_text(json.dumps(d))
    try:
        prof = VehicleProfile.load(p)
    except ValueError:
        return
    # accepted: then every number it carries is finite and in range
    assert prof.sample_rate_hz > 0 and prof.window_samples <= 10_000 and prof.alpha > 0


def test_a_profile_refuses_another_autopilots_stream_and_judges_only_what_it_knows(tmp_path):
    from dataclasses import replace

    from skydrift.alignment.rate import not_scored_reason
    from skydrift.errors import ProfileMismatchError

    px4 = replace(PROFILE, autopilot="px4")
    for other in (3, "ardupilot"):  # MAV_AUTOPILOT_ARDUPILOTMEGA, or the name a log reader gives
        with pytest.raises(ProfileMismatchError, match="calibrated on px4 flights but the stream is from ardupilot"):
            px4.check_stream(autopilot=other)
    for same_or_unknown in (12, "px4", None, 8, 0, "unknown"):  # 8: MAV_AUTOPILOT_INVALID, 0: generic
        px4.check_stream(autopilot=same_or_unknown)
    PROFILE.check_stream(autopilot=3)  # a profile that does not know its autopilot judges none
    reason = not_scored_reason(px4, stream="LOCAL_POSITION_NED", rate_hz=PROFILE.sample_rate_hz, autopilot=3)
    assert reason is not None and reason.startswith("not scored: profile was calibrated on px4")
    assert not_scored_reason(px4, stream="LOCAL_POSITION_NED", rate_hz=PROFILE.sample_rate_hz, autopilot=12) is None
    # saved and read back with it; a file naming another autopilot family is refused with the field
    assert VehicleProfile.load(px4.save(tmp_path / "p.json")).autopilot == "px4"
    d = json.loads((tmp_path / "p.json").read_text())
    d["autopilot"] = "betaflight"
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match="autopilot"):
        VehicleProfile.load(tmp_path / "bad.json")


def _load_edited(tmp_path, edit):
    d = json.loads(json.dumps(PROFILE.to_dict()))
    edit(d)
    p = tmp_path / "p.json"
    p.write_text(json.dumps(d))
    return VehicleProfile.load(p)


def test_contradicting_or_duplicated_fields_are_refused(tmp_path):
    with pytest.raises(ValueError, match="window_s .* disagrees with window_samples 1"):
        _load_edited(tmp_path, lambda d: d.update(window_samples=1))
    with pytest.raises(ValueError, match="named once each"):
        _load_edited(tmp_path, lambda d: d["evidence"]["groups"].append(d["evidence"]["groups"][0]))
    with pytest.raises(ValueError, match="names its rule"):
        _load_edited(tmp_path, lambda d: d.pop("rule"))
    # a format-1 profile (release 0.1) had no rule and still reads as a paper-rule profile
    old = _load_edited(tmp_path, lambda d: (d.pop("rule"), d.pop("evidence"), d.update(format_version=1)))
    assert old.rule == "paper"


def _zero_scales(d, k=0):
    for g in d["evidence"]["groups"]:
        if len(g["scales"][0]) > k:
            g["scales"][0][k] = 0.0


def test_edits_that_no_vehicle_or_rule_can_use_are_refused_with_the_field_named(tmp_path):
    """Each of these loaded before and gave an internal error (rotor lists of two lengths), an
    infinite statistic and a false warning at the first sample (a zero scale), a profile that
    split every interval into a gap, or a silently ignored edit."""
    cases = [
        (lambda d: d["model"].update(rotor_spin=d["model"]["rotor_spin"][:3]), "rotor_xy_m has 4 rotors, rotor_spin 3"),
        (lambda d: d["model"].update(rotor_xy_m=d["model"]["rotor_xy_m"][:3]), "rotor_xy_m has 3 rotors, rotor_spin 4"),
        (_zero_scales, "calm level"),
        (lambda d: _zero_scales(d, 5), "floor"),
        (lambda d: d.update(max_gap_s=0.5 / d["sample_rate_hz"]), "max_gap_s .* shorter than the sample interval"),
        (lambda d: d.update(frame="submarine"), "frame 'submarine' is not a frame name"),
        (lambda d: d["evidence"].update(absent=["warp_drive"]), "evidence.absent"),
        (lambda d: d.update(threshold=99.0), "field 'threshold': 99.0 disagrees"),
        (lambda d: d.update(format_version=1), "format-1 profile .* paper rule only"),
    ]
    assert PROFILE.rule == "default" and any(len(c) == 6 for g in PROFILE.to_dict()["evidence"]["groups"] for c in g["scales"])
    for edit, match in cases:
        with pytest.raises(ValueError, match=match):
            _load_edited(tmp_path, edit)
    # what calibration writes still loads: its threshold, a frame of another MAV_TYPE
    assert _load_edited(tmp_path, lambda d: d.update(frame="other(MAV_TYPE=42)")).frame == "other(MAV_TYPE=42)"
    assert _load_edited(tmp_path, lambda d: None).threshold == pytest.approx(PROFILE.threshold)


def test_a_key_given_twice_or_a_number_of_thousands_of_digits_is_refused_naming_the_file(tmp_path):
    text = json.dumps(PROFILE.to_dict())
    p = tmp_path / "twice.json"
    p.write_text(text[:-1] + ', "alpha": 99.0}')
    with pytest.raises(ValueError, match=r"twice\.json .*given twice: \['alpha'\]"):
        VehicleProfile.load(p)
    p = tmp_path / "digits.json"
    p.write_text(text.replace(f'"window_samples": {PROFILE.window_samples}', '"window_samples": ' + "9" * 5001))
    with pytest.raises(ValueError, match=r"digits\.json is not a profile"):
        VehicleProfile.load(p)
