"""``skydrift simulate``: fly a mission in the built-in simulator, optionally under attack.

Writes ``OUT/flight.tlog`` (MAVLink 2 as PX4 streams it), ``OUT/truth.csv.gz`` (ground truth,
reference, attack magnitude) and ``OUT/meta.json`` (with the attack's parameters and the drawn
airframe);  ``--attack`` takes any of ``skydrift.attacks.NAMES`` (comma-separated to combine),
``--param KEY=VALUE`` sets any parameter of it, ``--vehicle`` picks the airframe preset; with ``--udp udpout:HOST:PORT`` the packets
are also streamed live at ``--stream-speed`` x real time (0 = as fast as possible).  The flight is
computed first (it runs ~100x faster than real time) and written, then streamed.  Same seed ->
identical files.  Exit status 2 on unusable options.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from ..attacks import GYRO_RATE_RAD_S2, NAMES, ImuBiasDrift, TimingJitter, attack_class, build
from .choices import Airframe, Attack, Scenario, complete_attacks, values

EXIT_UNUSABLE = 2
_AXES = {"x": 0, "y": 1, "z": 2}
_BIAS, _JIT = ImuBiasDrift(), TimingJitter()  # the CLI's defaults are the library's


def build_attacks(
    attack: str, onset_s: float, sensor: str, axis: str, accel_rate: float, gyro_rate: float, cap: Optional[float],
    jitter_probability: float, jitter_probability_rate: float, jitter_max_probability: float,
    jitter_delay_min_ms: float, jitter_delay_max_ms: float, jitter_growth: float, jitter_max_delay_ms: float,
    jitter_distribution: str = "uniform", params: dict | None = None, profile: Optional[str] = None,
) -> list:
    """The attack objects for the CLI options (``attack``: none, a name of ``NAMES`` or a comma list).

    ``imu-bias`` and ``jitter`` take their dedicated options; every attack takes ``params``
    (``--param KEY=VALUE``: applied to each listed attack that has the parameter) and the onset;
    ``stealthy`` takes ``profile``.
    """
    kinds = [k.strip() for k in attack.split(",") if k.strip()]
    bad = [k for k in kinds if k != "none" and k not in NAMES]
    if bad:
        raise ValueError(f"unknown attack {bad[0]!r} (choose none, {', '.join(NAMES)}, or e.g. imu-bias,jitter)")
    params = dict(params or {})
    owners = {k: [n for n in kinds if n != "none" and k in attack_class(n).__dataclass_fields__] for k in params}
    for k, who in owners.items():
        if not who:
            attacks = [n for n in kinds if n != "none"]
            if not attacks:
                raise ValueError(f"--param {k}: --param sets an attack's parameter; choose an attack with --attack")
            raise ValueError(f"--param {k}: none of the attacks {', '.join(attacks)} has this parameter")
    out = []
    if "imu-bias" in kinds:
        if axis not in _AXES:
            raise ValueError(f"--axis must be x, y or z, got {axis!r}")
        if sensor not in ("accel", "gyro", "both"):
            raise ValueError(f"--sensor must be accel, gyro or both, got {sensor!r}")
        acc = [0.0, 0.0, 0.0]
        gyr = [0.0, 0.0, 0.0]
        if sensor in ("accel", "both"):
            acc[_AXES[axis]] = accel_rate
        if sensor in ("gyro", "both"):
            gyr[_AXES[axis]] = gyro_rate
        out.append(ImuBiasDrift(
            onset_s=onset_s, accel_rate_m_s3=tuple(acc), gyro_rate_rad_s2=tuple(gyr),
            accel_cap_m_s2=cap if sensor in ("accel", "both") else None,
            gyro_cap_rad_s=cap if sensor == "gyro" else None,
        ))
    if "jitter" in kinds:
        out.append(TimingJitter(
            onset_s=onset_s, probability=jitter_probability, probability_rate_per_s=jitter_probability_rate,
            max_probability=jitter_max_probability, delay_ms=(jitter_delay_min_ms, jitter_delay_max_ms),
            delay_growth_per_s=jitter_growth, max_delay_ms=jitter_max_delay_ms, distribution=jitter_distribution,
        ))
    for i, name in enumerate([k for k in kinds if k in ("imu-bias", "jitter")]):
        own = {k: v for k, v in params.items() if name in owners[k]}
        if own:
            out[i] = replace(out[i], **own)
    for name in kinds:
        if name in ("none", "imu-bias", "jitter"):
            continue
        own = {k: v for k, v in params.items() if name in owners[k]}
        if name == "gyro-bias":
            own.setdefault("gyro_rate_rad_s2", tuple(gyro_rate if i == _AXES.get(axis, -1) else 0.0 for i in range(3)))
        if name == "stealthy" and profile is not None:
            own.setdefault("profile", str(profile))
        out.append(build(name, onset_s=onset_s, **own))
    return out


def parse_params(items: list[str]) -> dict:
    """``KEY=VALUE`` strings -> dict; values are JSON (numbers, lists, null) or else plain strings."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--param expects KEY=VALUE, got {item!r}")
        try:
            v = json.loads(value)
        except json.JSONDecodeError:
            v = value
        out[key.strip()] = tuple(v) if isinstance(v, list) else v
    return out


