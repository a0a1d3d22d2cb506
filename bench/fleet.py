"""Fleet-mode benchmark: broker + one ingest + 1 then 2 workers on loopback, beside a plain monitor.

A simulated attacked flight (built-in simulator: hover, IMU accelerometer bias from 5 s, seed 5;
profile calibrated on two nominal hovers) is replayed at real-time pace under N system ids, each
vehicle's 20 ms cycle as one UDP datagram (the sender of ``bench/live.py``, in this process).
The same stream is measured four times, one after the other (the machine has 2 cores):

1. ``skydrift monitor --all-vehicles`` alone (the one-machine default);
2. fleet, 1 worker: ``nats-server -js`` + ``skydrift ingest`` + one ``skydrift worker``;
3. fleet, 2 workers;
4. fleet, 2 workers, one killed (SIGKILL) half-way, and the durable ``skydrift warnings
   --follow`` reader restarted during the run.

CPU is user + system time of each process (/proc/PID/stat) from just before the first datagram
to the end of the drain (so a part that falls behind pays for its backlog), in ms per
vehicle-second: divided by N x the replayed seconds ("offered"), and by the vehicle-seconds of
data the part actually handled ("handled": datagrams read for the ingest, batches stored for the
broker, samples scored for the workers and the monitor) — on a loaded machine a part that drops
data does less work, and only the second figure compares like with like.  ``fleet`` = broker +
ingest + workers.  The last line uses the "handled" figures.

A run *keeps up* when no aligned sample is dropped (samples + on-ground skips per vehicle versus
the same packets offline; the ingest socket's kernel drops) and the p99 latency (the arrival of
the message that completed a sample at the ingest's socket, kernel timestamp, to the detector
result in the worker) stays under 50 ms.

Warnings lost (run 4): warnings the stream must raise (vehicle, vehicle clock) that the restarted
durable reader never received, plus warnings a worker had published (broker acknowledgement, its
journal) that the reader never received.  What the stream must raise is the same stream scored
offline, in this process (the monitor's pipeline fed every datagram, no clock to keep up with):
the plain live monitor's own warnings are printed beside it, but a monitor that falls behind
(kernel drops) warns less and would make the comparison vacuous.  When the offline scoring raises
no warning at all, the bench says so: ``warnings_lost=0`` then means nothing.

Last line: ``fleet_cpu_per_vehicle_ms= monitor_cpu_per_vehicle_ms= vehicles_kept_up= p99_latency_ms=
warnings_lost=`` (fleet CPU and p99 of the 2-worker run at the last, largest N; ``vehicles_kept_up``: the largest
N whose 2-worker run kept up, 0 if none).  By default N = 50, 100, 150 (about 10 minutes), so
that a run short of the 150 target still says how many it keeps up.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import live as benchlive  # noqa: E402  - the sender, re-addressing, CPU and socket-drop helpers

from skydrift.fleet.server import NatsServer  # noqa: E402  - the one starter of a local broker (tests use it too)

REPO = Path(__file__).resolve().parents[1]
LATENCY_LIMIT_MS = 50.0


def sk(*args: str) -> list[str]:
    return [sys.executable, "-c", "from skydrift.cli import main; main()", *args]


class Proc:
    """A child process whose stderr is collected; ``ready`` once a line containing ``marker`` was seen."""

    def __init__(self, cmd: list[str], marker: str | None, log: Path) -> None:
        self.log = log
        self.p = subprocess.Popen(cmd, stdout=subprocess.PIPE if marker == "<stdout>" else subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self.ready = threading.Event()
        self.marker = marker
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        with self.log.open("a") as fh:
            for line in self.p.stderr:
                self.lines.append(line.rstrip())
                fh.write(line)
                if self.marker and self.marker in line:
                    self.ready.set()

    def wait_ready(self, timeout: float = 120.0) -> None:
        if not self.ready.wait(timeout):
            self.p.kill()
            raise RuntimeError(f"{self.log.name}: not ready:\n" + "\n".join(self.lines[-20:]))

    def cpu(self) -> float:
        return benchlive.cpu_seconds(self.p.pid)


class Pid:
    """CPU of a process started elsewhere (the broker)."""

    def __init__(self, pid: int) -> None:
        self.pid = pid

    def cpu(self) -> float:
        return benchlive.cpu_seconds(self.pid)


def send(cycles, n: int, port: int, groups: int = 10, on_half=None) -> tuple[float, float]:
    """Replay the cycles as N vehicles to 127.0.0.1:port; returns (wall start (monotonic), seconds sent)."""
    sysids = np.arange(1, n + 1)
    phase = np.random.default_rng(n).permutation(n) % groups
    group_rows = [np.flatnonzero(phase == g) for g in range(groups)]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
    dest = ("127.0.0.1", port)
    t_start = time.monotonic() + 0.1
    half = cycles[len(cycles) // 2][0]
    halved = False
    for t_rel, cyc in cycles:
        if on_half is not None and not halved and t_rel >= half:
            halved = True
            on_half()
        dgrams = cyc.for_vehicles(sysids)
        for g, rows in enumerate(group_rows):
            d = t_start + t_rel + g * benchlive.CYCLE_S / groups - time.monotonic()
            if d > 0:
                time.sleep(d)
            for r in rows:
                sock.sendto(dgrams[r].tobytes(), dest)
    sock.close()
    return t_start, time.monotonic() - t_start


def offline_warnings(cycles, profile: Path) -> list[float]:
    """Vehicle clock (s) of the warnings of one vehicle's stream scored offline (every datagram, in order)."""
    from skydrift.live.monitor import Monitor
    from skydrift.profile import VehicleProfile
    from skydrift.telemetry.link import FastParser

    t0 = 1.7e9
    mon = Monitor(VehicleProfile.load(profile), None, [], clock=lambda: t0)
    parser = FastParser()
    out = []
    for t_rel, cyc in cycles:
        for m in parser.parse(cyc.for_vehicles(np.array([1]))[0].tobytes(), final=True):
            out += [w.event.t_boot_s for w in mon.update(m, t0 + t_rel, ("127.0.0.1", 1))]
    out += [w.event.t_boot_s for w in mon.flush()]
    return out


