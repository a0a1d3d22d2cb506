"""Live-monitor benchmark: one `skydrift monitor` process, N vehicles at 50 Hz each on loopback.

A recorded flight (a PX4 SITL .tlog from the team's shared data when present,
else a seeded synthetic flight) is replayed at real-time pace under N distinct
MAVLink system ids by a sender in this process; the monitor runs as a separate
process (`skydrift monitor udpin:127.0.0.1:PORT --all-vehicles --read-only`).
N is ramped up; for each N the bench counts

* dropped samples: aligned samples the monitor produced (scored + skipped as
  on-ground) versus what the same packets give offline, per vehicle, plus the
  datagrams the kernel dropped on the monitor's socket (/proc/net/udp ``drops``);
* latency: for every sample, the time from the arrival of the message that
  completed it (kernel receive timestamp, SO_TIMESTAMP, so time spent queued in
  the socket buffer counts) to the detector's result for it; p50 / p99 / max.

Each vehicle's messages of one 20 ms cycle go out as one UDP datagram (PX4's
MAVLink module also batches a loop iteration's messages), vehicles spread over
the cycle.  The replay carries the streams the monitor uses (``--streams
required``, default: the ones it requests with MAV_CMD_SET_MESSAGE_INTERVAL,
plus HEARTBEAT and EXTENDED_SYS_STATE) or everything the vehicle sent
(``--streams all``).  Packets are re-addressed to another system id by
rewriting the sysid byte and patching the CRC (X.25 is affine, so the CRC
change only depends on the packet length and the byte change).

Priority: the sender and the monitor run at nice -10 when allowed (``--nice``),
because the bench measures the monitor, not the other jobs of a shared machine
(the load average is printed; a monitor starved of CPU falls behind whatever
its own cost).  The monitor's CPU use per second of stream is printed too.

Socket buffer: the monitor asks for an 8 MiB UDP receive buffer (``--rcvbuf``);
Linux caps it at ``net.core.rmem_max`` (``sysctl -w net.core.rmem_max=8388608``
to raise the cap; the size obtained is printed).

A run *keeps up* when no sample was dropped and the p99 latency stays under
``--latency-limit-ms`` (50 ms): with an 8 MiB buffer a monitor that falls
behind absorbs a run of a few seconds without losing a datagram, the backlog
only shows as latency, and it would lose samples in a longer run.  After the
ramp, N is refined by bisection between the last N that kept up and the first
that did not (time permitting).

Last line: ``max_vehicles=<int> p99_latency_ms=<float>``: the largest N that
kept up (no dropped sample, not falling behind), and the p99 latency at that N.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("SKYDRIFT_SHARED", REPO.parent / "shared"))
CYCLE_S = 0.02
MAX_SYSID = 254  # MAVLink system ids are 1..255, 255 being the ground station by convention


# -- source flight -------------------------------------------------------------------------------
def _required_types() -> set[str]:
    from skydrift.commands.monitor import _streams_to_request

    return set(_streams_to_request(autopilot=12)) | {"HEARTBEAT", "EXTENDED_SYS_STATE"}  # PX4


def load_tlog_packets(path: Path, start_s: float, duration_s: float, streams: str) -> list[tuple[float, bytes]]:
    """(t_rel_s, packet) of the vehicle (first autopilot) between start_s and start_s + duration_s."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path))
    wanted = _required_types() if streams == "required" else None
    out = []
    t0 = None
    vehicle = None
    while (m := conn.recv_msg()) is not None:
        if m.get_type() == "BAD_DATA":
            continue
        if t0 is None:
            t0 = m._timestamp
        if vehicle is None and m.get_type() == "HEARTBEAT" and m.autopilot != 8:
            vehicle = (m.get_srcSystem(), m.get_srcComponent())
        if vehicle is None or (m.get_srcSystem(), m.get_srcComponent()) != vehicle:
            continue
        t = m._timestamp - t0
        if t < start_s:
            continue
        if t >= start_s + duration_s:
            break
        if wanted is not None and m.get_type() not in wanted:
            continue
        out.append((t - start_s, bytes(m.get_msgbuf())))
    return out


