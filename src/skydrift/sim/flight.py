"""The closed loop: vehicle + sensors + estimator + controller + mission (+ attacks) -> a flight.

``simulate`` runs, per 250 Hz control cycle: one IMU sample (the mean specific force and
body rate of the last two 500 Hz physics steps, plus sensor errors and any IMU attack),
the estimator propagation and its GPS (10 Hz) / baro (50 Hz) / heading (10 Hz) corrections,
the controller on the estimate (subject to any timing attack), two physics steps.  Every
fifth cycle (50 Hz) a telemetry frame is recorded: estimated state, setpoints, motor
outputs, as PX4 streams them over MAVLink, together with the true state.

The flight starts airborne in trimmed hover at the first point of the mission, with the
estimator aligned (biases known as after a ground alignment), and runs ``warmup_s``
before the mission and the telemetry start (``t_s = 0``).  Time is counted in integer
microseconds so that files are identical for identical seeds.

The loop runs in the interpreter and calls, per cycle, the compiled estimator propagation,
controller and physics steps (``skydrift.sim.jit``) on the state arrays of the vehicle,
estimator and controller objects; schedules are read from Python lists.
"""

from __future__ import annotations

import gzip
import io
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
from numpy.typing import NDArray

from .. import __version__, frames
from ..attacks import as_attack_list
from ..frames import GRAVITY_M_S2
from ..samples import SampleArrays
from ..samples import Sample
from .controller import C_MOTORS, C_Q_SP, C_RATE_SP, C_THRUST_SP, CascadeController, ControllerParams, update_kernel
from .estimator import (
    RATIO_NAMES, S_BAX, S_BAZ, S_BGX, S_BGZ, S_NRESETS, S_PX, S_QZ, S_RATIO, S_WX, S_WZ, ComplementaryEstimator,
    EstimatorParams, flags_of, fuse_baro_state, fuse_gps_state, fuse_heading_state, predict_kernel,
)
from .mavlink_out import SCALED_IMU_ACCEL_M_S2, SCALED_IMU_GYRO_RAD_S, MavlinkFrames, iter_packets, scaled_imu_counts, write_tlog
from .missions import Mission
from .sensors import SensorErrors, SensorParams
from .vehicle import (
    PRESETS, X_CURRENT, X_EFF, X_PX, X_PZ, X_QW, X_QZ, X_ROT, X_VOLTAGE, X_VZ, Quadrotor, VehicleParams, advance_kernel,
)
from .wind import WindModel

FORMAT_VERSION = 1


@dataclass(frozen=True)
class SimConfig:
    """Rates, models and settings of a simulation (all defaults = the documented simulator).

    Attributes
    ----------
    physics_rate_hz, control_rate_hz, telemetry_rate_hz, status_rate_hz : int
        Integration (500), IMU/estimator/controller (250), MAVLink state/control (50) and
        ESTIMATOR_STATUS (10) rates (Hz); each must divide the one before.
    gps_rate_hz, baro_rate_hz, heading_rate_hz : int
        Aiding sensor rates (Hz), dividing ``control_rate_hz``.
    warmup_s : float
        Simulated hover before the mission and telemetry start (s).
    attack_tail_s : float
        When ``duration_s`` is not given and an attack is, the flight lasts at least
        ``onset + attack_tail_s`` (s).
    boot_time_s : float
        Vehicle clock (time since boot) at the start of the warm-up (s).
    telemetry_latency_ms, telemetry_latency_max_ms : float
        Scheduling latency of the telemetry: each frame leaves an exponentially distributed time
        (this mean, capped at the max; ms) after it is due, and is stamped when it leaves; its
        content is the state at the due tick.  PX4 SITL without lockstep (``../shared/data/px4sitl``
        README: ATTITUDE ``time_boot_ms`` interval std ~2 ms in nominal flight) gives the default
        1.4 ms: the difference of two such latencies has a standard deviation of sqrt(2) x 1.4 ms.
        0 sends every frame on time (as PX4's lockstep SITL nearly does).  The first frame always
        leaves on time: it is the telemetry's t = 0, the mission's t = 0.
    epoch_unix_s : float
        UNIX time of boot for seed 0; seed ``n`` boots ``n`` hours later (packet timestamps).
    vehicle, sensors, estimator, controller, wind :
        Parameter sets of each part; ``vehicle`` is the nominal airframe (``VehicleParams.preset``),
        each flight draws its own from it with the seed.
    """

    physics_rate_hz: int = 500
    control_rate_hz: int = 250
    telemetry_rate_hz: int = 50
    status_rate_hz: int = 10
    gps_rate_hz: int = 10
    baro_rate_hz: int = 50
    heading_rate_hz: int = 10
    warmup_s: float = 2.0
    attack_tail_s: float = 60.0
    boot_time_s: float = 10.0
    telemetry_latency_ms: float = 1.4
    telemetry_latency_max_ms: float = 8.0
    epoch_unix_s: float = 1_780_000_000.0
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    wind: WindModel = field(default_factory=WindModel)

    def check(self) -> None:
        """Raise ``ValueError`` if the rates do not divide each other."""
        pairs = [
            ("physics_rate_hz", "control_rate_hz"), ("control_rate_hz", "telemetry_rate_hz"),
            ("telemetry_rate_hz", "status_rate_hz"), ("control_rate_hz", "gps_rate_hz"),
            ("control_rate_hz", "baro_rate_hz"), ("control_rate_hz", "heading_rate_hz"),
        ]
        for a, b in pairs:
            va, vb = getattr(self, a), getattr(self, b)
            if vb <= 0 or va % vb:
                raise ValueError(f"{b}={vb} must be a positive divisor of {a}={va}")
        if 1_000_000 % self.control_rate_hz:
            raise ValueError("control_rate_hz must divide 1e6 (integer microsecond ticks)")
        period_ms = 1000.0 / self.telemetry_rate_hz
        if not (0.0 <= self.telemetry_latency_ms and 0.0 <= self.telemetry_latency_max_ms < period_ms):
            raise ValueError(f"telemetry_latency_ms must be >= 0 and telemetry_latency_max_ms within 0..{period_ms:g} ms "
                             f"(one frame period), got {self.telemetry_latency_ms} / {self.telemetry_latency_max_ms}")

    def to_dict(self) -> dict:
        """Plain-JSON settings."""
        out = {}
        for k in self.__dataclass_fields__:
            v = getattr(self, k)
            out[k] = v.to_dict() if hasattr(v, "to_dict") else v
        return out


