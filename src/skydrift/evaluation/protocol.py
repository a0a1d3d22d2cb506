"""The evaluation protocol: which flights are simulated, with which seeds and attacks.

It follows the paper's Experimental Setup (hover, slow translation and square waypoint
tracking, each flown nominally and under each degradation attack, plus aggressive healthy
maneuvers) and widens the nominal part to the regimes the detector must live with (issues 9
and 12): every scenario, the aggressive one included, is flown in the default light
turbulence and in gusty wind (``WIND_CONDITIONS``).  Each such *regime* has its own
*calibration* flights (the only data the threshold and the baseline levels are learned
from, so the calibration covers every regime the scored flights fly) and *held-out*
flights, used only to count false warnings.  Attack runs cover IMU bias drift
(accelerometer and gyroscope) and control-loop timing jitter at several intensities and
seeds, in the paper's scenarios and the default wind.

Every run gets its own seed derived from the protocol seed and the run id, so a run
is the same flight whatever the run list around it or the number of workers.
"""

from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

__all__ = ["RunSpec", "Protocol", "build_protocol", "PAPER_SCENARIOS", "ALL_SCENARIOS", "WIND_CONDITIONS", "NOMINAL_REGIMES",
           "QUICK_REGIMES", "run_seed", "wind_model"]

PAPER_SCENARIOS: tuple[str, ...] = ("hover", "slow", "square")
"""The three flight scenarios of the paper (Experimental Setup, D)."""
ALL_SCENARIOS: tuple[str, ...] = PAPER_SCENARIOS + ("aggressive",)

WIND_CONDITIONS: dict[str, dict[str, Any]] = {
    # the simulator's default: light turbulence (0.3 m/s), no mean wind, no gusts
    "default": {},
    # a breezy day: 3 m/s mean wind from the west, turbulence 0.6 m/s, 1 - cos gusts of up to
    # 4 m/s lasting 2 s about every 10 s (chosen as moderate weather for a 2 kg quadrotor, not by
    # looking at any detector)
    "gusty": {"mean_ned_m_s": (0.0, 3.0, 0.0), "turbulence_m_s": 0.6, "gust_m_s": 4.0, "gust_rate_hz": 0.1,
              "gust_duration_s": 2.0},
}
"""Named wind conditions of the protocol: ``skydrift.sim.WindModel`` arguments."""

NOMINAL_REGIMES: tuple[tuple[str, str], ...] = tuple((sc, w) for w in WIND_CONDITIONS for sc in ALL_SCENARIOS)
"""(scenario, wind) pairs flown nominally in the full protocol: each calibrates and is scored."""
QUICK_REGIMES: tuple[tuple[str, str], ...] = tuple((sc, "default") for sc in ALL_SCENARIOS) + (("square", "gusty"),)
"""The regimes of the quick protocol."""


def wind_model(name: str):
    """The ``skydrift.sim.WindModel`` of a named wind condition (``WIND_CONDITIONS``)."""
    from ..sim.wind import WindModel  # the protocol module itself stays free of the simulator

    if name not in WIND_CONDITIONS:
        raise ValueError(f"unknown wind condition {name!r} (known: {', '.join(WIND_CONDITIONS)})")
    return WindModel(**WIND_CONDITIONS[name])

# Attack intensities, weakest first, as ``skydrift.attacks`` constructor arguments (onset
# added per run). Bias ramps: growth of the injected offset on the body x axis after onset
# (accelerometer m/s^2 per s, gyroscope rad/s per s). Jitter: probability that a control
# update is delayed (at onset, growth per s, cap) and the delay range (ms) with its growth.
IMU_BIAS_LEVELS: dict[str, tuple[dict[str, Any], ...]] = {
    "accel": tuple({"accel_rate_m_s3": (r, 0.0, 0.0)} for r in (0.10, 0.15, 0.20)),
    "gyro": tuple({"accel_rate_m_s3": (0.0, 0.0, 0.0), "gyro_rate_rad_s2": (r, 0.0, 0.0)} for r in (0.003, 0.005, 0.010)),
}
JITTER_LEVELS: tuple[dict[str, Any], ...] = (
    # mild, medium, strong; the simulator's default TimingJitter() lies between the first two
    {"probability": 0.05, "probability_rate_per_s": 0.01, "max_probability": 0.6, "delay_ms": (2.0, 12.0), "delay_growth_per_s": 0.05, "max_delay_ms": 40.0},
    {"probability": 0.10, "probability_rate_per_s": 0.02, "max_probability": 0.8, "delay_ms": (4.0, 16.0), "delay_growth_per_s": 0.08, "max_delay_ms": 60.0},
    {"probability": 0.20, "probability_rate_per_s": 0.03, "max_probability": 0.9, "delay_ms": (5.0, 20.0), "delay_growth_per_s": 0.10, "max_delay_ms": 80.0},
)
# In the built-in simulator (seed-dependent), the weakest levels take about 50-60 s after
# onset to push the true tracking error above 0.5 m and the strongest 5-20 s; stronger
# ones end in loss of control, so the attack flights last 80 s after onset.


