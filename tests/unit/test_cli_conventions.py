"""CLI conventions: choices as enums (listed, checked, completed), -o/--out, unambiguous names with the
old ones kept as hidden aliases, --json for scripts, tables that fold file names instead of cutting them."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from skydrift.cli import app
from skydrift.commands import choices

runner = CliRunner()


def _help(*cmd: str) -> str:
    r = runner.invoke(app, [*cmd, "--help"], env={"COLUMNS": "200", "TERMINAL_WIDTH": "200"})
    assert r.exit_code == 0, r.output
    return r.output


def test_choices_equal_their_sources():
    from skydrift import attacks, drift, model, profile
    from skydrift.sim import missions, vehicle

    assert choices.values(choices.Scenario) == list(missions.SCENARIOS)
    assert set(choices.values(choices.Airframe)) == set(vehicle.PRESETS)
    assert set(choices.values(choices.ModelPreset)) == set(model.PRESETS)
    assert set(choices.values(choices.Norm)) == set(drift.NORMS)
    assert choices.values(choices.Rule) == list(profile.RULES)
    assert choices.values(choices.Attack) == ["none", *attacks.NAMES]


@pytest.mark.parametrize("cmd,option,values", [
    (("simulate",), "--scenario", choices.Scenario),
    (("simulate",), "--vehicle", choices.Airframe),
    (("simulate",), "--attack", choices.Attack),
    (("demo",), "--scenario", choices.Scenario),
    (("demo",), "--attack", choices.Attack),
    (("calibrate",), "--vehicle", choices.ModelPreset),
    (("calibrate",), "--norm", choices.Norm),
    (("calibrate",), "--rule", choices.Rule),
    (("analyze",), "--rule", choices.Rule),
    (("evaluate",), "--rule", choices.Rule),
    (("monitor",), "--rule", choices.Rule),
])
def test_choices_are_completed_and_listed_in_help(cmd, option, values):
    import typer

    command = typer.main.get_command(app).commands[cmd[0]]
    param = next(p for p in command.params if option in p.opts)
    ctx = command.make_context(cmd[0], [], resilient_parsing=True)
    want = choices.values(values)
    assert [item.value for item in param.shell_complete(ctx, "")] == want
    # the help names every value (rich wraps long lists: compare without the wrapping)
    line = next(ln for ln in _help(*cmd).splitlines() if option + " " in ln)
    assert want[0] in line and ("|" + want[1]) in "".join(_help(*cmd).split())


@pytest.mark.parametrize("args", [
    ["demo", "--attack", "shaking"], ["demo", "--scenario", "loop"], ["simulate", "--scenario", "loop"],
    ["simulate", "--vehicle", "f450"], ["calibrate", "x.tlog", "-o", "p.json", "--norm", "l3"],
    ["analyze", "x.tlog", "-p", "p.json", "-o", "out", "--rule", "mine"],
])
def test_a_value_outside_the_choices_is_a_usage_error(args, tmp_path):
    r = runner.invoke(app, args)
    assert r.exit_code == 2
    assert "Invalid value" in r.output or "invalid" in r.output.lower()


def test_attack_completion_completes_the_last_name_of_a_list():
    assert choices.complete_attacks("gy") == ["gyro-bias"]
    assert choices.complete_attacks("imu-bias,ji") == ["imu-bias,jitter"]
    assert "imu-bias,none" not in choices.complete_attacks("imu-bias,")
    assert len(choices.complete_attacks("")) == len(choices.Attack)


def test_shell_completion_is_on_and_completes_enum_values(tmp_path):
    assert "--install-completion" in _help()
    env = dict(os.environ, _SKYDRIFT_COMPLETE="complete_bash", COMP_WORDS="skydrift demo --scenario sq", COMP_CWORD="3")
    r = subprocess.run([sys.executable, "-c", "import sys; sys.argv[0] = 'skydrift'; from skydrift.cli import main; main()"],
                       env=env, capture_output=True, text=True, timeout=120)
    assert r.stdout.split() == ["square"], (r.stdout, r.stderr[-500:])
    env["COMP_WORDS"] = "skydrift simulate --attack imu-bias,gy"
    r = subprocess.run([sys.executable, "-c", "import sys; sys.argv[0] = 'skydrift'; from skydrift.cli import main; main()"],
                       env=env, capture_output=True, text=True, timeout=120)
    assert r.stdout.split() == ["imu-bias,gyro-bias"], (r.stdout, r.stderr[-500:])


@pytest.mark.parametrize("cmd", ["simulate", "demo", "calibrate", "analyze", "evaluate"])
def test_every_command_with_an_output_has_o_and_out(cmd):
    text = _help(cmd)
    assert "--out" in text and "-o" in text


def test_old_option_names_still_work_and_are_hidden(tmp_path):
    assert "--stream-speed" in _help("simulate") and "--speed " not in _help("simulate").replace("--speed-m-s", "")
    r = runner.invoke(app, ["simulate", "--scenario", "hover", "--duration", "3", "--speed", "-1", "-o", str(tmp_path / "s"),
                            "--no-progress"])
    assert r.exit_code == 2 and "--stream-speed must be >= 0" in r.output  # the old name reaches the same check
    mon = _help("monitor")
    assert "--run-time" in mon and "--duration" not in mon
    for cmd in ("ingest", "worker"):  # the fleet commands take the monitor's name too (--duration stays theirs)
        assert "--run-time" in _help(cmd) and "--duration" in _help(cmd)
    r = runner.invoke(app, ["calibrate", str(tmp_path / "missing.tlog"), "--output", str(tmp_path / "p.json")])
    assert r.exit_code == 2 and "No such option" not in r.output  # --output is still accepted


def _tiny_log(tmp_path):
    from skydrift.sim import simulate

    flight = simulate("hover", seed=1, duration_s=40.0)
    from skydrift.sim.mavlink_out import write_tlog

    path = tmp_path / ("a_rather_long_flight_log_name_that_does_not_fit_in_a_narrow_column_of_eighty_chars_" + "x" * 20 + ".tlog")
    write_tlog(path, flight.mavlink_packets())
    return path


@pytest.fixture(scope="module")
def logs_and_profile(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli")
    log = _tiny_log(tmp)
    prof = tmp / "profile.json"
    r = runner.invoke(app, ["calibrate", str(log), "-o", str(prof), "--no-progress"])
    assert r.exit_code == 0, r.output
    return tmp, log, prof


def test_calibrate_and_analyze_json_is_the_only_thing_on_stdout(logs_and_profile):
    tmp, log, prof = logs_and_profile
    r = subprocess.run([sys.executable, "-c", "from skydrift.cli import main; main()", "calibrate", str(log), "-o",
                        str(tmp / "p2.json"), "--no-progress", "--json"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    cal = json.loads(r.stdout)  # the whole of stdout is one JSON object
    saved = json.loads((tmp / "p2.json").read_text())
    assert cal["sample_rate_hz"] == saved["sample_rate_hz"] and cal["flights"][0]["log"] == str(log)
    assert cal["autopilot"] == saved["autopilot"] == "px4"
    r = subprocess.run([sys.executable, "-c", "from skydrift.cli import main; main()", "analyze", str(log), "-p", str(prof),
                        "-o", str(tmp / "an"), "--no-progress", "--no-figure", "--json"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == json.loads((tmp / "an" / "summary.json").read_text())


def test_evaluate_json_prints_the_summary(monkeypatch, tmp_path):
    from skydrift.commands import evaluate as ev

    summary = {"source": "simulation", "detectors": {"stability_drift": {"false_alarm_runs": 0, "nominal_runs": 2,
                                                                          "attacks": {}}}, "x": float("nan")}
    monkeypatch.setattr(ev, "build_protocol", lambda **k: object())
    monkeypatch.setattr(ev, "run_protocol", lambda *a, **k: object())
    monkeypatch.setattr(ev, "write_report", lambda result, out, figures: summary)
    r = CliRunner().invoke(app, ["evaluate", "--quick", "-o", str(tmp_path), "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout) == {**summary, "x": None}  # strict JSON: NaN becomes null


def _column(output: str, k: int) -> str:
    """The text of table column ``k`` (0-based), its folded lines joined."""
    return "".join(ln.split("│")[k + 1].strip() for ln in output.splitlines() if ln.startswith("│") and ln.count("│") > k + 1)


def test_tables_fold_file_names_instead_of_cutting_them(logs_and_profile):
    tmp, log, prof = logs_and_profile
    r = runner.invoke(app, ["info", str(log)], env={"COLUMNS": "80"})
    assert r.exit_code == 0, r.output
    assert log.name in "".join(r.output.split()) and "…" not in r.output  # in the title
    r = runner.invoke(app, ["calibrate", str(log), "-o", str(tmp / "p3.json"), "--no-progress"], env={"COLUMNS": "80"})
    assert r.exit_code == 0, r.output
    assert log.name in _column(r.output, 0) and "…" not in r.output


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="F_SETPIPE_SZ (the pipe's size) is Linux's")
def test_a_reader_that_goes_away_is_not_an_internal_error():
    """``skydrift calibrate --help | head -3``: the help is longer than the (shrunk) pipe, the reader
    closes it after its first bytes; the command exits 141 (128 + SIGPIPE) without "internal error"."""
    import fcntl

    r, w = os.pipe()
    fcntl.fcntl(w, 1031, 4096)  # F_SETPIPE_SZ: one page, less than the help text
    env = {**os.environ, "COLUMNS": "200"}
    p = subprocess.Popen([sys.executable, "-m", "skydrift", "calibrate", "--help"], stdout=w, stderr=subprocess.PIPE,
                         env=env)
    os.close(w)
    first = os.read(r, 100)
    os.close(r)
    _, err = p.communicate(timeout=60)
    assert first and p.returncode == 141, (p.returncode, err)
    assert b"internal error" not in err


def test_tables_tell_apart_logs_of_the_same_name():
    from skydrift.commands.output import distinct_labels

    assert distinct_labels(["/d/nom1/flight.tlog", "/d/nom2/flight.tlog", "/d/other.tlog"]) == \
        ["nom1/flight.tlog", "nom2/flight.tlog", "other.tlog"]
    assert distinct_labels(["/x/a/f.tlog", "/y/a/f.tlog"]) == ["x/a/f.tlog", "y/a/f.tlog"]
    assert distinct_labels(["f.tlog", "f.tlog"]) == ["f.tlog", "f.tlog"]  # the same file twice stays as it is


def test_ctrl_c_in_a_batch_command_is_said_and_exits_130(monkeypatch, tmp_path):
    """Ctrl-C (KeyboardInterrupt) in a batch command: 'interrupted' and the shell's 130, never
    the silent 130 (or click's 'Aborted!' 1, which reads as 'warned')."""
    from skydrift.commands import EXIT_INTERRUPTED, info

    def _interrupted(*a, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(info, "read_log", _interrupted)
    log = tmp_path / "x.tlog"
    log.write_bytes(b"\0" * 64)
    res = runner.invoke(app, ["info", str(log)])
    assert res.exit_code == EXIT_INTERRUPTED == 130
    assert "interrupted (Ctrl-C): stopped" in res.output


@pytest.mark.parametrize("args, said", [
    (["simulate", "--attack", "imu-bias", "--duration", "10"], "starts at 20 s, at or after the end of the 10 s mission"),
    (["simulate", "--attack", "imu-bias", "--onset", "-3"], "the onset must be >= 0 s"),
    (["simulate", "--seed", "-1"], "--seed must be >= 0, got -1"),
    (["demo", "--onset", "nan"], "--onset must be a finite number of seconds >= 0, got nan"),
    (["demo", "--onset", "-5"], "--onset must be a finite number of seconds >= 0"),
    (["demo", "--instability-m", "-1"], "--instability-m must be a finite distance > 0 m"),
    (["demo", "--instability-m", "nan"], "--instability-m must be a finite distance > 0 m"),
    (["demo", "--seed", "-2"], "--seed must be >= 0"),
    (["evaluate", "--quick", "--alpha", "inf"], "--alpha must be a finite number > 0"),
    (["evaluate", "--quick", "--workers", "0"], "--workers must be >= 1, got 0"),
])
def test_simulator_and_evaluation_settings_that_cannot_work_are_refused_before_any_work(args, said, tmp_path):
    """Each was exit 0 with a flight the attack never touched (or a biased flight from t = 0), or
    exit 3, 'a bug in skydrift'."""
    res = runner.invoke(app, [*args, "--out", str(tmp_path / "o")])
    assert res.exit_code == 2, res.output
    assert said in " ".join(res.output.split())
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_an_output_path_that_is_a_file_is_refused_by_demo(tmp_path):
    f = tmp_path / "afile"
    f.write_text("")
    res = runner.invoke(app, ["demo", "--out", str(f)])
    assert res.exit_code == 2 and "exists and is not a directory" in " ".join(res.output.split())


def test_ctrl_c_while_the_command_line_loads_exits_130_without_a_traceback():
    """The command line takes seconds to import on a cold machine; a Ctrl-C then printed a
    KeyboardInterrupt traceback and died of the signal.  The console script's entry catches it:
    here the KeyboardInterrupt is raised where a Ctrl-C during that import raises it."""
    code = ("import builtins, sys\n"
            "from skydrift import entry\n"
            "real = builtins.__import__\n"
            "def hook(name, globals=None, locals=None, fromlist=(), level=0):\n"
            "    if level and name == 'cli':\n"
            "        raise KeyboardInterrupt\n"
            "    return real(name, globals, locals, fromlist, level)\n"
            "builtins.__import__ = hook\n"
            "sys.argv = ['skydrift', '--help']\n"
            "entry.main()\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 130 and "Traceback" not in r.stderr and "interrupted" in r.stderr, (r.returncode, r.stderr)
    # the entry point is the console script's
    import tomllib
    from pathlib import Path

    scripts = tomllib.loads((Path(__file__).parents[2] / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["skydrift"] == "skydrift.entry:main"