def run_monitor(n: int, cycles, profile: Path, expected: int, work: Path) -> dict:
    port = benchlive._free_port()
    stats = work / f"monitor_{n}.json"
    jsonl = work / f"monitor_{n}_warnings.jsonl"
    mon = Proc(sk("monitor", f"udpin:127.0.0.1:{port}", "--profile", str(profile), "--all-vehicles", "--read-only",
                  "--no-live", "--exit-on-idle", "2", "--heartbeat-timeout", "120", "--stats-json", str(stats),
                  "--rcvbuf", str(8 << 20), "--jsonl", str(jsonl)), "waiting for a vehicle HEARTBEAT", work / "monitor.log")
    mon.wait_ready()
    c0 = mon.cpu()
    _, sent = send(cycles, n, port)
    time.sleep(1.0)
    drops = benchlive.socket_drops(port)
    c1 = mon.cpu()  # before its exit: the idle wait costs nothing worth counting
    mon.p.wait(timeout=120)
    st = json.loads(stats.read_text())["monitor"]
    got = {int(k): v["samples"] + v["skipped_ground"] for k, v in st["vehicles"].items()}
    dropped = sum(max(0, expected - got.get(s, 0)) for s in range(1, n + 1))
    warnings = [json.loads(x) for x in jsonl.read_text().splitlines() if x.strip()]
    handled_vs = sum(got.values()) / (expected / sent)  # vehicle-seconds of data it actually scored
    return {"cpu_ms": 1e3 * (c1 - c0) / (n * sent), "cpu_ms_handled": 1e3 * (c1 - c0) / max(handled_vs, 1e-9), "dropped": dropped, "kernel_drops": drops or 0,
            "p99_ms": st["latency_p99_ms"], "warnings": warnings, "sent_s": sent}