def first_above(t_s: np.ndarray, x: np.ndarray, level: float, after_s: float) -> float | None:
    """First time >= ``after_s`` at which ``x`` exceeds ``level`` (None if never)."""
    idx = np.flatnonzero((t_s >= after_s) & (x > level))
    return float(t_s[idx[0]]) if idx.size else None


def summary_table(flight, paths: dict, n_packets: int) -> Table:
    """A short rich table describing the flight."""
    meta = flight.meta
    tr = flight.truth
    tab = Table(title="skydrift simulate", show_header=False, title_justify="left")
    tab.add_column("key", style="bold", no_wrap=True)
    tab.add_column("value", overflow="fold")  # file names are folded, never cut
    m = meta["mission"]
    tab.add_row("scenario", f"{meta['scenario']} (side {m['side_m']:g} m, speed {m['speed_m_s']:g} m/s, "
                            f"altitude {m['altitude_m']:g} m), seed {meta['seed']}")
    if meta["attack"]:
        def show(a: dict) -> str:
            keep = {k: v for k, v in a.items() if k not in ("kind", "onset_s") and v not in (None, 0.0, (0.0, 0.0, 0.0), [0.0, 0.0, 0.0])}
            return a["kind"] + " (" + ", ".join(f"{k}={v}" for k, v in keep.items()) + ")"

        desc = "; ".join(show(a) for a in meta["attack"])
        tab.add_row("attack", desc)
        tab.add_row("onset", f"{flight.onset_s:.1f} s")
    else:
        tab.add_row("attack", "none (nominal)")
    tab.add_row("telemetry", f"{len(flight.telemetry)} samples, {flight.duration_s:.1f} s at "
                             f"{meta['rates_hz']['telemetry']} Hz, {n_packets} MAVLink packets")
    err = tr.tracking_error_m
    tab.add_row("tracking error", f"mean {err.mean():.2f} m, max {err.max():.2f} m; max tilt {math.degrees(tr.tilt_rad.max()):.1f} deg")
    if flight.onset_s is not None:
        for level in (0.5, 1.0, 2.0):
            t = first_above(tr.t_s, err, level, flight.onset_s)
            tab.add_row(f"error > {level:g} m", "never" if t is None else f"at {t:.1f} s ({t - flight.onset_s:+.1f} s after onset)")
    c = meta["counters"]
    if c["n_delayed_updates"] or c["n_skipped_updates"]:
        tab.add_row("control updates", f"{c['n_delayed_updates']} delayed, {c['n_skipped_updates']} skipped")
    if c["estimator_resets"] or any(c["estimator_rejected"].values()):
        rej = ", ".join(f"{k} {v}" for k, v in c["estimator_rejected"].items() if v)
        tab.add_row("estimator", f"rejected: {rej or 'none'}; resets: {c['estimator_resets']}")
    for k, p in paths.items():
        tab.add_row(k, str(p))
    return tab


