"""``skydrift monitor ENDPOINT --profile P``: live stability-drift monitoring of a MAVLink link.

Waits for a vehicle HEARTBEAT, optionally requests the telemetry rates the
detector needs (MAV_CMD_SET_MESSAGE_INTERVAL; ``--read-only`` sends nothing at
all), then runs one detector per vehicle on the live stream and sends each
warning to the sinks: the console status, ``--jsonl``, STATUSTEXT to the ground
station, and an ``--on-warning`` command.  ``--record`` keeps the incoming link
as a .tlog on the same clock, so ``skydrift analyze`` on it gives the same warnings.
"""

from __future__ import annotations

import json
import logging
import math
import signal
from contextlib import contextmanager
from dataclasses import replace
from enum import Enum
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from .. import tiered
from ..alignment.streams import MESSAGE_TYPES, REQUIRED_STREAMS
from ..detector import StabilityDriftDetector
from ..errors import ProfileMismatchError, SkydriftError, TelemetryError
from ..live.monitor import Monitor
from ..live.run import STOP_SIGNALS, run
from ..alerts import Severity, parse_policy
from ..alignment.logdata import autopilot_name
from .choices import Rule
from .output import profile_file_problem, writable_file_problem
from ..live.sinks import CommandSink, ConsoleSink, JsonlSink, StatustextSink
from ..live.web import FleetWebSink, parse_web_address
from ..profile import VehicleProfile
from ..telemetry.budget import plan_rate, serial_budget_bytes_s
from ..telemetry.link import MavlinkLink, parse_endpoint
from ..telemetry.signing import load_signing_key

log = logging.getLogger(__name__)

from . import EXIT_UNUSABLE  # noqa: E402
_DEFAULT_RCVBUF = 8 << 20


class AlertIdentity(str, Enum):
    """Whose system id the alert STATUSTEXTs carry (``--alert-sysid``)."""

    monitor = "monitor"
    vehicle = "vehicle"


class _Stopped(Exception):
    """A stop signal arrived before the run loop took over signal handling."""


@contextmanager
def _stop_signals_interrupt():
    def _raise(signum, frame):  # noqa: ARG001
        raise _Stopped(signal.Signals(signum).name)

    old = {}
    for sig in STOP_SIGNALS:
        try:
            old[sig] = signal.signal(sig, _raise)
        except ValueError:  # not the main thread
            break
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def _fail(console: Console, text: str) -> None:
    console.print(f"[bold red]error:[/] {text}")
    raise typer.Exit(EXIT_UNUSABLE)



def _streams_to_request(autopilot: int | None = None, imu: bool = False) -> list[str]:
    """The streams the aligner needs: position, attitude, control, and one motor-output stream
    (ACTUATOR_OUTPUT_STATUS on PX4, SERVO_OUTPUT_RAW elsewhere, both when the autopilot is unknown);
    with ``imu`` (the profile scores the accelerometer or gyroscope groups) also SCALED_IMU, the
    aligner's primary IMU stream (the sensor before the estimator's bias correction)."""
    names = [group[0] for group in REQUIRED_STREAMS.values()]
    if autopilot_name(autopilot) == "px4":
        motors = ["ACTUATOR_OUTPUT_STATUS"]
    elif autopilot is None:
        motors = ["ACTUATOR_OUTPUT_STATUS", "SERVO_OUTPUT_RAW"]
    else:
        motors = ["SERVO_OUTPUT_RAW"]
    return names + [m for m in motors if m not in names] + (["SCALED_IMU"] if imu else [])


IMU_GROUPS = ("specific_force", "angular_rate")
"""The default rule's groups that read the IMU stream."""


def _decoded_types() -> list[str]:
    """Message types the monitor decodes (the aligner's); the rest is only recorded."""
    return [t for t in MESSAGE_TYPES if t != "BAD_DATA"]


