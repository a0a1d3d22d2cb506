"""Adversary bench: the live monitor under link attacks on loopback, against a clean baseline run.

The simulator streams a seeded attacked flight (``skydrift simulate --scenario square --attack
imu-bias --seed 7 --udp udpout:127.0.0.1:PROXY --speed S``) into a small UDP proxy, which
forwards every datagram to ``skydrift monitor udpin:127.0.0.1:PORT`` from one socket (the
vehicle's address as the monitor sees it).  In the attacked runs other sockets (strangers)
send at the same time:

* crafted datagrams: a (ground station's) HEARTBEAT behind 265 x 0xFD, repeated, 10 KB/s;
* a garbage flood of start markers and plausible headers (~100 KB/s);
* a rogue autopilot HEARTBEAT of sysid 77, sent first (before the vehicle) and then at 1 Hz;
* a second source using the vehicle's sysid 1, from its first datagram on (its heartbeat and
  replays of its datagrams 2 s late);
* phantom-vehicle junk: CRC-valid frames from random sysids that never send a heartbeat.

Each mode (default with ``--sysid 1``: the operator names the vehicle; ``--all-vehicles``) runs
once clean and once attacked, with ``--jsonl`` and ``--stats-json``.  Measured:

* ``vehicle_samples_lost_pct``: samples of the vehicle (sysid 1) scored in the attacked run
  fewer than in the clean one, in % of the clean run (worst mode);
* ``warning_delay_added_s``: how much later the first warning about sysid 1 comes, in flight
  seconds: on the vehicle clock (``t_boot_s``), plus the extra wall-clock lag between a
  sample's arrival and the warning line appearing, times the stream speed (worst mode;
  ``inf`` when the attacked run does not warn while the clean one does);
* ``commands_to_strangers``: frames the monitor sent to any stranger's address (with
  ``--all-vehicles`` the rogue, a vehicle by its heartbeats, is not counted), plus commands
  sent to the vehicle's address but targeted at another sysid.

The monitor is the CLI of the source tree used (``--src``, default this checkout's src/).

    python bench/adversary.py [--speed 4] [--work DIR] [--src PATH]

The last line is ``vehicle_samples_lost_pct=X warning_delay_added_s=X commands_to_strangers=N``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import select
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
VEHICLE_SYSID = 1
ROGUE_SYSID = 77


def _cli(src: Path, *args: str) -> list[str]:
    return [sys.executable, "-c", f"import sys; sys.path.insert(0, {str(src)!r}); from skydrift.cli import main; main()", *args]


def _env(src: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(src) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("MPLBACKEND", "Agg")
    return env


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def prepare_profile(work: Path, src: Path) -> Path:
    """A profile calibrated on two nominal square flights (cached in ``work``)."""
    prof = work / "profile.json"
    if prof.exists():
        return prof
    logs = []
    for seed in (1, 2):
        out = work / f"nominal{seed}"
        subprocess.run(_cli(src, "simulate", "--scenario", "square", "--seed", str(seed), "--out", str(out), "--no-progress"),
                       check=True, env=_env(src), stdout=subprocess.DEVNULL)
        logs.append(str(out / "flight.tlog"))
    subprocess.run(_cli(src, "calibrate", *logs, "-o", str(prof), "--no-progress"), check=True, env=_env(src),
                   stdout=subprocess.DEVNULL)
    return prof


class Attackers:
    """The stranger sockets and what they send; counts what the monitor sends back to them."""

    def __init__(self, target: tuple[str, int], seed: int) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mavlink2

        self.m2 = mavlink2
        self.target = target
        self.rng = random.Random(seed)
        self.socks = {name: self._sock() for name in ("crafted", "flood", "rogue", "twin", "phantom")}
        self.received: dict[str, int] = dict.fromkeys(self.socks, 0)
        rogue = mavlink2.MAVLink(None, srcSystem=ROGUE_SYSID, srcComponent=1)
        self.rogue_hb = mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                                           157, 6 << 16, 4, 3).pack(rogue)
        twin = mavlink2.MAVLink(None, srcSystem=VEHICLE_SYSID, srcComponent=1)
        self.twin_hb = mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                                          157, 6 << 16, 4, 3).pack(twin)
        gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        gcs_hb = mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
        unit = b"\xfd" * 265 + gcs_hb.pack(gcs)
        self.crafted = (unit * (10_000 // len(unit) + 1))[:10_000]
        self.history: list[tuple[float, bytes]] = []  # the vehicle's datagrams, for the twin's replays
        self._next = dict.fromkeys(self.socks, 0.0)

    @staticmethod
    def _sock() -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        return s

    def send(self, name: str, data: bytes) -> None:
        try:
            self.socks[name].sendto(data, self.target)
        except OSError:
            pass

    def tick(self, now: float) -> None:
        """Send what is due at ``now`` (s, monotonic)."""
        nx = self._next
        if now >= nx["crafted"]:
            self.send("crafted", self.crafted)
            nx["crafted"] = now + 1.0  # 10 KB/s
        if now >= nx["flood"]:
            junk = bytes(self.rng.choices(b"\xfd\xfe\x00\x01\x1e\xff\x09\x21", k=1000))
            self.send("flood", junk)
            nx["flood"] = now + 0.01  # ~100 KB/s
        if now >= nx["rogue"]:
            self.send("rogue", self.rogue_hb)
            nx["rogue"] = now + 1.0
        if now >= nx["twin"] and self.history:  # a second source: it appears after the vehicle
            self.send("twin", self.twin_hb)
            old = [d for t, d in self.history if t < now - 2.0][-5:]
            for d in old:
                self.send("twin", d)
            nx["twin"] = now + 0.5
        if now >= nx["phantom"]:
            sysid = self.rng.randint(100, 250)
            enc = self.m2.MAVLink(None, srcSystem=sysid, srcComponent=1)
            msg = self.m2.MAVLink_attitude_message(self.rng.randint(0, 10**6), 0.1, 0.0, 0.0, 0.0, 0.0, 0.0)
            self.send("phantom", msg.pack(enc))
            nx["phantom"] = now + 0.02

    def drain(self) -> None:
        for name, s in self.socks.items():
            while True:
                try:
                    data = s.recv(65535)
                except (BlockingIOError, OSError):
                    break
                frames = self.m2.MAVLink(None).parse_buffer(data) or []
                self.received[name] += max(1, len(frames))

    def close(self) -> None:
        for s in self.socks.values():
            s.close()


def run_once(src: Path, profile: Path, work: Path, tag: str, speed: float, all_vehicles: bool, attacked: bool,
             seed: int) -> dict:
    """One monitor run behind the proxy; returns samples, first warning, what was sent to whom."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    mport, pport = _free_port(), _free_port()
    jsonl, stats = work / f"{tag}.jsonl", work / f"{tag}.stats.json"
    for p in (jsonl, stats):
        p.unlink(missing_ok=True)
    cmd = ["monitor", f"udpin:127.0.0.1:{mport}", "--profile", str(profile), "--jsonl", str(jsonl),
           "--stats-json", str(stats), "--exit-on-idle", "3", "--no-live", "--heartbeat-timeout", "600"]
    cmd += ["--all-vehicles"] if all_vehicles else ["--sysid", str(VEHICLE_SYSID)]
    mon = subprocess.Popen(_cli(src, *cmd), env=_env(src), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    err_lines: list[str] = []
    ready = threading.Event()

    def _read_err() -> None:
        for line in mon.stderr:
            err_lines.append(line)
            if "waiting for a vehicle HEARTBEAT" in line:
                ready.set()

    threading.Thread(target=_read_err, daemon=True).start()
    ready.wait(30)
    target = ("127.0.0.1", mport)
    inbound = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # where the simulator sends
    inbound.bind(("127.0.0.1", pport))
    inbound.setblocking(False)
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the vehicle's address, as the monitor sees it
    vehicle.bind(("127.0.0.1", 0))
    vehicle.setblocking(False)
    atk = Attackers(target, seed) if attacked else None
    to_vehicle_other_sysid = 0
    to_vehicle = 0
    warn_seen_wall: float | None = None
    if atk is not None:
        atk.tick(time.monotonic())  # the rogue's heartbeat goes first
        time.sleep(0.2)
    sim = subprocess.Popen(_cli(src, "simulate", "--scenario", "square", "--attack", "imu-bias", "--seed", str(seed),
                                "--out", str(work / f"{tag}-sim"), "--udp", f"udpout:127.0.0.1:{pport}",
                                "--speed", str(speed), "--no-progress"),
                           env=_env(src), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    parser = mavlink2.MAVLink(None)
    jsonl_pos = 0
    sim_done_at = None
    while True:
        now = time.monotonic()
        r, _, _ = select.select([inbound, vehicle], [], [], 0.002)
        if inbound in r:
            for _ in range(200):
                try:
                    data = inbound.recv(65535)
                except BlockingIOError:
                    break
                vehicle.sendto(data, target)
                if atk is not None:
                    atk.history.append((now, data))
                    if len(atk.history) > 4000:
                        del atk.history[:2000]
        if vehicle in r:
            while True:
                try:
                    data = vehicle.recv(65535)
                except BlockingIOError:
                    break
                for m in parser.parse_buffer(data) or []:
                    to_vehicle += 1
                    if m.get_type() == "COMMAND_LONG" and m.target_system != VEHICLE_SYSID:
                        to_vehicle_other_sysid += 1
        if atk is not None and sim.poll() is None:
            atk.tick(now)
            atk.drain()
        if warn_seen_wall is None and jsonl.exists():
            with open(jsonl) as f:
                f.seek(jsonl_pos)
                chunk = f.read()
            for line in chunk.splitlines():
                if line.strip() and json.loads(line).get("sysid", VEHICLE_SYSID) == VEHICLE_SYSID:
                    warn_seen_wall = time.time()
                    break
            jsonl_pos += len(chunk)
        if sim.poll() is not None and sim_done_at is None:
            sim_done_at = now
        if mon.poll() is not None:
            break
        if sim_done_at is not None and now - sim_done_at > 20:
            mon.terminate()
    if atk is not None:
        atk.drain()
    warnings = []
    if jsonl.exists():
        warnings = [json.loads(line) for line in jsonl.read_text().splitlines() if line.strip()]
    st = json.loads(stats.read_text()) if stats.exists() else {}
    vehicles = st.get("monitor", {}).get("vehicles", {})
    v = vehicles.get(str(VEHICLE_SYSID)) or vehicles.get(VEHICLE_SYSID) or {}
    first = next((w for w in warnings if w.get("sysid", VEHICLE_SYSID) == VEHICLE_SYSID), None)
    out = {
        "tag": tag, "exit": mon.returncode, "samples": int(v.get("samples", 0)), "warnings": len(warnings),
        "first_warning_t_boot_s": _t_boot(first), "first_warning_lag_s": _lag(first, warn_seen_wall),
        "vehicles": len(vehicles), "to_vehicle": to_vehicle, "to_vehicle_other_sysid": to_vehicle_other_sysid,
        "to_strangers": dict(atk.received) if atk is not None else {},
        "link": {k: st.get("link", {}).get(k) for k in ("drops", "kernel_drops", "bad_data", "sends_refused",
                                                       "heartbeat_conflicts", "seq_lost")},
        "stderr_tail": [ln.rstrip() for ln in err_lines[-3:]],
    }
    inbound.close()
    vehicle.close()
    if atk is not None:
        atk.close()
    return out


def _t_boot(w: dict | None) -> float:
    if not w:
        return math.nan
    for k in ("t_boot_s", "t_s"):
        v = w.get(k)
        if isinstance(v, (int, float)) and math.isfinite(v):
            return float(v)
    return math.nan


def _lag(w: dict | None, seen_wall: float | None) -> float:
    if not w or seen_wall is None:
        return math.nan
    t = w.get("t_unix_s", w.get("t_arrival_s"))  # the triggering sample's arrival (UNIX s)
    return seen_wall - float(t) if isinstance(t, (int, float)) else math.nan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speed", type=float, default=4.0)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--src", type=Path, default=REPO / "src")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="skydrift-adversary-"))
    work.mkdir(parents=True, exist_ok=True)
    src = args.src.resolve()
    profile = prepare_profile(work, src)
    lost, delay, strangers = 0.0, 0.0, 0
    for mode, all_v in (("default", False), ("all-vehicles", True)):
        base = run_once(src, profile, work, f"{mode}-clean", args.speed, all_v, False, args.seed)
        att = run_once(src, profile, work, f"{mode}-attacked", args.speed, all_v, True, args.seed)
        for r in (base, att):
            print(json.dumps(r, default=str), flush=True)
        if base["samples"] > 0:
            lost = max(lost, 100.0 * max(0, base["samples"] - att["samples"]) / base["samples"])
        if not math.isnan(base["first_warning_t_boot_s"]):
            if math.isnan(att["first_warning_t_boot_s"]):
                delay = math.inf
            else:
                d = max(0.0, att["first_warning_t_boot_s"] - base["first_warning_t_boot_s"])
                if not (math.isnan(att["first_warning_lag_s"]) or math.isnan(base["first_warning_lag_s"])):
                    d += max(0.0, att["first_warning_lag_s"] - base["first_warning_lag_s"]) * args.speed
                delay = max(delay, d)
        # with --all-vehicles the rogue is a vehicle by its heartbeats: monitoring it is what was asked
        strangers += sum(v for k, v in att["to_strangers"].items() if not (all_v and k == "rogue"))
        strangers += att["to_vehicle_other_sysid"]
        print(f"{mode}: samples clean {base['samples']} attacked {att['samples']}, first warning t_boot "
              f"{base['first_warning_t_boot_s']:.2f} / {att['first_warning_t_boot_s']:.2f} s, "
              f"sent to strangers {att['to_strangers']} + {att['to_vehicle_other_sysid']} commands for other sysids",
              flush=True)
    print(f"vehicle_samples_lost_pct={lost:.1f} warning_delay_added_s={delay:.2f} commands_to_strangers={strangers}")


if __name__ == "__main__":
    main()