def run_fleet(n: int, cycles, profiles: Path, expected: int, work: Path, workers: int, kill: bool, storage: str) -> dict:
    tag = f"fleet{workers}{'k' if kill else ''}_{n}"
    d = work / tag
    d.mkdir()
    broker = NatsServer(d / "js", log=d / "broker.log").start(30)
    url = broker.url
    port = benchlive._free_port()
    ingest = Proc(sk("ingest", f"udpin:127.0.0.1:{port}", "--nats", url, "--frames-storage", storage,
                     "--stats-json", str(d / "ingest.json")), "publishing to", d / "ingest.log")
    ingest.wait_ready()
    ws = []
    for k in range(workers):
        ws.append(Proc(sk("worker", "--nats", url, "--profiles", str(profiles), "--name", f"w{k}", "--journal",
                          str(d / f"journal_w{k}.jsonl"), "--stats-json", str(d / f"w{k}.json")),
                       "scoring fleet shards", d / f"w{k}.log"))
    for w in ws:
        w.wait_ready()
    readers: list[Proc] = []

    def start_reader():
        readers.append(Proc(sk("warnings", "--nats", url, "--follow", "--durable", "bench", "--jsonl", str(d / "read.jsonl")),
                            None, d / "reader.log"))

    if kill:
        start_reader()
    time.sleep(4.0)  # leases taken, shares settled
    parts = {"broker": [Pid(broker.proc.pid)], "ingest": [ingest], "workers": ws}
    c0 = {k: [p.cpu() for p in v] for k, v in parts.items()}
    killed = {}

    def on_half():
        if kill:
            ws[0].p.send_signal(signal.SIGKILL)
            killed["w0"] = time.time()
            readers[0].p.send_signal(signal.SIGTERM)  # the reader goes down too, and comes back
            readers[0].p.wait(30)
            start_reader()

    # CPU of a killed worker: what it used until the kill (read just before it)
    cpu_w0_at_kill = {}

    def on_half_wrapped():
        cpu_w0_at_kill["v"] = ws[0].cpu()
        on_half()

    _, sent = send(cycles, n, port, on_half=on_half_wrapped if kill else None)
    time.sleep(1.0)
    kdrops = benchlive.socket_drops(port) or 0
    time.sleep(8.0)  # the workers drain what is left (a loaded machine: a backlog of seconds)
    c1 = {k: [p.cpu() for p in v] for k, v in parts.items()}
    if kill:
        c1["workers"][0] = cpu_w0_at_kill["v"]
    ingest.p.send_signal(signal.SIGTERM)
    ingest.p.wait(timeout=120)
    for w in ws:
        if w.p.poll() is None:
            w.p.send_signal(signal.SIGTERM)
    for w in ws:
        w.p.wait(timeout=120)
    if kill:
        time.sleep(2.0 + 5.0)  # the reader gets the rest (a warning delivered but not acknowledged comes again after 5 s)
        readers[-1].p.send_signal(signal.SIGTERM)
        readers[-1].p.wait(30)
    broker.stop(30)
    used = {k: sum(b - a for a, b in zip(c0[k], c1[k])) for k in parts}
    cpu = {k: 1e3 * v / (n * sent) for k, v in used.items()}
    samples: dict[int, int] = {}
    p99s, stats = [], []
    for k in range(workers):
        f = d / f"w{k}.json"
        if f.is_file():
            st = json.loads(f.read_text())
            stats.append(st)
            for sid, v in st["samples"].items():
                samples[int(sid)] = samples.get(int(sid), 0) + int(v)
            if st["latency_p99_ms"] is not None:
                p99s.append(st["latency_p99_ms"])
    dropped = sum(max(0, expected - samples.get(s, 0)) for s in range(1, n + 1))
    journal = []
    for k in range(workers):
        f = d / f"journal_w{k}.jsonl"
        if f.is_file():
            journal += [json.loads(x) for x in f.read_text().splitlines() if x.strip()]
    read = [json.loads(x) for x in (d / "read.jsonl").read_text().splitlines() if x.strip()] if kill else []
    ing = json.loads((d / "ingest.json").read_text())["ingest"]
    # per vehicle-second of data each part actually handled (a part that drops data does less work):
    # the ingest one datagram per vehicle per 20 ms cycle, the broker one batch per vehicle per flush,
    # the workers the samples they scored
    cycles_per_s = 1.0 / benchlive.CYCLE_S
    handled = {"ingest": ing["datagrams"] / cycles_per_s, "broker": ing["vehicle_batches"] / cycles_per_s,
               "workers": sum(samples.values()) / (expected / sent)}
    cpu_handled = {k: 1e3 * used[k] / max(handled[k], 1e-9) for k in parts}
    return {"cpu_ms": cpu, "fleet_cpu_ms": sum(cpu.values()), "cpu_ms_handled": cpu_handled,
            "fleet_cpu_ms_handled": sum(cpu_handled.values()), "dropped": dropped if not kill else None, "kernel_drops": kdrops,
            "p99_ms": max(p99s) if p99s else float("nan"), "journal": journal, "read": read, "sent_s": sent,
            "ingest": ing, "stats": stats}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", default="50,100,150", help="N (comma-separated to try several, increasing)")
    ap.add_argument("--duration", type=float, default=30.0,
                    help="flight seconds replayed per run (s); the attack warns about 20 s into the flight, after the kill at half")
    ap.add_argument("--quick", action="store_true", help="50 vehicles, 12 s: a few minutes")
    ap.add_argument("--frames-storage", choices=("file", "memory"), default="file")
    ap.add_argument("--nice", type=int, default=-10, help="niceness of the sender and the measured processes (negative needs root)")
    args = ap.parse_args()
    if args.quick:
        args.vehicles, args.duration = "50", 12.0
    if args.nice:
        try:
            os.nice(args.nice)
        except OSError as exc:
            print(f"could not change the niceness ({exc})")
    print(f"niceness {os.nice(0)}; load average at start {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs "
          "(other jobs on this machine compete with every part measured here)")
    t_bench = time.monotonic()
    work = Path(tempfile.mkdtemp(prefix="skydrift_bench_fleet_"))
    # the attacked flight of tests/integration/fleet and its profile (its warnings: scored offline below)
    r = subprocess.run(sk("simulate", "--scenario", "hover", "--attack", "imu-bias", "--onset", "5", "--accel-rate", "0.3",
                          "--seed", "5", "--out", str(work / "attack"), "--no-progress"), capture_output=True, text=True)
    if r.returncode:
        sys.exit(r.stderr)
    profiles = work / "profiles"
    profiles.mkdir()
    benchlive.make_profile("sim", None, profiles / "default.json")
    # every type the monitor decodes (the IMU streams carry this attack), as the ingest forwards them
    from skydrift.fleet.ingest import FORWARDED_TYPES
    from skydrift.telemetry.link import FastParser

    parser = FastParser()
    packets = [(t, p) for t, p in benchlive.load_tlog_packets(work / "attack" / "flight.tlog", 0.0, args.duration, "all")
               if any(m.get_type() in FORWARDED_TYPES for m in parser.parse(p))]
    cycles = benchlive.make_cycles(packets)
    benchlive.self_check(cycles)
    expected = benchlive.expected_samples(packets)
    print(f"per vehicle: {len(packets) / args.duration:.0f} messages/s, {expected} aligned samples in {args.duration:g} s")
    offline = offline_warnings(cycles, profiles / "default.json")
    print(f"scored offline, each vehicle's stream raises {len(offline)} warning(s)"
          + (f" (vehicle clock {', '.join(f'{t:.2f}' for t in offline)} s)" if offline else
             ": NO WARNING, so warnings_lost below compares nothing"))
    best, last = 0, None
    for n in [int(x) for x in args.vehicles.split(",")]:
        mon = run_monitor(n, cycles, profiles / "default.json", expected, work)
        print(f"N={n} monitor: {mon['cpu_ms']:.2f} ms CPU per vehicle-second offered, {mon['cpu_ms_handled']:.2f} per vehicle-second scored, dropped {mon['dropped']} (+{mon['kernel_drops']} kernel), "
              f"p99 {mon['p99_ms']:.1f} ms, {len(mon['warnings'])} warnings")
        res = {}
        for workers, kill in ((1, False), (2, False), (2, True)):
            f = run_fleet(n, cycles, profiles, expected, work, workers, kill, args.frames_storage)
            res[(workers, kill)] = f
            parts = ", ".join(f"{k} {v:.2f}" for k, v in f["cpu_ms"].items())
            parts_h = ", ".join(f"{k} {v:.2f}" for k, v in f["cpu_ms_handled"].items())
            kept = f["dropped"] == 0 and not f["kernel_drops"] and f["p99_ms"] < LATENCY_LIMIT_MS if not kill else None
            print(f"N={n} fleet {workers} worker(s){' + kill' if kill else ''}: {f['fleet_cpu_ms']:.2f} ms CPU per vehicle-second offered "
                  f"({parts}); {f['fleet_cpu_ms_handled']:.2f} per vehicle-second handled ({parts_h}); dropped {f['dropped']} (+{f['kernel_drops']} kernel), p99 {f['p99_ms']:.1f} ms"
                  + ("" if kill else f", {'keeps up' if kept else 'FALLS BEHIND'}")
                  + f"; ingest {f['ingest']['batches']} batches, {f['ingest']['bytes_published'] / f['sent_s'] / 1e6:.2f} MB/s")
        f2, fk = res[(2, False)], res[(2, True)]
        kept2 = f2["dropped"] == 0 and not f2["kernel_drops"] and f2["p99_ms"] < LATENCY_LIMIT_MS
        key = lambda w: (int(w["sysid"]), round(float(w["t_boot_s"]), 3))  # noqa: E731
        ref_keys = {(sid, round(float(t), 3)) for sid in range(1, n + 1) for t in offline}
        mon_keys = {key(w) for w in mon["warnings"]}
        read_keys = {key(w) for w in fk["read"]}
        read_ids = {w["id"] for w in fk["read"]}
        missing = ref_keys - read_keys
        published_not_read = {w["id"] for w in fk["journal"]} - read_ids
        lost = len(missing) + len(published_not_read)
        dups = len(fk["read"]) - len(read_ids)
        print(f"N={n} kill run: the stream must raise {len(ref_keys)} (offline), the live monitor raised {len(mon_keys)} "
              f"({len(ref_keys - mon_keys)} of them missing, {len(mon_keys - ref_keys)} others); the restarted reader got "
              f"{len(read_keys)} ({dups} delivered twice): {len(missing)} missing, {len(published_not_read)} acknowledged "
              f"by the broker but not read, {len(read_keys - ref_keys)} not in the offline scoring"
              + ("" if ref_keys else "; NO WARNING to lose: warnings_lost is not meaningful"))
        if kept2:
            best = max(best, n)
        last = (f2, mon, lost)
    f2, mon, lost = last
    print(f"bench time {time.monotonic() - t_bench:.0f} s; work files in {work}")
    print(f"fleet_cpu_per_vehicle_ms={f2['fleet_cpu_ms_handled']:.3f} monitor_cpu_per_vehicle_ms={mon['cpu_ms_handled']:.3f} "
          f"vehicles_kept_up={best} p99_latency_ms={f2['p99_ms']:.2f} warnings_lost={lost}")


if __name__ == "__main__":
    main()
