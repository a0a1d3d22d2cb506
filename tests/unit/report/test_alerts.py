import json

import pytest

from skydrift.alerts import (
    GENERIC_LABEL,
    GROUP_LABELS,
    STATUSTEXT_MAX_CHARS,
    AlertEscalator,
    Severity,
    SeverityPolicy,
    Stage,
    parse_severity,
    pilot_text,
    stage_for,
)


def test_severity_values_are_mavlinks():
    from pymavlink.dialects.v20 import common as m

    for s in Severity:
        assert int(s) == getattr(m, f"MAV_SEVERITY_{s.name}")


@pytest.mark.parametrize("text,expected", [("critical", Severity.CRITICAL), ("MAV_SEVERITY_ERROR", Severity.ERROR),
                                           ("5", Severity.NOTICE), (4, Severity.WARNING), ("Warning", Severity.WARNING)])
def test_parse_severity(text, expected):
    assert parse_severity(text) is expected


@pytest.mark.parametrize("bad", ["loud", 8, -1, "9", ""])
def test_parse_severity_rejects_with_the_valid_names(bad):
    with pytest.raises(ValueError, match="critical \\(2\\)"):
        parse_severity(bad)


@pytest.mark.parametrize("group", [*GROUP_LABELS, "something_new", "", None])
@pytest.mark.parametrize("stage", list(Stage))
def test_pilot_text_fits_statustext(group, stage):
    t = pilot_text(group, stage)
    assert t.isascii() and len(t.encode()) <= STATUSTEXT_MAX_CHARS
    assert t.startswith("skydrift: ")


def test_pilot_text_says_what_and_what_to_do():
    assert pilot_text("attitude", Stage.WARNING) == "skydrift: IMU/attitude inconsistency - land soon"
    assert pilot_text("timing", Stage.GROWING) == "skydrift: control timing inconsistency - land now"
    assert pilot_text("velocity", Stage.RISING) == "skydrift: velocity/accel drift rising - monitor"
    assert GENERIC_LABEL in pilot_text("warp_drive", Stage.WARNING)
    # every known group names its own sensor, none falls back to the generic text
    for g in GROUP_LABELS:
        assert GROUP_LABELS[g] in pilot_text(g, Stage.GROWING)


def test_stage_for_limits():
    p = SeverityPolicy(notice_ratio=0.8, critical_ratio=2.0)
    assert stage_for(0.79, False, p) is Stage.QUIET
    assert stage_for(0.8, False, p) is Stage.RISING
    assert stage_for(1.5, False, p) is Stage.RISING  # above T but not yet persistent: no warning decided
    assert stage_for(1.01, True, p) is Stage.WARNING
    assert stage_for(2.0, True, p) is Stage.GROWING
    assert stage_for(float("nan"), False, p) is Stage.QUIET
    assert stage_for(0.9, False, SeverityPolicy(notice_ratio=float("nan"))) is Stage.QUIET


def test_policy_rejects_non_escalating_levels():
    with pytest.raises(ValueError, match="escalate"):
        SeverityPolicy(warning="critical", critical="warning")
    with pytest.raises(ValueError, match="critical_ratio"):
        SeverityPolicy(critical_ratio=0.9)
    with pytest.raises(ValueError, match="rearm_ratio"):
        SeverityPolicy(notice_ratio=0.5, rearm_ratio=0.7)
    assert SeverityPolicy(warning="error").warning is Severity.ERROR


def _drive(esc, series):
    out = []
    for i, (ratio, warn, group) in enumerate(series):
        ev = esc.update(float(i), ratio * 2.0, 2.0, warn, group)
        if ev is not None:
            out.append((i, ev))
    return out


def test_escalation_sequence_one_alert_per_stage():
    esc = AlertEscalator(SeverityPolicy(), sysid=3)
    series = ([(0.5, False, "attitude")] * 3 + [(0.85, False, "attitude")] * 3 + [(1.1, False, "attitude")] * 2
              + [(1.2, True, "attitude")] * 3 + [(1.9, True, "velocity")] * 2 + [(2.5, True, "velocity")] * 3
              + [(0.9, False, None)] * 2 + [(0.3, False, None)] + [(0.9, False, "rate")])
    events = _drive(esc, series)
    assert [(i, e.severity) for i, e in events] == [(3, Severity.NOTICE), (8, Severity.WARNING), (13, Severity.CRITICAL), (19, Severity.NOTICE)]
    notice, warning, critical, again = (e for _, e in events)
    assert warning.text == "skydrift: IMU/attitude inconsistency - land soon"
    # the later, louder alert keeps the group the warning named
    assert critical.group == "attitude" and critical.text.endswith("land now")
    assert again.group == "rate"
    d = json.loads(json.dumps(critical.to_dict(), allow_nan=False))
    assert d["sysid"] == 3 and d["severity"] == 2 and d["severity_name"] == "CRITICAL"
    assert d["ratio"] == pytest.approx(2.5) and d["sd"] == pytest.approx(5.0) and d["threshold"] == 2.0


def test_warning_straight_from_quiet_and_nan_rearms():
    esc = AlertEscalator(SeverityPolicy(notice_ratio=float("nan"), warning=Severity.ERROR))
    events = _drive(esc, [(0.9, False, "x")] * 2 + [(1.3, True, "timing")] + [(float("nan"), False, None)] + [(1.3, True, "timing")])
    assert [(i, e.severity, e.stage) for i, e in events] == [(2, Severity.ERROR, Stage.WARNING), (4, Severity.ERROR, Stage.WARNING)]
    assert events[0][1].to_dict()["ratio"] == pytest.approx(1.3)