def sim_packets(start_s: float, duration_s: float, streams: str, seed: int) -> list[tuple[float, bytes]]:
    """A hover flown by the built-in simulator, as the packets it streams, between start_s and start_s + duration_s."""
    from skydrift.sim import simulate
    from skydrift.telemetry.link import FastParser

    flight = simulate("hover", seed=seed, duration_s=start_s + duration_s + 5.0)
    wanted = _required_types() if streams == "required" else None
    parser = FastParser()
    out = []
    t0 = None
    for t_us, pkt in flight.mavlink_packets():
        t0 = t_us if t0 is None else t0
        t = (t_us - t0) * 1e-6 - start_s
        if t < 0:
            continue
        if t >= duration_s:
            break
        msgs = parser.parse(pkt)
        if wanted is None or (msgs and msgs[0].get_type() in wanted):
            out.append((t, pkt))
    return out


def synthetic_packets(duration_s: float, seed: int) -> list[tuple[float, bytes]]:
    """A seeded model flight as PX4-like MAVLink (ATTITUDE_QUATERNION, ATTITUDE_TARGET, LOCAL_POSITION_NED, 1 Hz HEARTBEAT)."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    from skydrift.synthetic import model_flight

    f = model_flight(n=int(duration_s / CYCLE_S), dt_s=CYCLE_S, seed=seed, noise_scale=0.002)
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for i in range(len(f)):
        t = float(f.t_s[i])
        tb = int(round((t + 100.0) * 1e3))
        if i % 50 == 0:
            out.append((t, mavlink2.MAVLink_heartbeat_message(2, 12, 0x81, 0, 4, 3).pack(enc)))
        q, w, sp = f.q_nb[i], f.omega_frd_rad_s[i], np.nan_to_num(f.rate_sp_frd_rad_s[i])
        out.append((t, mavlink2.MAVLink_attitude_quaternion_message(tb, *map(float, q), *map(float, w)).pack(enc)))
        out.append((t, mavlink2.MAVLink_attitude_target_message(tb, 0x80, [float(x) for x in q], *map(float, sp), float(f.thrust[i])).pack(enc)))
        out.append((t, mavlink2.MAVLink_local_position_ned_message(tb, *map(float, f.pos_ned_m[i]), *map(float, f.vel_ned_m_s[i])).pack(enc)))
    return out


def make_profile(source: str, path: Path | None, out: Path) -> Path:
    from skydrift.calibration import calibrate

    if source == "tlog":
        from skydrift.alignment.logs import read_tlog

        flights = [read_tlog(p).samples for p in sorted(path.parent.glob("hover_nominal_0[23].tlog"))] or [read_tlog(path).samples]
    elif source == "sim":
        from skydrift.sim import simulate
        from skydrift.sim.mavlink_out import write_tlog
        from skydrift.alignment.logs import read_tlog

        flights = []
        for seed in (101, 102):
            p = out.parent / f"nominal_{seed}.tlog"
            write_tlog(p, simulate("hover", seed=seed).mavlink_packets())
            flights.append(read_tlog(p).samples)
    else:
        from skydrift.synthetic import model_flight

        flights = [model_flight(n=3000, dt_s=CYCLE_S, seed=s, noise_scale=0.002) for s in (11, 12)]
    import logging

    logging.getLogger("skydrift.calibration").setLevel(logging.ERROR)
    return calibrate(flights, vehicle="x500").save(out)


# -- re-addressing packets (sysid byte + CRC patch) ----------------------------------------------
def _x25(data: bytes) -> int:
    crc = 0xFFFF
    for b in data:
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


_DELTA: dict[tuple[int, int], np.ndarray] = {}


def _crc_delta(n: int, pos: int) -> np.ndarray:
    """CRC change (uint16, per xor value 0..255) when covered byte ``pos`` of an ``n``-byte run changes."""
    key = (n, pos)
    if key not in _DELTA:
        zero = _x25(bytes(n))
        tab = np.zeros(256, dtype=np.uint16)
        for x in range(256):
            d = bytearray(n)
            d[pos] = x
            tab[x] = _x25(bytes(d)) ^ zero
        _DELTA[key] = tab
    return _DELTA[key]


class Cycle:
    """One 20 ms bin of the flight as a template datagram that can be re-addressed for many vehicles."""

    def __init__(self, packets: list[bytes]) -> None:
        self.template = np.frombuffer(b"".join(packets), dtype=np.uint8).copy()
        sys_pos, crc_pos, tabs, orig = [], [], [], []
        off = 0
        for p in packets:
            if p[0] == 0xFD:
                hdr, sp = 10, 5
                if p[2] & 0x01:
                    raise ValueError("signed packets cannot be re-addressed")
            else:
                hdr, sp = 6, 3
            ln = p[1]
            n = hdr - 1 + ln + 1  # covered by the CRC: header after STX, payload, crc_extra
            sys_pos.append(off + sp)
            crc_pos.append(off + hdr + ln)
            tabs.append(_crc_delta(n, sp - 1))
            orig.append(p[sp])
            off += len(p)
        self.sys_pos = np.array(sys_pos)
        self.crc_pos = np.array(crc_pos)
        self.tabs = np.stack(tabs) if tabs else np.zeros((0, 256), dtype=np.uint16)
        self.orig = np.array(orig, dtype=np.uint8)

    def for_vehicles(self, sysids: np.ndarray) -> np.ndarray:
        """(N, len) uint8: the datagram for each system id."""
        m = np.tile(self.template, (len(sysids), 1))
        if not len(self.sys_pos):
            return m
        m[:, self.sys_pos] = sysids[:, None]
        x = (self.orig[None, :] ^ sysids[:, None].astype(np.uint8)).astype(np.intp)
        delta = self.tabs[np.arange(len(self.sys_pos))[None, :], x]  # (N, k)
        lo = m[:, self.crc_pos].astype(np.uint16) | (m[:, self.crc_pos + 1].astype(np.uint16) << 8)
        crc = lo ^ delta
        m[:, self.crc_pos] = (crc & 0xFF).astype(np.uint8)
        m[:, self.crc_pos + 1] = (crc >> 8).astype(np.uint8)
        return m


def make_cycles(packets: list[tuple[float, bytes]]) -> list[tuple[float, Cycle]]:
    bins: dict[int, list[bytes]] = {}
    for t, p in packets:
        bins.setdefault(int(t / CYCLE_S + 1e-6), []).append(p)  # 1e-6: a stamp on a cycle boundary stays in its cycle
    return [(k * CYCLE_S, Cycle(v)) for k, v in sorted(bins.items())]


def self_check(cycles: list[tuple[float, Cycle]]) -> None:
    """Re-addressed packets must decode (CRC valid) with the new system id."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    ids = np.array([2, 77, 254])
    for _, c in cycles[:20]:
        m = c.for_vehicles(ids)
        for row, sid in zip(m, ids):
            parser = mavlink2.MAVLink(None)
            msgs = parser.parse_buffer(row.tobytes()) or []
            assert len(msgs) == len(c.sys_pos), "re-addressed packets failed to decode"
            assert all(x.get_type() != "BAD_DATA" and x.get_srcSystem() == sid for x in msgs)