def monitor_command(
    endpoint: str = typer.Argument(..., help="MAVLink connection: udpin:0.0.0.0:14550, udpout:HOST:PORT, tcp:HOST:PORT, /dev/ttyUSB0,57600"),
    profile: Path = typer.Option(..., "--profile", "-p", help="Calibrated vehicle profile (JSON, from `skydrift calibrate`)."),
    sysid: Optional[list[int]] = typer.Option(None, "--sysid", help="System id(s) of the vehicle(s) to monitor (repeatable). Default: the first autopilot heard."),
    all_vehicles: bool = typer.Option(False, "--all-vehicles", help="Monitor every vehicle on the link (one detector per system id)."),
    read_only: bool = typer.Option(False, "--read-only", help="Send nothing at all (no rate requests, no STATUSTEXT)."),
    request_rates: bool = typer.Option(True, "--request-rates/--no-request-rates", help="Request the needed streams with MAV_CMD_SET_MESSAGE_INTERVAL (never in --read-only)."),
    rate_hz: Optional[float] = typer.Option(None, "--rate-hz", help="Stream rate to request (Hz). Default: the profile's sample rate."),
    jsonl: Optional[str] = typer.Option(None, "--jsonl", help="Write one JSON object per warning to this file ('-' = stdout)."),
    statustext: bool = typer.Option(True, "--statustext/--no-statustext", help="Send the alerts as MAVLink STATUSTEXT on the vehicle link (severity escalating with the evidence: see --alert-severity; --alert-to adds outputs)."),
    statustext_interval_s: float = typer.Option(5.0, "--statustext-interval", help="At most one STATUSTEXT per vehicle this often (s)."),
    on_warning: Optional[str] = typer.Option(None, "--on-warning", help="Shell command run for each warning (warning JSON on stdin and in $SKYDRIFT_WARNING_JSON)."),
    record: Optional[Path] = typer.Option(None, "--record", help="Record the incoming link to this .tlog (same clock as the warnings)."),
    baud: int = typer.Option(57600, "--baud", help="Serial baud rate (bit/s) if ENDPOINT is a device without ',BAUD'."),
    heartbeat_timeout_s: float = typer.Option(30.0, "--heartbeat-timeout", help="Give up if no vehicle HEARTBEAT within this time (s)."),
    link_timeout_s: float = typer.Option(2.0, "--link-timeout", help="No message for this long is reported as link loss (s)."),
    run_time_s: float = typer.Option(0.0, "--run-time", help="Stop after running this long (s); 0 = until Ctrl-C."),
    duration_s: Optional[float] = typer.Option(None, "--duration", hidden=True, help="Old name of --run-time."),
    exit_on_idle_s: float = typer.Option(0.0, "--exit-on-idle", help="Stop after this long without any message (s); 0 = keep waiting."),
    airborne_only: bool = typer.Option(True, "--airborne-only/--all-samples", help="Score only airborne samples after the lift-off settling time, as `skydrift analyze` does for logs (default), or every aligned sample."),
    live: Optional[bool] = typer.Option(None, "--live/--no-live", help="Live status table (default: when stderr is a terminal)."),
    rcvbuf: int = typer.Option(_DEFAULT_RCVBUF, "--rcvbuf", help="UDP socket receive buffer to ask for (bytes); capped by net.core.rmem_max."),
    stats_json: Optional[Path] = typer.Option(None, "--stats-json", help="Write the final monitor and link statistics to this JSON file."),
    rule: Optional[Rule] = typer.Option(None, "--rule", help="Decision rule: default (specific evidence + CUSUM) or paper (eqs. 2-5 as written). Default: the profile's."),
    signing_key: Optional[Path] = typer.Option(None, "--signing-key", help="MAVLink 2 signing key file (32 raw bytes, 64 hex characters, or a passphrase): incoming frames must be signed with it, what the monitor sends is signed."),
    signing_link_id: int = typer.Option(0, "--signing-link-id", help="Link id used when signing what the monitor sends."),
    reuse_port: bool = typer.Option(False, "--reuse-port", help="Share a udpin port another socket holds (SO_REUSEPORT); by default binding a taken port is an error."),
    web: Optional[str] = typer.Option(None, "--web", help="Serve a live fleet page on HOST:PORT (e.g. 127.0.0.1:8080)."),
    alert_to: Optional[list[str]] = typer.Option(None, "--alert-to", help="Also send each alert STATUSTEXT to this MAVLink endpoint (repeatable), e.g. udpout:127.0.0.1:14550, the ground station's own port: behind MAVProxy this is the way a warning reaches the operator. Sent even with --read-only (that concerns the vehicle link)."),
    alert_severity: Optional[list[str]] = typer.Option(None, "--alert-severity", metavar="STAGE=LEVEL", help="Severity of an alert stage (repeatable; stages notice, warning, critical; levels emergency..debug or 0..7), e.g. warning=error for a QGroundControl pop-up at the first warning. Default notice=notice,warning=warning,critical=critical."),
    alert_notice_ratio: Optional[float] = typer.Option(None, "--alert-notice-ratio", help="Alarm ratio (the rule's statistic over its level; SD/T under --rule paper) from which a rising drift is announced (NOTICE); above 1 disables it. Default 0.8."),
    alert_critical_ratio: Optional[float] = typer.Option(None, "--alert-critical-ratio", help="Alarm ratio, after a warning, from which the alert becomes CRITICAL. Default 2."),
    alert_sysid: AlertIdentity = typer.Option(AlertIdentity.monitor, "--alert-sysid", help="System id of the alert STATUSTEXTs: the monitor's own (255, component 191), or the vehicle's with component 191 (QGroundControl lists texts only under a vehicle's id)."),
    alert_jsonl: Optional[str] = typer.Option(None, "--alert-jsonl", help="Write one JSON object per alert (stage, severity, text, alarm ratio, SD, T, where it was sent, the sample's t_s and t_boot_s) to this file ('-' = stdout)."),
    link_budget: Optional[float] = typer.Option(None, "--link-budget", metavar="BYTES_PER_S", help="Bytes per second the requested streams may use; the rate is lowered to fit (default for a serial ENDPOINT: 80% of its baud rate / 10)."),
    force: bool = typer.Option(False, "--force", help="Let --record, --jsonl and --alert-jsonl overwrite an existing file."),
) -> None:
    """Monitor a live MAVLink link and warn of stability drift (IMU bias drift, control-loop timing jitter)."""
    console = Console(stderr=True)
    if (problem := profile_file_problem(profile)) is not None:
        _fail(console, problem)
    try:
        prof = VehicleProfile.load(profile)
    except (SkydriftError, ValueError, OSError, KeyError, TypeError) as exc:
        _fail(console, f"cannot use profile {profile}: {exc}")
    if rule is not None:
        if rule == "default" and prof.evidence is None:
            _fail(console, f"profile {profile} has no default-rule calibration; recalibrate with `skydrift calibrate` or use --rule paper")
        prof = replace(prof, rule=str(rule))
    key = None
    if signing_key is not None:
        try:
            key = load_signing_key(signing_key)
        except TelemetryError as exc:
            _fail(console, str(exc))
    web_addr = None
    if web is not None:
        try:
            web_addr = parse_web_address(web)
        except ValueError as exc:
            _fail(console, f"--web: {exc}")
    if all_vehicles and sysid:
        _fail(console, "give either --sysid or --all-vehicles, not both")
    if duration_s is None:  # --duration is the old name of --run-time, kept for scripts
        duration_s = run_time_s
    if rate_hz is not None and not (rate_hz > 0 and math.isfinite(rate_hz)):
        _fail(console, f"--rate-hz must be a positive number, got {rate_hz}")
    try:
        policy = parse_policy(alert_severity or (), notice_ratio=alert_notice_ratio, critical_ratio=alert_critical_ratio)
    except ValueError as exc:
        _fail(console, f"--alert-severity: {exc}")
    if link_budget is not None and not (link_budget > 0 and math.isfinite(link_budget)):
        _fail(console, f"--link-budget must be a positive number of bytes per second, got {link_budget}")
    outputs = (("--record", record), ("--jsonl", jsonl), ("--alert-jsonl", alert_jsonl), ("--stats-json", stats_json))
    for opt, path in outputs:
        if (problem := writable_file_problem(opt, path)) is not None:
            _fail(console, problem)  # now, not once a vehicle is heard or when the session ends
        if not force and opt != "--stats-json" and path is not None and str(path) != "-" and Path(path).exists():
            _fail(console, f"{opt} {path} already exists; give --force to overwrite it")
    alert_links = []
    for ep in alert_to or ():
        try:
            alert_links.append((ep, MavlinkLink(ep, signing_key=key, signing_link_id=signing_link_id)))
        except TelemetryError as exc:
            _fail(console, f"--alert-to {ep}: {exc}")

    # the output files are opened before the link: one that cannot be is exit 2 now, not when
    # the first vehicle is heard (an empty file is left when none is)
    try:
        jsonl_sink = JsonlSink(jsonl) if jsonl is not None else None
        alert_out = JsonlSink(alert_jsonl) if alert_jsonl is not None else None  # alerts only, not a sink
    except OSError as exc:
        _fail(console, f"cannot write {exc.filename}: {exc.strerror or exc}")

    # the detector's streaming step is compiled before the link opens, not at the first sample (a stall
    # of 10-15 s on a machine whose compile cache is empty, while the datagrams pile up)
    if not tiered.compiled_ready("step"):
        console.print("skydrift monitor: preparing the detector (compiled once on this machine, about 10 s) ...")
    StabilityDriftDetector(prof, check_rate=False).prepare()
    try:
        link = MavlinkLink(endpoint, baud=baud, read_only=read_only, record=record, rcvbuf_bytes=rcvbuf,
                           decode_only=_decoded_types(), signing_key=key, signing_link_id=signing_link_id,
                           reuse_port=reuse_port)
    except TelemetryError as exc:
        _fail(console, str(exc))
    except OSError as exc:  # e.g. the --record file
        _fail(console, f"cannot write {exc.filename}: {exc.strerror or exc}")
    monitor = None
    web_sink = None

    def write_stats() -> None:
        if stats_json is not None:
            st_d = monitor.stats.to_dict() if monitor is not None else None
            try:
                stats_json.parent.mkdir(parents=True, exist_ok=True)
                stats_json.write_text(json.dumps({"monitor": st_d, "link": link.stats.to_dict()}, indent=2, default=str))
            except OSError as exc:  # checked at the start; a disk full or a folder removed since
                console.print(f"[red]--stats-json {stats_json}: cannot write it: {exc.strerror or exc}[/]")

    try:
        if web_addr is not None:  # a taken port is found now, not once a vehicle is heard
            try:
                web_sink = FleetWebSink(*web_addr)
            except OSError as exc:
                _fail(console, f"--web {web}: {exc}")
            console.print(f"fleet page on http://{web_addr[0]}:{web_sink.port}/")
        where = f" (bound to {link.local_address[0]}:{link.local_address[1]})" if link.local_address and endpoint.startswith(("udpin:", "udp:")) else ""
        console.print(f"skydrift monitor: waiting for a vehicle HEARTBEAT on {endpoint}{where} ...")
        if read_only:
            console.print("read-only: nothing will be sent on the link")
        if endpoint.startswith("udpout:") and not read_only:
            # A udpout peer (e.g. PX4's GCS port) only learns where to send once it hears from us.
            link.send_statustext("skydrift monitor listening", severity=int(Severity.NOTICE), sysid=255)
        try:
            with _stop_signals_interrupt():
                hb = link.wait_heartbeat(heartbeat_timeout_s, sysid=sysid or None)  # any of the vehicles asked for
        except TelemetryError as exc:
            write_stats()
            _fail(console, str(exc))
        except (_Stopped, KeyboardInterrupt) as exc:
            # Ctrl-C, SIGTERM or SIGHUP while waiting: a clean stop, as during the run (the recording is flushed)
            console.print(f"{str(exc) or 'interrupted'}: stopping before any vehicle was heard")
            write_stats()
            raise typer.Exit(0)
        console.print(f"heartbeat from {hb.description}")
        if sysid:
            # the chosen vehicle is known: a profile for another vehicle type is unusable input
            try:
                prof.check_stream(vehicle_type=hb.mav_type, autopilot=hb.autopilot)
            except ProfileMismatchError as exc:
                _fail(console, str(exc))
        vehicles = None if (all_vehicles or not sysid) else set(sysid)
        show_live = console.is_terminal if live is None else live
        sinks = [ConsoleSink(console, live=show_live)]
        if jsonl_sink is not None:
            sinks.append(jsonl_sink)
        if (statustext and not read_only) or alert_links:
            sinks.append(StatustextSink(link if statustext and not read_only else None, min_interval_s=statustext_interval_s,
                                        policy=policy, outputs=alert_links, as_vehicle=alert_sysid is AlertIdentity.vehicle,
                                        on_alert=[alert_out.write_dict] if alert_out is not None else None,
                                        name_vehicles=all_vehicles or len(sysid or ()) > 1))
        elif alert_out is not None:
            console.print("[yellow]--alert-jsonl: no alert output (--read-only or --no-statustext, and no --alert-to)[/]")
        if on_warning:
            sinks.append(CommandSink(on_warning))
        if web_sink is not None:
            sinks.append(web_sink)
        # Without --sysid: follow the autopilot that sends the state stream (a rogue heartbeat
        # sent first must not capture the monitor); every autopilot with --all-vehicles.
        monitor = Monitor(prof, vehicles, sinks, follow_one=not all_vehicles and not sysid,
                          link_timeout_s=link_timeout_s, airborne_only=airborne_only)
        if read_only:
            monitor.missing_hint = "(--read-only: no rates were requested; configure the streams on the autopilot)"
        elif not request_rates:
            monitor.missing_hint = "(--no-request-rates: no rates were requested)"
        else:
            monitor.missing_hint = "(requested with MAV_CMD_SET_MESSAGE_INTERVAL, not sent by the autopilot)"
        rate = float(rate_hz) if rate_hz is not None else float(prof.sample_rate_hz)
        needs_imu = prof.rule == "default" and prof.evidence is not None and any(g in prof.evidence.group_names for g in IMU_GROUPS)
        budget = link_budget
        ep_kind = parse_endpoint(endpoint, baud)
        if budget is None and ep_kind.kind == "serial":
            budget = serial_budget_bytes_s(ep_kind.baud)
        if budget is not None and not read_only and request_rates:
            plan = plan_rate(_streams_to_request(hb.autopilot, needs_imu), rate, budget, prof.scorable_rates_hz, signed=key is not None)
            rate = plan.rate_hz
            console.print(f"link budget: {plan.describe()}; the profile scores {plan.scorable_hz[0]:.3g}..{plan.scorable_hz[1]:.3g} Hz")
            if plan.problem():
                console.print(f"[bold red]link budget: {plan.problem()}[/]")
        requested: set[int] = set()

        def _request_new() -> None:
            # Only systems with a pipeline: each sent a valid autopilot heartbeat and is followed.
            if read_only or not request_rates:
                return
            for sid in monitor.vehicle_ids:
                if sid in requested or monitor.not_scored_reason(sid):
                    continue  # a vehicle the profile is not for keeps its stream rates
                requested.add(sid)
                compid = monitor.compid_of(sid) or 1
                done = link.request_streams(sid, compid, _streams_to_request(monitor.autopilot_of(sid), needs_imu), rate)
                if done:
                    console.print(f"sysid {sid}: requested {', '.join(done)} at {rate:.1f} Hz (MAV_CMD_SET_MESSAGE_INTERVAL)")

        def _link_error(exc: Exception) -> None:
            console.print(f"[yellow]link error[/] {exc}; retrying")

        result = run(link, monitor, duration_s=duration_s, exit_on_idle_s=exit_on_idle_s, on_tick=_request_new,
                     on_link_error=_link_error)
        if result.reason == "interrupted":
            console.print("interrupted: stopping")
        elif result.reason == "signal":
            console.print(f"{result.signal_name}: stopping")
        elif result.reason == "idle":
            console.print(f"no message for {exit_on_idle_s:g} s: stopping")
        snap = monitor.snapshot()
        for sink in sinks:
            if isinstance(sink, ConsoleSink):
                sink.on_status(snap, force=True)
        monitor.close()
        st = monitor.stats
        if st.vehicles:
            tab = Table(title="per vehicle")
            for col in ("sysid", "messages", "scored", "on ground", "warnings", "link losses", "gaps (s)", "reboots", "errors", "missing"):
                tab.add_column(col)
            for k, (sid, v) in enumerate(st.vehicles.items()):
                if k == 20:
                    tab.add_row("...", f"{len(st.vehicles) - 20} more", *[""] * 8)
                    break
                tab.add_row(str(sid), str(v["messages"]), str(v["samples"]), str(v["skipped_ground"]), str(v["warnings"]),
                            str(v["link_losses"]), ", ".join(f"{g:.1f}" for g in v["gaps_s"][:5]) or "-", str(v["reboots"]),
                            str(v["errors"]), ", ".join(v["missing_streams"]) or "-")
            console.print(tab)
            for sid, v in st.vehicles.items():
                if v.get("not_scored_reason"):
                    console.print(f"[bold red]sysid {sid} {v['not_scored_reason']}[/]")
        if monitor.also_heard:
            console.print("also heard (not followed): " + ", ".join(f"sysid {s}" for s in monitor.also_heard))
        lat = f", arrival-to-result p50 {st.latency_p50_ms:.2f} ms p99 {st.latency_p99_ms:.2f} ms" if st.samples else ""
        ls = link.stats
        damage = sum(ls.drops.values()) + ls.bad_data
        link_note = (f"; link: {damage} damaged or refused frame(s), {ls.bytes_skipped} byte(s) skipped"
                     if damage or ls.bytes_skipped else "")
        console.print(
            f"done: {st.messages} messages, {st.samples} samples, {st.warnings} warning(s), "
            f"{st.errors} error(s) skipped{lat}{link_note}"
        )
        if record is not None:
            console.print(f"recorded {link.stats.recorded} messages to {record}")
        write_stats()
        refused = {sid: v["not_scored_reason"] for sid, v in st.vehicles.items() if v.get("not_scored_reason")}
        if refused and not st.samples:
            # nothing was scored and the vehicles heard were refused: the input could not be used
            console.print(f"[bold red]error:[/] no vehicle was scored ({len(refused)} refused, reasons above)")
            raise typer.Exit(EXIT_UNUSABLE)
    finally:
        if monitor is None:  # the monitor closes its sinks; these never reached one
            for early in (web_sink, jsonl_sink):
                if early is not None:
                    early.close()
        link.close()
        for _ep, alink in alert_links:
            alink.close()
        if alert_out is not None:
            alert_out.close()


def register(app: typer.Typer) -> None:
    """Add ``monitor`` to the CLI."""
    app.command("monitor")(monitor_command)