@dataclass(frozen=True)
class RunSpec:
    """One simulated flight of the protocol.

    Attributes
    ----------
    run_id : str
        Unique, stable name (e.g. ``"hover/nominal/07"``).
    scenario : str
        ``hover``, ``slow``, ``square`` or ``aggressive``.
    role : str
        ``calibration`` (threshold and baseline levels learned here), ``heldout``
        (nominal, false warnings only) or ``attack``.
    seed : int
        Seed of the simulator for this run.
    duration_s : float
        Simulated flight time (s).
    attack : str or None
        ``None``, ``"imu_bias"`` or ``"timing_jitter"``.
    attack_params : dict
        Parameters of the attack (see ``skydrift.attacks``), including ``onset_s``.
    intensity : int
        Index of the intensity level (0 = weakest), -1 for nominal runs.
    variant : str
        Attack variant label (``accel``/``gyro`` for bias drift, ``jitter``), ``""`` if nominal.
    envelope_calibration : bool
        A flight that only a secondary "envelope" calibration (the calibration flights
        plus these) learns from; the primary calibration never sees it, so it stays held
        out there.  ``build_protocol`` makes none (every regime calibrates in the primary
        calibration); hand-made protocols may use it.
    wind : str
        Wind condition (``WIND_CONDITIONS``).
    """

    run_id: str
    scenario: str
    role: str
    seed: int
    duration_s: float
    attack: str | None = None
    attack_params: dict[str, Any] = field(default_factory=dict)
    intensity: int = -1
    variant: str = ""
    envelope_calibration: bool = False
    wind: str = "default"

    @property
    def is_nominal(self) -> bool:
        return self.attack is None

    @property
    def regime(self) -> str:
        """Scenario and wind as reports group runs: ``"square"``, ``"square+gusty"``."""
        return self.scenario if self.wind == "default" else f"{self.scenario}+{self.wind}"

    @property
    def onset_s(self) -> float:
        """Attack onset (s since the start of the flight), ``nan`` if nominal."""
        return float(self.attack_params.get("onset_s", float("nan"))) if self.attack else float("nan")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Protocol:
    """A run list with the settings it was built from."""

    runs: tuple[RunSpec, ...]
    seed: int
    quick: bool
    settings: dict[str, Any]

    def select(self, role: str | None = None, attack: str | None | bool = False, scenario: str | None = None) -> list[RunSpec]:
        """Runs filtered by role, attack (``None`` = nominal, ``False`` = any) and scenario."""
        out = []
        for r in self.runs:
            if role is not None and r.role != role:
                continue
            if attack is not False and r.attack != attack:
                continue
            if scenario is not None and r.scenario != scenario:
                continue
            out.append(r)
        return out

    def __len__(self) -> int:
        return len(self.runs)


SEED_RANGE = 2**21
"""Run seeds lie in [0, SEED_RANGE): the simulator derives its telemetry epoch from the
seed (one hour per unit), which must stay within int64 microseconds."""


def run_seed(base_seed: int, run_id: str) -> int:
    """Seed of one run: a function of the protocol seed and the run id only."""
    ss = np.random.SeedSequence([int(base_seed) & 0xFFFFFFFF, zlib.crc32(run_id.encode())])
    return int(ss.generate_state(1, dtype=np.uint32)[0]) % SEED_RANGE