def expected_samples(packets: list[tuple[float, bytes]]) -> int:
    """Aligned samples the packets give offline (per vehicle)."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    from skydrift.alignment import MavlinkAligner

    parser = mavlink2.MAVLink(None)
    al = MavlinkAligner(t0_s=0.0)
    for t, p in packets:
        for m in parser.parse_buffer(p) or []:
            al.update(m, t)
    return al.stats.samples


# -- one run -------------------------------------------------------------------------------------
def udp_rcvbuf_errors() -> int:
    try:
        lines = Path("/proc/net/snmp").read_text().splitlines()
    except OSError:
        return -1
    rows = [line.split() for line in lines if line.startswith("Udp:")]
    if len(rows) < 2:
        return -1
    head, vals = rows[0], rows[1]
    return int(vals[head.index("RcvbufErrors")]) if "RcvbufErrors" in head else -1


def socket_drops(port: int) -> int | None:
    """Datagrams the kernel dropped on the UDP socket bound to ``port`` (/proc/net/udp), None if unknown."""
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return None
    for line in lines:
        f = line.split()
        if len(f) >= 13 and int(f[1].split(":")[1], 16) == port:
            return int(f[-1])
    return None


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (s), NaN if unknown."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def run_once(n: int, cycles, profile: Path, expected: int, workdir: Path, groups: int = 10) -> dict:
    port = _free_port()
    stats_path = workdir / f"stats_{n}.json"
    cmd = [sys.executable, "-c", "from skydrift.cli import main; main()", "monitor", f"udpin:127.0.0.1:{port}",
           "--profile", str(profile), "--all-vehicles", "--read-only", "--no-live", "--exit-on-idle", "1.5",
           "--heartbeat-timeout", "60", "--stats-json", str(stats_path), "--rcvbuf", str(8 << 20),
           "--jsonl", str(workdir / f"warnings_{n}.jsonl")]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    ready = threading.Event()
    lines: list[str] = []

    def _read():
        for line in proc.stderr:
            lines.append(line.rstrip())
            if "waiting for a vehicle HEARTBEAT" in line:
                ready.set()

    threading.Thread(target=_read, daemon=True).start()
    if not ready.wait(60):
        proc.kill()
        raise RuntimeError("monitor did not start:\n" + "\n".join(lines))
    sysids = np.arange(1, n + 1)
    rng = np.random.default_rng(n)
    phase = rng.permutation(n) % groups  # vehicles spread over the cycle
    group_rows = [np.flatnonzero(phase == g) for g in range(groups)]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
    dest = ("127.0.0.1", port)
    err0 = udp_rcvbuf_errors()
    cpu0 = cpu_seconds(proc.pid)
    t_start = time.monotonic() + 0.1
    late = []
    for t_rel, cyc in cycles:
        dgrams = cyc.for_vehicles(sysids)
        for g, rows in enumerate(group_rows):
            due = t_start + t_rel + g * CYCLE_S / groups
            d = due - time.monotonic()
            if d > 0:
                time.sleep(d)
            else:
                late.append(-d)
            for r in rows:
                sock.sendto(dgrams[r].tobytes(), dest)
    send_s = time.monotonic() - t_start
    cpu = (cpu_seconds(proc.pid) - cpu0) / send_s
    sock.close()
    time.sleep(0.5)  # let the monitor drain its socket, then read its drop counter while it is open
    drops = socket_drops(port)
    try:
        proc.wait(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    err1 = udp_rcvbuf_errors()
    st = json.loads(stats_path.read_text())
    mon = st["monitor"]
    got = {int(k): v["samples"] + v["skipped_ground"] for k, v in mon["vehicles"].items()}
    dropped = sum(max(0, expected - got.get(int(s), 0)) for s in sysids)
    lat_ms = (mon["latency_p50_ms"], mon["latency_p99_ms"], mon["latency_max_ms"])
    return {
        "n": n,
        "dropped": dropped,
        "kernel_drops": drops,
        "host_rcvbuf_errors": (err1 - err0) if err0 >= 0 and err1 >= 0 else None,
        "samples": sum(got.values()),
        "expected": expected * n,
        "p50_ms": lat_ms[0],
        "p99_ms": lat_ms[1],
        "max_ms": lat_ms[2],
        "send_s": send_s,
        "monitor_cpu": cpu,
        "sender_late_p99_ms": float(np.percentile(late, 99) * 1e3) if late else 0.0,
        "rcvbuf": st["link"].get("rcvbuf_bytes"),
        "kernel_timestamps": st["link"].get("kernel_timestamps"),
        "warnings": mon["warnings"],
        "errors": mon["errors"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tlog", type=Path, default=None, help="flight to replay (default: shared hover_imu_bias_gyro_x_01.tlog if present)")
    ap.add_argument("--source", choices=("auto", "tlog", "sim", "synthetic"), default="auto",
                    help="auto: the shared PX4 SITL tlog when present, else the built-in simulator")
    ap.add_argument("--streams", choices=("required", "all"), default="required")
    ap.add_argument("--duration", type=float, default=12.0, help="flight seconds replayed per N (s)")
    ap.add_argument("--start", type=float, default=None, help="start of the replayed slice in the tlog (s since its first packet)")
    ap.add_argument("--ramp", default="25,50,100,150,200,250", help="values of N to try, increasing")
    ap.add_argument("--max-time", type=float, default=240.0, help="stop ramping after this long (s)")
    ap.add_argument("--latency-limit-ms", type=float, default=50.0)
    ap.add_argument("--nice", type=int, default=-10,
                    help="scheduling niceness of the sender and the monitor (negative needs root; 0 = leave it)")
    args = ap.parse_args()
    if args.nice:
        try:
            os.nice(args.nice)
            print(f"sender and monitor run at nice {os.nice(0)} (so that other jobs on the machine do not starve them; --nice 0 to not)")
        except OSError as exc:
            print(f"could not change the niceness ({exc}); running at nice {os.nice(0)}")

    t_bench = time.monotonic()
    tlog = args.tlog
    source = args.source
    if tlog is None and source in ("auto", "tlog"):
        cand = SHARED / "data" / "px4sitl" / "hover_imu_bias_gyro_x_01.tlog"
        tlog = cand if cand.is_file() else None
        if tlog is None and source == "tlog":
            sys.exit(f"no tlog: {cand} is absent; give --tlog PATH")
    if source == "auto":
        source = "tlog" if tlog is not None else "sim"
    work = Path(tempfile.mkdtemp(prefix="skydrift_bench_live_"))
    if source == "sim":
        start = 20.0 if args.start is None else args.start
        packets = sim_packets(start, args.duration, args.streams, seed=21)
        profile = make_profile("sim", None, work / "profile.json")
        print(f"source: built-in simulator, hover from {start:.1f} s, {args.duration:g} s, streams={args.streams}: {len(packets)} packets")
    elif source == "tlog":
        start = args.start
        if start is None:
            side = tlog.with_suffix(".json")
            start = 25.0
            if side.is_file():
                times = json.loads(side.read_text()).get("times", {})
                t_on = (times.get("t_on") or {}).get("tlog_rel_s")
                reached = (times.get("reached_10m") or {}).get("tlog_rel_s")
                start = (t_on + 5.0 - args.duration) if t_on is not None else ((reached or 20.0) + 5.0)
        packets = load_tlog_packets(tlog, start, args.duration, args.streams)
        profile = make_profile("tlog", tlog, work / "profile.json")
        print(f"source: {tlog.name} from {start:.1f} s, {args.duration:g} s, streams={args.streams}: {len(packets)} packets")
    else:
        packets = synthetic_packets(args.duration, seed=21)
        profile = make_profile("synthetic", None, work / "profile.json")
        print(f"source: synthetic model flight, {args.duration:g} s: {len(packets)} packets")
    cycles = make_cycles(packets)
    self_check(cycles)
    expected = expected_samples(packets)
    msg_rate = len(packets) / args.duration
    print(f"per vehicle: {expected} aligned samples, {msg_rate:.0f} messages/s in {len(cycles)} datagrams of one 20 ms cycle each")
    print(f"load average at start: {os.getloadavg()[0]:.2f} (other processes on this {os.cpu_count()}-CPU machine compete with the monitor)")
    print(f"{'N':>5} {'dropped':>8} {'kernel':>7} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'sender late p99':>16} {'warnings':>8} {'monitor CPU':>11}")
    results = []

    def keeps_up(r: dict) -> bool:
        return r["dropped"] == 0 and not (r["kernel_drops"] or 0) and r["p99_ms"] < args.latency_limit_ms

    def try_n(n: int) -> dict:
        r = run_once(n, cycles, profile, expected, work)
        results.append(r)
        print(f"{n:>5} {r['dropped']:>8} {str(r['kernel_drops']):>7} {r['p50_ms']:>8.2f} {r['p99_ms']:>8.2f} {r['max_ms']:>8.1f} "
              f"{r['sender_late_p99_ms']:>13.2f} ms {r['warnings']:>8} {r['monitor_cpu']:>10.0%}  {'keeps up' if keeps_up(r) else 'FALLS BEHIND'}")
        return r

    good, bad = 0, None
    for n in [min(int(x), MAX_SYSID) for x in args.ramp.split(",")]:
        if time.monotonic() - t_bench > args.max_time:
            print(f"time budget of {args.max_time:g} s used: stopping the ramp")
            break
        if keeps_up(try_n(n)):
            good = n
        else:
            bad = n
            break
    # refine between the last N that kept up and the first that did not
    while bad is not None and bad - good > max(10, good // 8) and time.monotonic() - t_bench < args.max_time:
        mid = (good + bad) // 2
        if keeps_up(try_n(mid)):
            good = mid
        else:
            bad = mid
    if results:
        print(f"UDP receive buffer obtained by the monitor: {results[0]['rcvbuf']} bytes; kernel receive timestamps: {results[0]['kernel_timestamps']}")
    best = max((r for r in results if keeps_up(r)), key=lambda r: r["n"], default=None)
    print(f"bench time {time.monotonic() - t_bench:.0f} s; work files in {work}")
    if best is None:
        print("max_vehicles=0 p99_latency_ms=nan")
    else:
        print(f"max_vehicles={best['n']} p99_latency_ms={best['p99_ms']:.2f}")


if __name__ == "__main__":
    main()