def register(app: typer.Typer) -> None:
    """Add the ``simulate`` subcommand to ``app``."""

    @app.command("simulate")
    def simulate_cmd(
        scenario: Scenario = typer.Option(Scenario.square, "--scenario", help="Mission."),
        attack: str = typer.Option("none", "--attack", metavar="[" + "|".join(values(Attack)) + "]", autocompletion=complete_attacks,
                                   help="Attack or fault of the registry, comma-separated to combine (e.g. imu-bias,jitter)."),
        vehicle: Airframe = typer.Option(Airframe.x500, "--vehicle", help="Airframe preset: x500 (with model mismatch) or x500-ideal."),
        param: list[str] = typer.Option([], "--param", help="Attack parameter KEY=VALUE (repeatable), e.g. motor=2, final_efficiency=0.5, rate_m_s=[0.2,0,0]."),
        profile: Optional[Path] = typer.Option(None, "--profile", help="stealthy: the vehicle profile the attacker's detector uses."),
        seed: int = typer.Option(0, "--seed", help="Seed of all randomness (same seed -> identical files)."),
        out: Path = typer.Option(Path("skydrift-out/sim"), "--out", "-o", help="Output directory."),
        duration: Optional[float] = typer.Option(None, "--duration", help="Mission duration (s); default per scenario, >= onset + 60 s under attack."),
        side: Optional[float] = typer.Option(None, "--side", help="Square side / line length (m)."),
        speed_m_s: Optional[float] = typer.Option(None, "--speed-m-s", help="Cruise speed (m/s)."),
        altitude: Optional[float] = typer.Option(None, "--altitude", help="Altitude (m above the start)."),
        yaw_deg: Optional[float] = typer.Option(None, "--yaw-deg", help="Constant heading (deg, 0 = north)."),
        onset: float = typer.Option(_BIAS.onset_s, "--onset", help="Attack onset (s after the mission start)."),
        sensor: str = typer.Option("accel", "--sensor", help="imu-bias: accel, gyro or both."),
        axis: str = typer.Option("x", "--axis", help="imu-bias: body axis x, y or z (FRD)."),
        accel_rate: float = typer.Option(_BIAS.accel_rate_m_s3[0], "--accel-rate", help="imu-bias: accelerometer ramp (m/s^2 per s)."),
        gyro_rate: float = typer.Option(GYRO_RATE_RAD_S2, "--gyro-rate", help="imu-bias: gyroscope ramp (rad/s per s)."),
        cap: Optional[float] = typer.Option(None, "--cap", help="imu-bias: cap of the bias norm (m/s^2 or rad/s)."),
        jitter_probability: float = typer.Option(_JIT.probability, "--jitter-prob", help="jitter: delay probability per control update at onset."),
        jitter_probability_rate: float = typer.Option(_JIT.probability_rate_per_s, "--jitter-prob-rate", help="jitter: growth of the probability (1/s)."),
        jitter_max_probability: float = typer.Option(_JIT.max_probability, "--jitter-max-prob", help="jitter: cap of the probability."),
        jitter_delay_min_ms: float = typer.Option(_JIT.delay_ms[0], "--jitter-delay-min", help="jitter: minimum delay at onset (ms)."),
        jitter_delay_max_ms: float = typer.Option(_JIT.delay_ms[1], "--jitter-delay-max", help="jitter: maximum delay at onset (ms)."),
        jitter_growth: float = typer.Option(_JIT.delay_growth_per_s, "--jitter-growth", help="jitter: relative growth of the delays (1/s)."),
        jitter_max_delay_ms: float = typer.Option(_JIT.max_delay_ms, "--jitter-max-delay", help="jitter: cap of one delay (ms)."),
        jitter_distribution: str = typer.Option(_JIT.distribution, "--jitter-dist", help="jitter: delay distribution, uniform or exponential."),
        wind_n: float = typer.Option(0.0, "--wind-n", help="Mean wind towards north (m/s)."),
        wind_e: float = typer.Option(0.0, "--wind-e", help="Mean wind towards east (m/s)."),
        turbulence: float = typer.Option(0.3, "--turbulence", help="Turbulence standard deviation (m/s); 0 = none."),
        gust: float = typer.Option(0.0, "--gust", help="Peak of random 1 - cos gusts (m/s); 0 = none."),
        udp: Optional[str] = typer.Option(None, "--udp", help="Also stream live to udpout:HOST:PORT."),
        stream_speed: float = typer.Option(1.0, "--stream-speed", help="Pace of the --udp stream: 1 = real time, 0 = as fast as possible (UDP: a slow receiver may then drop packets). Not the cruise speed (--speed-m-s)."),
        speed: Optional[float] = typer.Option(None, "--speed", hidden=True, help="Old name of --stream-speed."),
        no_progress: bool = typer.Option(False, "--no-progress", help="No progress bar."),
    ) -> None:
        """Simulate a flight (x500, PX4-like estimator and controller) and write tlog + truth + metadata."""
        # the simulator loads only for this command (the CLI imports every command module at start-up)
        from ..sim import SimConfig, VehicleParams, WindModel, simulate
        from ..sim.flight import write_meta_json, write_truth_csv
        from ..sim.mavlink_out import stream_udp, write_tlog

        console = Console(stderr=True)
        try:
            attacks = build_attacks(attack, onset, sensor, axis, accel_rate, gyro_rate, cap, jitter_probability,
                                    jitter_probability_rate, jitter_max_probability, jitter_delay_min_ms,
                                    jitter_delay_max_ms, jitter_growth, jitter_max_delay_ms, jitter_distribution,
                                    params=parse_params(param), profile=None if profile is None else str(profile))
            if seed < 0:
                raise ValueError(f"--seed must be >= 0, got {seed}")
            for name, v in (("--wind-n", wind_n), ("--wind-e", wind_e), ("--turbulence", turbulence), ("--gust", gust)):
                if not math.isfinite(v) or (name in ("--turbulence", "--gust") and v < 0):
                    raise ValueError(f"{name} must be a finite number{' >= 0' if name in ('--turbulence', '--gust') else ''}, got {v}")
            config = SimConfig(vehicle=VehicleParams.preset(vehicle), wind=WindModel(mean_ned_m_s=(wind_n, wind_e, 0.0), turbulence_m_s=turbulence, gust_m_s=gust))
            if udp is not None and not udp.startswith("udpout:"):
                raise ValueError(f"--udp expects udpout:HOST:PORT, got {udp!r}")
            if speed is not None:  # the old name, kept for scripts
                stream_speed = speed
            speed = stream_speed
            if not (math.isfinite(speed) and speed >= 0):
                raise ValueError(f"--stream-speed must be >= 0, got {speed}")
            params = {"side_m": side, "speed_m_s": speed_m_s, "altitude_m": altitude,
                      "yaw_rad": None if yaw_deg is None else math.radians(yaw_deg)}
            from ..sim.flight import attacked_mission  # see above: the simulator loads only for this command

            attacked_mission(scenario, attacks, duration, config, **params)  # validate before the work starts
        except (ValueError, TypeError, OSError) as exc:
            console.print(f"[red]error:[/red] {exc}")
            raise typer.Exit(EXIT_UNUSABLE)

        cols = (TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                TimeElapsedColumn(), TimeRemainingColumn())
        with Progress(*cols, console=console, transient=True, disable=no_progress) as prog:
            task = prog.add_task("simulating", total=1.0)
            flight = simulate(scenario, attack=attacks or None, seed=seed, duration_s=duration, config=config,
                              progress=lambda f: prog.update(task, completed=f), **params)
            try:
                out.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                console.print(f"[red]error:[/red] cannot create the output directory {out}: {exc}")
                raise typer.Exit(EXIT_UNUSABLE)
            paths = {"tlog": out / "flight.tlog", "truth": out / "truth.csv.gz", "meta": out / "meta.json"}
            packets = list(flight.mavlink_packets())
            # the files first: they exist even if a live stream is interrupted
            n = write_tlog(paths["tlog"], packets)
            write_truth_csv(flight, paths["truth"])
            write_meta_json(flight, paths["meta"], {k: p.name for k, p in paths.items()}, n)
            if udp:
                wtask = prog.add_task(f"streaming to {udp} at {speed:g}x" if speed else f"streaming to {udp}", total=n)
                count = [0]

                def tick(_ts: int, _pkt: bytes) -> None:
                    count[0] += 1
                    if count[0] % 200 == 0:
                        prog.update(wtask, completed=count[0])

                try:
                    stream_udp(packets, udp, speed=speed, on_packet=tick)
                except OSError as exc:
                    console.print(f"[red]error:[/red] cannot stream to {udp}: {exc}")
                    raise typer.Exit(EXIT_UNUSABLE)
                prog.update(wtask, completed=n)
        Console().print(summary_table(flight, paths, n))