@dataclass(frozen=True)
class Truth:
    """Ground truth at the telemetry rate (same ``t_s`` as ``SimulatedFlight.telemetry``).

    Attributes
    ----------
    t_s : (N,) s since the first telemetry frame
    pos_ned_m, vel_ned_m_s : (N, 3) true position (m) and velocity (m/s), NED
    q_nb : (N, 4) true attitude body(FRD)->NED
    omega_frd_rad_s : (N, 3) true body rate (rad/s)
    ref_pos_ned_m, ref_vel_ned_m_s : (N, 3) mission reference (m, m/s)
    tracking_error_m : (N,) |true position - reference| (m)
    tilt_rad : (N,) angle between body z and NED down (rad)
    accel_bias_frd_m_s2, gyro_bias_frd_rad_s : (N, 3) true sensor bias *without* the attack
    attack_accel_frd_m_s2, attack_gyro_frd_rad_s : (N, 3) bias injected by the attack
    est_accel_bias_frd_m_s2, est_gyro_bias_frd_rad_s : (N, 3) the estimator's bias estimates
    rotor_speed_rad_s : (N, 4) true rotor speeds
    battery_voltage_v, battery_current_a : (N,) battery terminal voltage (V) and current (A)
    """

    t_s: NDArray[np.float64]
    pos_ned_m: NDArray[np.float64]
    vel_ned_m_s: NDArray[np.float64]
    q_nb: NDArray[np.float64]
    omega_frd_rad_s: NDArray[np.float64]
    ref_pos_ned_m: NDArray[np.float64]
    ref_vel_ned_m_s: NDArray[np.float64]
    tracking_error_m: NDArray[np.float64]
    tilt_rad: NDArray[np.float64]
    accel_bias_frd_m_s2: NDArray[np.float64]
    gyro_bias_frd_rad_s: NDArray[np.float64]
    attack_accel_frd_m_s2: NDArray[np.float64]
    attack_gyro_frd_rad_s: NDArray[np.float64]
    est_accel_bias_frd_m_s2: NDArray[np.float64]
    est_gyro_bias_frd_rad_s: NDArray[np.float64]
    rotor_speed_rad_s: NDArray[np.float64]
    battery_voltage_v: NDArray[np.float64]
    battery_current_a: NDArray[np.float64]

    CSV_COLUMNS = (
        ("t_s", 1), ("pos_ned_m", 3), ("vel_ned_m_s", 3), ("q_nb", 4), ("omega_frd_rad_s", 3),
        ("ref_pos_ned_m", 3), ("ref_vel_ned_m_s", 3), ("tracking_error_m", 1), ("tilt_rad", 1),
        ("accel_bias_frd_m_s2", 3), ("gyro_bias_frd_rad_s", 3), ("attack_accel_frd_m_s2", 3),
        ("attack_gyro_frd_rad_s", 3), ("est_accel_bias_frd_m_s2", 3), ("est_gyro_bias_frd_rad_s", 3),
        ("rotor_speed_rad_s", 4), ("battery_voltage_v", 1), ("battery_current_a", 1),
    )