def build_protocol(
    quick: bool = False,
    seed: int = 0,
    n_nominal: int | None = None,
    n_calibration: int | None = None,
    regimes: tuple[tuple[str, str], ...] | None = None,
    n_attack_seeds: int | None = None,
    nominal_duration_s: float | None = None,
    attack_duration_s: float | None = None,
    onset_s: float | None = None,
    n_adaptive_seeds: int | None = None,
) -> Protocol:
    """The full protocol (``quick=False``) or a small version for tests (``quick=True``).

    Parameters
    ----------
    quick : bool
        A few short runs (seconds of work) instead of the full protocol.
    seed : int
        Protocol seed; every run's seed derives from it and the run id.
    n_nominal : int
        Nominal runs per regime (default 17; quick 2).
    n_calibration : int
        Of those, how many form the calibration part (default 4; quick 1); the rest are held out.
        With the defaults: 8 regimes, 32 calibration and 104 held-out nominal flights.
    regimes : tuple of (scenario, wind)
        Nominal regimes (default ``NOMINAL_REGIMES``: every scenario in every wind condition;
        quick ``QUICK_REGIMES``).
    n_attack_seeds : int
        Seeds per scenario x attack variant x intensity (default 3; quick 1).
    nominal_duration_s, attack_duration_s : float
        Flight durations (s) (default 60 / 100; quick 30 / 50).
    onset_s : float
        Attack onset (s after the start of the flight; default 20, quick 15).
    n_adaptive_seeds : int
        Adaptive-attacker study (``evaluation.adaptive``): seeds per scenario and attacker
        (default 2 over all four scenarios; quick 1, square only); 0 = no study.
    """
    onset_s = onset_s if onset_s is not None else (15.0 if quick else 20.0)
    n_nominal = n_nominal if n_nominal is not None else (2 if quick else 17)
    n_calibration = n_calibration if n_calibration is not None else (1 if quick else 4)
    regimes = tuple(regimes) if regimes is not None else (QUICK_REGIMES if quick else NOMINAL_REGIMES)
    for sc, w in regimes:
        if sc not in ALL_SCENARIOS or w not in WIND_CONDITIONS:
            raise ValueError(f"unknown regime ({sc!r}, {w!r}): scenarios {ALL_SCENARIOS}, winds {tuple(WIND_CONDITIONS)}")
    if len(set(regimes)) != len(regimes) or not regimes:
        raise ValueError(f"regimes must be distinct and not empty, got {regimes}")
    n_attack_seeds = n_attack_seeds if n_attack_seeds is not None else (1 if quick else 3)
    nominal_duration_s = nominal_duration_s if nominal_duration_s is not None else (30.0 if quick else 60.0)
    attack_duration_s = attack_duration_s if attack_duration_s is not None else (50.0 if quick else 100.0)
    if not 0 < n_calibration < n_nominal:
        raise ValueError(f"need 0 < n_calibration ({n_calibration}) < n_nominal ({n_nominal})")
    if not 0 < onset_s < attack_duration_s:
        raise ValueError(f"onset_s ({onset_s}) must lie inside the attack flight ({attack_duration_s} s)")

    runs: list[RunSpec] = []

    used: set[int] = set()

    def add(run_id: str, **kw: Any) -> None:
        # Distinct seeds for distinct runs; on a (rare) collision the seed is re-derived
        # from a suffixed id, deterministically.
        s, k = run_seed(seed, run_id), 0
        while s in used:
            k += 1
            s = run_seed(seed, f"{run_id}#{k}")
        used.add(s)
        runs.append(RunSpec(run_id=run_id, seed=s, **kw))

    for sc, wind in regimes:
        # the default-wind ids are those of earlier releases: the same run ids, the same flights
        name = sc if wind == "default" else f"{sc}+{wind}"
        for i in range(n_nominal):
            role = "calibration" if i < n_calibration else "heldout"
            add(f"{name}/nominal/{i:02d}", scenario=sc, role=role, duration_s=nominal_duration_s, wind=wind)

    # quick: the strongest level of each, so that something happens in a short flight
    bias_levels = {k: (v[2:3] if quick else v) for k, v in IMU_BIAS_LEVELS.items()}
    jitter_levels = JITTER_LEVELS[2:3] if quick else JITTER_LEVELS
    bias_scenarios = ("hover",) if quick else PAPER_SCENARIOS
    # The quick jitter run flies the square: jitter needs motion to show (the paper's setting).
    jitter_scenarios = ("square",) if quick else PAPER_SCENARIOS
    for sc in bias_scenarios:
        for sensor, levels in bias_levels.items():
            for li, params in enumerate(levels):
                level_index = li + (2 if quick else 0)
                for s in range(n_attack_seeds):
                    add(
                        f"{sc}/imu_bias_{sensor}/L{level_index}/{s:02d}",
                        scenario=sc,
                        role="attack",
                        duration_s=attack_duration_s,
                        attack="imu_bias",
                        attack_params={**params, "onset_s": onset_s},
                        intensity=level_index,
                        variant=sensor,
                    )
    for sc in jitter_scenarios:
        for li, lv in enumerate(jitter_levels):
            level_index = li + (2 if quick else 0)
            for s in range(n_attack_seeds):
                add(
                    f"{sc}/timing_jitter/L{level_index}/{s:02d}",
                    scenario=sc,
                    role="attack",
                    duration_s=attack_duration_s,
                    attack="timing_jitter",
                    attack_params={**lv, "onset_s": onset_s},
                    intensity=level_index,
                    variant="jitter",
                )
    settings = {
        "n_nominal": n_nominal,
        "n_calibration": n_calibration,
        "regimes": [f"{sc}+{w}" if w != "default" else sc for sc, w in regimes],
        "wind_conditions": {w: dict(WIND_CONDITIONS[w]) for w in sorted({w for _, w in regimes})},
        "n_attack_seeds": n_attack_seeds,
        "nominal_duration_s": nominal_duration_s,
        "attack_duration_s": attack_duration_s,
        "onset_s": onset_s,
        "imu_bias_levels": {k: [dict(d) for d in v] for k, v in bias_levels.items()},
        "jitter_levels": [dict(d) for d in jitter_levels],
    }
    n_adaptive_seeds = n_adaptive_seeds if n_adaptive_seeds is not None else (1 if quick else 2)
    if n_adaptive_seeds > 0:
        # flown after calibration (the attacker needs the calibrated profile), by evaluation.adaptive
        settings["adaptive"] = {"scenarios": ["square"] if quick else list(ALL_SCENARIOS), "n_seeds": int(n_adaptive_seeds),
                                "duration_s": attack_duration_s, "onset_s": onset_s, "aware_of": ["default", "paper"]}
    return Protocol(runs=tuple(runs), seed=int(seed), quick=bool(quick), settings=settings)