@dataclass(frozen=True)
class SimulatedFlight:
    """Result of ``simulate``: telemetry as a ground station decodes it, ground truth, metadata.

    Attributes
    ----------
    telemetry : SampleArrays
        50 Hz, exactly the values that decoding ``flight.tlog`` gives (float32 MAVLink fields,
        ``t_boot_s = time_boot_ms * 0.001``, ``t_s`` from the packet timestamps, the quaternion
        normalized, motors ``(actuator - 1000) * 0.001``), bit for bit what
        ``skydrift.telemetry.tlog.read_tlog`` returns for the same cycles.
    truth : Truth
        Ground truth at the same instants.
    estimator_t_s : (M,) s
        Times of the ESTIMATOR_STATUS messages (10 Hz, telemetry clock).
    estimator_test_ratios : (M, 6)
        Innovation test ratios ``estimator_ratio_names`` (vel, pos_horiz, pos_vert, mag, hagl, tas),
        as in ESTIMATOR_STATUS.
    attack_magnitude : (N,)
        Attack magnitude at the telemetry instants (0 before onset; units in ``meta``).
    onset_s : float or None
        Attack onset (telemetry ``t_s``), None for a nominal flight.
    meta : dict
        Seed, scenario and parameters, attacks and parameters, onset, version, counters, the
        drawn airframe.
    mavlink : MavlinkFrames
        The per-cycle values the MAVLink writer sends (``skydrift.sim.mavlink_out``).
    """

    telemetry: SampleArrays
    truth: Truth
    estimator_t_s: NDArray[np.float64]
    estimator_test_ratios: NDArray[np.float64]
    attack_magnitude: NDArray[np.float64]
    onset_s: float | None
    meta: dict
    mavlink: MavlinkFrames | None = field(repr=False, default=None)

    estimator_ratio_names = RATIO_NAMES

    @property
    def duration_s(self) -> float:
        """Telemetry duration (s)."""
        return self.telemetry.duration_s

    def mavlink_packets(self) -> Iterator[tuple[int, bytes]]:
        """MAVLink 2 packets (sysid 1, compid 1) in send order as (unix_time_us, bytes)."""
        if self.mavlink is None:
            raise ValueError("this flight carries no MAVLink source data (was it built by simulate()?)")
        return iter_packets(self.mavlink)

    def write(self, out_dir: str | Path, compress_truth: bool = True) -> dict[str, Path]:
        """Write ``flight.tlog``, ``truth.csv.gz`` (or ``.csv``) and ``meta.json`` into ``out_dir``."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = {"tlog": out / "flight.tlog", "truth": out / ("truth.csv.gz" if compress_truth else "truth.csv"),
                 "meta": out / "meta.json"}
        n = write_tlog(paths["tlog"], self.mavlink_packets())
        write_truth_csv(self, paths["truth"])
        write_meta_json(self, paths["meta"], {k: p.name for k, p in paths.items()}, n)
        return paths


def write_meta_json(flight: SimulatedFlight, path: str | Path, files: dict[str, str], n_packets: int) -> None:
    """``flight.meta`` plus the file names and packet count, as sorted JSON."""
    meta = dict(flight.meta)
    meta["files"] = dict(files)
    meta["n_packets"] = int(n_packets)
    Path(path).write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")


def write_truth_csv(flight: SimulatedFlight, path: str | Path) -> None:
    """Ground truth + attack magnitude as CSV (gzip if the name ends in .gz), deterministic bytes."""

    tr = flight.truth
    names, cols = [], []
    for name, k in Truth.CSV_COLUMNS:
        a = np.asarray(getattr(tr, name), dtype=float).reshape(len(tr.t_s), -1)
        names += [name] if k == 1 else [f"{name}_{i}" for i in range(k)]
        cols.append(a)
    names.append("attack_magnitude")
    cols.append(flight.attack_magnitude[:, None])
    data = np.concatenate(cols, axis=1)
    buf = io.StringIO()
    buf.write(",".join(names) + "\n")
    np.savetxt(buf, data, delimiter=",", fmt="%.9g")
    raw = buf.getvalue().encode()
    path = Path(path)
    if path.suffix == ".gz":
        # mtime=0: identical bytes for identical flights
        with open(path, "wb") as fh, gzip.GzipFile(filename="", mode="wb", fileobj=fh, mtime=0) as gz:
            gz.write(raw)
    else:
        path.write_bytes(raw)


def _rng_streams(seed: int | np.random.Generator) -> dict[str, np.random.Generator]:
    """Independent generators per part, so an attack never changes the sensor noise of a seed."""
    if isinstance(seed, np.random.Generator):
        children = seed.spawn(5)
    else:  # (spawned children are numbered: a stream added at the end leaves the others as they were)
        children = [np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(5)]
    return dict(zip(("sensors", "wind", "attack", "vehicle", "schedule"), children))


def warm_up() -> None:
    """Compile every per-step kernel of the simulator in this process (or load it from numba's cache).

    Flies 0.5 s of a hover, which runs each kernel at least once.  Worker processes forked after
    it inherit the machine code instead of each compiling it: on a cold cache on the project's
    2-core machine, two workers compiling at once took about 12 s each, against about 6 s for
    one compile in one process.  Costs about 0.4 s when the cache is warm.
    """
    simulate("hover", seed=0, duration_s=0.5)


def attacked_mission(scenario: str, attacks: list, duration_s: float | None, cfg: SimConfig | None = None,
                     **mission_params: Any) -> Mission:
    """The mission ``simulate`` flies: without a ``duration_s``, long enough for ``cfg.attack_tail_s``
    after the first onset.  ``ValueError`` for an attack that starts before the mission (onset < 0)
    or at or after its end (it would never act, and the flight would be written as attacked)."""
    cfg = cfg or SimConfig()
    mission = Mission.create(scenario, duration_s=duration_s, **mission_params)
    if duration_s is None and attacks:
        onset = min(a.onset_s for a in attacks)
        mission = replace(mission, duration_s=max(mission.duration_s, onset + cfg.attack_tail_s))
    for a in attacks:
        onset = float(a.onset_s)
        if not onset >= 0.0:
            raise ValueError(f"{type(a).__name__}: the onset must be >= 0 s (after the mission start), got {onset:g}")
        if onset >= mission.duration_s:
            raise ValueError(f"{type(a).__name__} starts at {onset:g} s, at or after the end of the {mission.duration_s:g} s "
                             "mission: it would never act (give a --duration beyond the onset)")
    return mission


def simulate(
    scenario: str = "square",
    attack=None,
    seed: int | np.random.Generator = 0,
    duration_s: float | None = None,
    *,
    config: SimConfig | None = None,
    progress: Callable[[float], None] | None = None,
    **mission_params,
) -> SimulatedFlight:
    """Fly one mission in closed loop and return telemetry, ground truth and metadata.

    Parameters
    ----------
    scenario : {"hover", "slow", "square", "aggressive"}
        Mission (see ``skydrift.sim.missions``).
    attack : ImuBiasDrift, TimingJitter, a list of them, or None
        Degradation attack(s); None = nominal flight.
    seed : int or numpy.random.Generator
        All randomness (sensor noise, wind, attack draws) comes from it.
    duration_s : float, optional
        Mission/telemetry duration (s); default: the scenario's, extended to
        ``onset + config.attack_tail_s`` under attack.
    config : SimConfig, optional
        Rates and model parameters.
    progress : callable, optional
        Called now and then with the fraction done (0..1).
    **mission_params
        ``side_m``, ``speed_m_s``, ``altitude_m``, ``accel_m_s2``, ``yaw_rad``.

    Returns
    -------
    SimulatedFlight
    """
    cfg = config or SimConfig()
    cfg.check()
    attacks = as_attack_list(attack)
    mission = attacked_mission(scenario, attacks, duration_s, cfg, **mission_params)
    rngs = _rng_streams(seed)

    n_sub = cfg.physics_rate_hz // cfg.control_rate_hz
    tick_us = 1_000_000 // cfg.control_rate_hz
    dt_c = tick_us * 1e-6
    dt_p = dt_c / n_sub
    dt_p_us = tick_us // n_sub  # physics step (µs): the grid on which a late frame leaves
    telem_every = cfg.control_rate_hz // cfg.telemetry_rate_hz
    status_every = telem_every * (cfg.telemetry_rate_hz // cfg.status_rate_hz)
    gps_every = cfg.control_rate_hz // cfg.gps_rate_hz
    baro_every = cfg.control_rate_hz // cfg.baro_rate_hz
    head_every = cfg.control_rate_hz // cfg.heading_rate_hz
    n_warm = int(round(cfg.warmup_s / dt_c / telem_every)) * telem_every
    n_mission = int(round(mission.duration_s / dt_c / telem_every)) * telem_every + 1
    n_ticks = n_warm + n_mission
    t_tick = (np.arange(n_ticks) - n_warm) * dt_c  # mission time of each control tick

    ref = mission.reference(t_tick)

    sp = cfg.sensors
    errs = SensorErrors.draw(
        sp, rngs["sensors"], n_ticks, dt_c, n_ticks // gps_every + 1, gps_every * dt_c,
        n_ticks // baro_every + 1, baro_every * dt_c, n_ticks // head_every + 1,
    )
    wind = cfg.wind.sample(n_ticks * n_sub, dt_p, rngs["wind"])

    # attacks and faults: every schedule drawn before the loop, as arrays for the compiled loop
    atk_acc = np.zeros((n_ticks, 3))
    atk_gyr = np.zeros((n_ticks, 3))
    scale = np.zeros((n_ticks, 3))
    eff = np.ones((n_ticks, 4))
    delays = np.zeros(n_ticks)
    vib_amp = np.zeros(n_ticks)
    vib_motor = 0
    has_jitter = has_scale = has_eff = has_vib = False
    runtimes = []
    gps_t = np.arange(errs.gps_pos_add.shape[0]) * gps_every * dt_c + t_tick[0]
    gps_pos_err, gps_vel_err = errs.gps_pos_add.copy(), errs.gps_vel_add.copy()
    for a in attacks:
        if (x := a.accel_bias(t_tick)) is not None:
            atk_acc += x
        if (x := a.gyro_bias(t_tick)) is not None:
            atk_gyr += x
        if (x := a.accel_scale(t_tick)) is not None:
            scale += x
            has_scale = True
        if (x := a.motor_efficiency(t_tick)) is not None:
            eff *= x
            has_eff = True
        if (x := a.vibration(t_tick)) is not None:
            vib_motor, amp = x
            vib_amp = np.maximum(vib_amp, amp)
            has_vib = True
        if (x := a.gnss_offset(gps_t)) is not None:
            gps_pos_err += x[0]
            gps_vel_err += x[1]
        if (x := a.draw_delays_s(t_tick, rngs["attack"])) is not None:
            delays = np.maximum(delays, x)
            has_jitter = True
        if (x := a.runtime()) is not None:
            runtimes.append(x)
    f64 = np.float64
    # per-step lists only for the schedules the loop reads (a list of a whole flight is not free);
    # Python lists, because the loop runs in the interpreter and indexes them every step
    acc_add = (errs.imu_accel_add + atk_acc).tolist()
    gyr_add = (errs.imu_gyro_add + atk_gyr).tolist()
    scale_l = (1.0 + scale).tolist() if has_scale else []
    eff_l = eff.tolist() if has_eff else []
    vib_l = vib_amp.tolist() if has_vib else []
    delay_steps = np.rint(delays / dt_p).astype(np.int64).tolist() if has_jitter else []
    # the telemetry's scheduling latency, one draw per frame (µs; SimConfig.telemetry_latency_ms)
    n_frames = (n_ticks - n_warm + telem_every - 1) // telem_every
    lat = rngs["schedule"].exponential(max(cfg.telemetry_latency_ms, 0.0) * 1e3, n_frames) if cfg.telemetry_latency_ms > 0 else np.zeros(n_frames)
    latency_us = np.rint(np.minimum(lat, cfg.telemetry_latency_max_ms * 1e3)).astype(np.int64)
    latency_us[:1] = 0  # the first frame defines the telemetry clock's zero: the mission's t = 0
    latency_us = latency_us.tolist()
    live_acc = [0.0, 0.0, 0.0]  # closed-loop attackers' bias, updated at each telemetry frame
    live_gyr = [0.0, 0.0, 0.0]
    live_mag = np.zeros(n_ticks)
    # arrays for the compiled steps (one dtype and layout: one compiled version each)
    ref_pos, ref_vel, ref_acc = (np.ascontiguousarray(a, dtype=f64) for a in (ref.pos_ned_m, ref.vel_ned_m_s, ref.acc_ned_m_s2))
    ref_yaw = np.ascontiguousarray(ref.yaw_rad, dtype=f64)
    wind = np.ascontiguousarray(wind, dtype=f64)

    # the airframe of this seed (the controller keeps the nominal one), in hover at the start point,
    # controller trimmed as after a converged hover, estimator aligned
    start = mission.start_ned_m
    airframe = cfg.vehicle.draw(rngs["vehicle"])
    veh = Quadrotor.hovering(airframe, pos_ned_m=start, yaw_rad=mission.yaw_rad)
    est = ComplementaryEstimator(cfg.estimator)
    est.reset(
        pos_ned_m=start, q_nb=(veh.qw, veh.qx, veh.qy, veh.qz),
        gyro_bias_frd_rad_s=tuple(errs.gyro_bias_frd_rad_s[0]), accel_bias_frd_m_s2=tuple(errs.accel_bias_frd_m_s2[0]),
    )
    est.set_imu_period(dt_c)
    ctrl = CascadeController(cfg.controller, cfg.vehicle, dt_s=dt_c)
    ctrl.trim(veh.hover_outputs())
    motors = ctrl.motors
    pending = None
    apply_at = -1
    busy_until = -1
    n_delayed = 0
    n_skipped = 0
    # telemetry under the timing attack: a frame due while the hog holds the CPU leaves when it frees it
    last_pub_ms = -1  # time_boot_ms of the last frame sent
    n_late = 0
    n_dropped = 0

    # the state arrays the steps update in place (vehicle, estimator, controller)
    vs, vk, vlag = veh.x, veh.k, veh.motor_lag_factors(dt_p)
    es, ep = est.s, est.p
    cs, cg = ctrl.c, ctrl.g
    gps_pos_add, gps_vel_add = gps_pos_err.tolist(), gps_vel_err.tolist()
    baro_add, head_add = errs.baro_add.tolist(), errs.heading_add.tolist()
    w_hover2 = (airframe.mass_kg * GRAVITY_M_S2 / (4.0 * airframe.motor_constant_n_s2)) or 1.0
    vib_phase = 0.0
    frames_rows: list[list[float]] = []
    status_rows: list[list[float]] = []
    status_resets = float("nan")
    baro_alt = -start[2]
    fsx, fsy, fsz = 0.0, 0.0, -GRAVITY_M_S2 * n_sub
    wsx = wsy = wsz = 0.0
    k = 0
    prog_every = max(1, n_ticks // 100)
    boot0_ms_us = int(round(cfg.boot_time_s * 1e6))
    m0 = C_MOTORS
    for j in range(n_ticks):
        # -- IMU sample of the last control interval (mean of the physics steps) + errors/attacks
        aa = acc_add[j]
        ga = gyr_add[j]
        fx, fy, fz = fsx / n_sub, fsy / n_sub, fsz / n_sub
        if has_scale:
            sc = scale_l[j]
            fx, fy, fz = fx * sc[0], fy * sc[1], fz * sc[2]
        gx, gy, gz = wsx / n_sub + ga[0], wsy / n_sub + ga[1], wsz / n_sub + ga[2]
        ax, ay, az = fx + aa[0], fy + aa[1], fz + aa[2]
        if has_vib:
            # rotor imbalance: a force turning with the rotor, sampled by the IMU (aliased)
            wr = float(vs[X_ROT + vib_motor])
            vib_phase = (vib_phase + wr * dt_c) % (2.0 * math.pi)
            va = vib_l[j] * wr * wr / w_hover2
            ax += va * math.cos(vib_phase)
            ay += va * math.sin(vib_phase)
        if runtimes:
            ax, ay, az = ax + live_acc[0], ay + live_acc[1], az + live_acc[2]
            gx, gy, gz = gx + live_gyr[0], gy + live_gyr[1], gz + live_gyr[2]
        predict_kernel(es, ep, gx, gy, gz, ax, ay, az, dt_c)
        if j % gps_every == 0:
            g = j // gps_every
            pe, ve = gps_pos_add[g], gps_vel_add[g]
            px, py, pz, vx, vy, vz = vs[X_PX:X_VZ + 1].tolist()
            fuse_gps_state(es, ep, px + pe[0], py + pe[1], pz + pe[2], vx + ve[0], vy + ve[1], vz + ve[2], gps_every * dt_c)
        if j % baro_every == 0:
            baro_alt = -float(vs[X_PZ]) + baro_add[j // baro_every]
            fuse_baro_state(es, ep, baro_alt, baro_every * dt_c)
        if j % head_every == 0:
            qw, qx, qy, qz = vs[X_QW:X_QZ + 1].tolist()
            yaw_true = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
            fuse_heading_state(es, ep, yaw_true + head_add[j // head_every], head_every * dt_c)
        # -- control update (possibly delayed by the timing attack)
        if apply_at >= 0 and k >= apply_at:  # a delayed output due now reaches the motors first
            motors = pending
            apply_at = -1
        if not has_jitter:
            update_kernel(cs, cg, es, ref_pos, ref_vel, ref_acc, ref_yaw, j)
            motors = cs[m0:m0 + 4].tolist()
        elif k < busy_until:
            n_skipped += 1
        else:
            update_kernel(cs, cg, es, ref_pos, ref_vel, ref_acc, ref_yaw, j)
            d = delay_steps[j]
            if d > 0:
                pending = cs[m0:m0 + 4].tolist()
                apply_at = k + d
                busy_until = k + d
                n_delayed += 1
            else:
                motors = cs[m0:m0 + 4].tolist()
        # -- telemetry frame (50 Hz), after the control update, before the physics step.  Under the timing
        # attack the hog blocks the whole flight software, telemetry included (as in PX4 without
        # lockstep): a frame due while it holds the CPU leaves when it frees it, stamped then; one that
        # would leave with or before the previous frame is not sent (its stream's next message carries on)
        due = j >= n_warm and (j - n_warm) % telem_every == 0
        if due:
            blocked = has_jitter and k < busy_until
            pub_us = (busy_until if blocked else k) * dt_p_us + latency_us[(j - n_warm) // telem_every]
            pub_ms = (boot0_ms_us + pub_us) // 1000
            if pub_ms <= last_pub_ms:  # time_boot_ms would not advance
                n_dropped += 1
                due = False
        if due:
            last_pub_ms = pub_ms
            n_late += blocked
            flags = flags_of(es, ep)
            row = [
                j, *es[S_PX:S_QZ + 1].tolist(), *es[S_WX:S_WZ + 1].tolist(), float(cs[C_THRUST_SP]),
                *cs[C_RATE_SP:C_Q_SP + 4].tolist(), *motors,
                *vs[X_PX:X_ROT + 4].tolist(), ax, ay, az, baro_alt, *es[S_BAX:S_BAZ + 1].tolist(),
                *es[S_BGX:S_BGZ + 1].tolist(), gx, gy, gz, int(es[S_NRESETS]), flags, float(vs[X_VOLTAGE]), float(vs[X_CURRENT]),
                pub_us - k * dt_p_us,
            ]
            frames_rows.append(row)
            if (j - n_warm) % status_every == 0:
                status_rows.append([j, *es[S_RATIO:S_RATIO + len(RATIO_NAMES)].tolist(), flags])
                status_resets = int(es[S_NRESETS])
            if runtimes:
                smp = _frame_sample(row, float(t_tick[j]) + row[60] * 1e-6, boot0_ms_us, tick_us, telem_every, len(frames_rows) == 1,
                                    status_rows[-1][7], status_resets)
                for rt in runtimes:
                    rt.observe(smp)
                live_acc = [sum(rt.accel_bias[i] for rt in runtimes) for i in range(3)]
                live_gyr = [sum(rt.gyro_bias[i] for rt in runtimes) for i in range(3)]
        if runtimes:  # what the closed-loop attackers injected, for the ground truth
            live_mag[j] = sum(rt.magnitude for rt in runtimes)
            atk_acc[j] += live_acc
            atk_gyr[j] += live_gyr
        # -- physics (a delayed output may reach the motors between two physics steps)
        if has_eff:
            vs[X_EFF:X_EFF + 4] = eff_l[j]
        if apply_at < 0 or apply_at >= k + n_sub:
            fsx, fsy, fsz, wsx, wsy, wsz = advance_kernel(vs, vk, vlag, *motors, dt_p, wind, k, n_sub)
        else:
            m1 = apply_at - k
            fsx, fsy, fsz, wsx, wsy, wsz = advance_kernel(vs, vk, vlag, *motors, dt_p, wind, k, m1)
            motors = pending
            apply_at = -1
            f2 = advance_kernel(vs, vk, vlag, *motors, dt_p, wind, k + m1, n_sub - m1)
            fsx, fsy, fsz = fsx + f2[0], fsy + f2[1], fsz + f2[2]
            wsx, wsy, wsz = wsx + f2[3], wsy + f2[4], wsz + f2[5]
        k += n_sub
        if progress is not None and j % prog_every == 0:
            progress(j / n_ticks)
    if progress is not None:
        progress(1.0)

    counters = {"n_delayed_updates": n_delayed, "n_skipped_updates": n_skipped,
                "n_late_frames": n_late, "n_dropped_frames": n_dropped,
                "estimator_rejected": dict(est.n_rejected), "estimator_resets": est.n_resets}
    if runtimes:
        counters["closed_loop_attackers"] = [rt.summary() for rt in runtimes]
    return _assemble(cfg, airframe, mission, attacks, seed, np.asarray(frames_rows), np.asarray(status_rows), errs,
                     atk_acc, atk_gyr, live_mag if runtimes else None, t_tick, tick_us, n_warm, counters)


def _frame_sample(row: list[float], t_s: float, boot0_us: int, tick_us: int, telem_every: int, first: bool,
                  flags: float, resets: float = float("nan")) -> Sample:
    """The telemetry sample of one frame row as a ground station decodes it (float32 fields, ms clock,
    the SCALED_IMU reading in its integer units, the last ESTIMATOR_STATUS flags and reset count)."""
    f32 = np.float32
    t_boot = ((boot0_us + int(row[0]) * tick_us + int(row[60])) // 1000) * 0.001
    acc_mg, gyr_mrad = scaled_imu_counts(np.asarray([row[43:46]]), np.asarray([row[53:56]]))
    q = np.array(row[7:11], dtype=f32).astype(float)
    q = q / (np.sqrt((q * q).sum()) * (1.0 if q[0] >= 0 else -1.0))
    motors = np.clip((np.array(pwm_from_output(np.asarray(row[22:26])), dtype=f32).astype(float) - 1000.0) * 0.001, 0.0, 1.0)
    return Sample(
        t_s=t_s, pos_ned_m=np.array(row[1:4], dtype=f32).astype(float), vel_ned_m_s=np.array(row[4:7], dtype=f32).astype(float),
        q_nb=q, omega_frd_rad_s=np.array(row[11:14], dtype=f32).astype(float), thrust=float(f32(row[14])),
        dt_s=float("nan") if first else tick_us * telem_every * 1e-6, t_boot_s=t_boot, motors=motors,
        rate_sp_frd_rad_s=np.array(row[15:18], dtype=f32).astype(float), est_flags=int(flags),
        accel_frd_m_s2=acc_mg[0] * SCALED_IMU_ACCEL_M_S2, gyro_frd_rad_s=gyr_mrad[0] * SCALED_IMU_GYRO_RAD_S,
        imu_t_boot_s=t_boot, est_reset_count=float(resets),
    )


def _f32(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Round as a MAVLink float field does."""
    return np.asarray(a, dtype=np.float64).astype(np.float32).astype(np.float64)


def _t_since_first_packet(unix_us: NDArray[np.int64], first_unix_us: int) -> NDArray[np.float64]:
    """Seconds since the first packet, with a ground station's float arithmetic (``us * 1e-6`` each)."""
    return np.asarray(unix_us, dtype=np.int64) * 1e-6 - int(first_unix_us) * 1e-6


def _decoded_quaternion(q32: NDArray[np.float64]) -> NDArray[np.float64]:
    """ATTITUDE_QUATERNION as the reader turns it into ``q_nb``: normalized, scalar part >= 0."""
    w, x, y, z = q32[:, 0], q32[:, 1], q32[:, 2], q32[:, 3]
    n = np.sqrt(w * w + x * x + y * y + z * z)
    n = np.where(w < 0.0, -n, n)
    return q32 / n[:, None]


EPOCH_SEED_PERIOD = 50_000
"""Seeds share telemetry epochs modulo this (about 5.7 years of hours)."""


def pwm_from_output(u: NDArray[np.float64]) -> NDArray[np.float64]:
    """PX4 actuator output value (PWM-like, 1000..2000 us) of a normalized motor output."""
    return 1000.0 + 1000.0 * np.clip(u, 0.0, 1.0)


def _assemble(cfg, airframe, mission, attacks, seed, rows, status, errs, atk_acc, atk_gyr, live_mag, t_tick, tick_us,
              n_warm, counters):
    j = rows[:, 0].astype(np.int64)
    boot_us = int(round(cfg.boot_time_s * 1e6)) + j * tick_us + rows[:, 60].astype(np.int64)  # + late publication
    boot_ms = boot_us // 1000
    seed_val = int(seed) if not isinstance(seed, np.random.Generator) else None
    # one wall-clock hour per seed keeps recordings of different seeds apart in time; the
    # modulo keeps the epoch a plausible date (and the timestamps in range) for any seed
    epoch_us = int(round((cfg.epoch_unix_s + 3600.0 * ((seed_val or 0) % EPOCH_SEED_PERIOD)) * 1e6))
    t_s = _t_since_first_packet(epoch_us + boot_us, epoch_us + boot_us[0])
    est_pos, est_vel, est_q, est_w = rows[:, 1:4], rows[:, 4:7], rows[:, 7:11], rows[:, 11:14]
    thrust, rate_sp, q_sp, motors = rows[:, 14], rows[:, 15:18], rows[:, 18:22], rows[:, 22:26]
    tr_pos, tr_vel, tr_q, tr_w, rot = rows[:, 26:29], rows[:, 29:32], rows[:, 32:36], rows[:, 36:39], rows[:, 39:43]
    imu_acc, baro_alt = rows[:, 43:46], rows[:, 46]
    est_ba, est_bg = rows[:, 47:50], rows[:, 50:53]
    imu_gyr = rows[:, 53:56]
    reset_count = rows[:, 56].astype(np.int64)
    voltage, current = rows[:, 58], rows[:, 59]
    act = _f32(pwm_from_output(motors))
    sj = status[:, 0].astype(np.int64) if len(status) else np.zeros(0, dtype=np.int64)
    status_idx = np.searchsorted(j, sj)
    status_flags = status[:, 7].astype(np.int64) if len(status) else np.zeros(0, dtype=np.int64)
    # the last ESTIMATOR_STATUS / ODOMETRY at or before each frame (sent in the same cycle, after it)
    last = np.searchsorted(status_idx, np.arange(len(j)), side="right") - 1
    has = last >= 0
    safe = np.where(has, last, 0)
    flags_at = np.where(has, status_flags[safe] if len(status) else -1, -1).astype(np.int64)
    resets_status = reset_count[status_idx] if len(status) else np.zeros(0, dtype=np.int64)
    resets_at = np.where(has, resets_status[safe] if len(status) else 0, np.nan).astype(float)
    acc_mg, gyr_mrad = scaled_imu_counts(imu_acc, imu_gyr)
    telemetry = SampleArrays(
        t_s=t_s, t_boot_s=boot_ms * 0.001, pos_ned_m=_f32(est_pos), vel_ned_m_s=_f32(est_vel),
        q_nb=_decoded_quaternion(_f32(est_q)), omega_frd_rad_s=_f32(est_w), thrust=_f32(thrust),
        motors=np.clip((act - 1000.0) * 0.001, 0.0, 1.0), rate_sp_frd_rad_s=_f32(rate_sp),
        accel_frd_m_s2=acc_mg * SCALED_IMU_ACCEL_M_S2, gyro_frd_rad_s=gyr_mrad * SCALED_IMU_GYRO_RAD_S,
        imu_t_boot_s=boot_ms * 0.001, est_reset_count=resets_at, est_flags=flags_at,
    )
    t_mission = t_tick[j]
    ref = mission.reference(t_mission)
    err = np.linalg.norm(tr_pos - ref.pos_ned_m, axis=1)
    bz = frames.body_z_in_ned(tr_q)
    tilt = np.arccos(np.clip(bz[:, 2], -1.0, 1.0))
    truth = Truth(
        t_s=t_s, pos_ned_m=tr_pos, vel_ned_m_s=tr_vel, q_nb=tr_q, omega_frd_rad_s=tr_w,
        ref_pos_ned_m=ref.pos_ned_m, ref_vel_ned_m_s=ref.vel_ned_m_s, tracking_error_m=err, tilt_rad=tilt,
        accel_bias_frd_m_s2=errs.accel_bias_frd_m_s2[j], gyro_bias_frd_rad_s=errs.gyro_bias_frd_rad_s[j],
        attack_accel_frd_m_s2=atk_acc[j], attack_gyro_frd_rad_s=atk_gyr[j],
        est_accel_bias_frd_m_s2=est_ba, est_gyro_bias_frd_rad_s=est_bg, rotor_speed_rad_s=rot,
        battery_voltage_v=voltage, battery_current_a=current,
    )
    # t_s offset between mission time and telemetry time is zero by construction (first frame at mission t=0)
    mag = np.zeros(len(j))
    for a in attacks:
        m = a.magnitude(t_mission)
        if not np.all(np.isfinite(m)):  # closed-loop attackers: the bias they applied
            m = live_mag[j] if live_mag is not None else np.zeros(len(j))
        mag = mag + m
    est_t = _t_since_first_packet(epoch_us + boot_us[status_idx], epoch_us + boot_us[0])
    ratios = _f32(status[:, 1:7]) if len(status) else np.zeros((0, len(RATIO_NAMES)))
    onset = min(a.onset_s for a in attacks) if attacks else None
    meta = {
        "format": "skydrift-sim",
        "format_version": FORMAT_VERSION,
        "skydrift_version": __version__,
        "version": __version__,
        "seed": seed_val,
        "scenario": mission.scenario,
        "vehicle": next((k for k, v in PRESETS.items() if v == cfg.vehicle), "custom"),
        "mission": mission.to_dict(),
        "attack": [a.to_dict() for a in attacks],
        "attack_kinds": [a.kind for a in attacks],
        "attack_magnitude_unit": " + ".join(a.magnitude_unit for a in attacks) if attacks else None,
        "onset_s": onset,
        "duration_s": float(t_s[-1]),
        "n_telemetry": int(len(t_s)),
        "rates_hz": {"physics": cfg.physics_rate_hz, "control": cfg.control_rate_hz, "telemetry": cfg.telemetry_rate_hz,
                     "estimator_status": cfg.status_rate_hz, "gps": cfg.gps_rate_hz, "baro": cfg.baro_rate_hz},
        "first_time_boot_ms": int(boot_ms[0]),
        "epoch_unix_us": epoch_us,
        "mavlink": {"system_id": 1, "component_id": 1, "dialect": "common", "version": 2},
        "motors_source": "ACTUATOR_OUTPUT_STATUS.actuator[0:4], (value - 1000) / 1000",
        "imu_source": "SCALED_IMU (mG, mrad/s; without the estimator's bias correction), time_boot_ms / 1000",
        "counters": counters,
        "config": cfg.to_dict(),
        "airframe": airframe.to_dict(),
        "max_tracking_error_m": float(err.max()),
        "max_tilt_rad": float(tilt.max()),
    }
    hr_acc = imu_acc - est_ba
    hr_gyr = imu_gyr - est_bg
    mav = MavlinkFrames(
        epoch_unix_us=epoch_us, telemetry_rate_hz=cfg.telemetry_rate_hz, boot_us=boot_us, boot_ms=boot_ms,
        pos_ned_m=est_pos, vel_ned_m_s=est_vel, q_nb=est_q, omega_frd_rad_s=est_w, thrust=thrust,
        rate_sp_frd_rad_s=rate_sp, q_sp=q_sp, actuator_us=pwm_from_output(motors), scaled_accel_mg=acc_mg,
        scaled_gyro_mrad_s=gyr_mrad, highres_accel_frd_m_s2=hr_acc, highres_gyro_frd_rad_s=hr_gyr, baro_alt_m=baro_alt,
        true_q_nb=tr_q, status_index=status_idx, test_ratios=status[:, 1:7] if len(status) else np.zeros((0, len(RATIO_NAMES))),
        status_flags=status_flags, reset_count=resets_status,
        mag_field_ned_gauss=np.asarray(cfg.sensors.mag_field_ned_gauss, dtype=float),
    )
    return SimulatedFlight(telemetry, truth, est_t, ratios, mag, onset, meta, mav)
