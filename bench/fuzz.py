"""Fuzz bench: the MAVLink frame decoder and the three log readers, on crafted and mutated input.

Decoder (``skydrift.telemetry.mavlink_frames.FastParser``): ``--decoder-cases`` seeded cases
(default 1,000,000) of random bytes, valid frames with hostile junk in between (checked:
every valid frame must come back; a missing one is counted in ``lost_frames``), mutated
valid streams parsed as one datagram or as a stream cut at random read boundaries, and every
500th case a large crafted datagram (up to 65,000 bytes of start markers and plausible
headers: the worst case of resynchronisation).  When atheris is installed, a coverage-guided
run of ``--atheris-runs`` inputs is added (in a child process: libFuzzer exits the process
when done).  Any exception is a crash; a case over ``--hang-s`` is a hang.
``worst_us_per_byte`` is the worst decode time per byte over the cases of at least 1 KiB
(below that the fixed cost of a call dominates), in CPU time of the process (other load on
the machine does not count), a new worst re-timed as the best of 3.  Reference numbers on valid traffic:
µs/frame of FastParser and of pymavlink's ``parse_buffer`` on the same stream.

Logs (``skydrift.telemetry.logs.read_log``): ``--log-cases`` mutated files (default 10,000)
of each format (tlog, ulog, dataflash), made from the first ``--log-bytes`` of the small logs
in tests/data and, when present, of ../shared/data/real: bit flips, interesting bytes,
truncation, deleted/duplicated/inserted stretches.  The only allowed failure is
``TelemetryError``; anything else is a crash, summarised by (format, exception, where).

    python bench/fuzz.py [--decoder-cases N] [--log-cases N] [--seed 0] [--atheris-runs N]

The last line is ``cases=N crashes=N hangs=N worst_us_per_byte=X``.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import logging
import lzma
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
SHARED = Path(os.environ.get("SKYDRIFT_SHARED", REPO.parent / "shared")) / "data"

from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from skydrift.errors import TelemetryError  # noqa: E402
from skydrift.telemetry.mavlink_frames import FastParser, _vector_tables  # noqa: E402

HOSTILE = bytes([0xFD, 0xFE, 0x00, 0x01, 0x1E, 0xFF, 0x09, 0x21, 0xFD, 0xFE])
INTERESTING = [0x00, 0xFF, 0x7F, 0x80, 0xFD, 0xFE, 0x01]


class Hang(Exception):
    """Raised by the interval timer when one case runs over its budget."""


def _on_alarm(signum, frame):  # noqa: ARG001
    raise Hang()


def _frame_pool(seed: int) -> list[bytes]:
    rng = random.Random(seed)
    out = []
    for i in range(400):
        enc = mavlink2.MAVLink(None, srcSystem=rng.randint(1, 255), srcComponent=rng.randint(0, 255))
        enc.seq = i % 256
        k = i % 6
        f = [rng.uniform(-100, 100) for _ in range(8)]
        if k == 0:
            m = mavlink2.MAVLink_heartbeat_message(2, 12, 0x81, 0, 4, 3)
        elif k == 1:
            m = mavlink2.MAVLink_attitude_message(i, *f[:6])
        elif k == 2:
            m = mavlink2.MAVLink_statustext_message(4, bytes(rng.randrange(32, 127) for _ in range(rng.randint(1, 50))))
        elif k == 3:
            m = mavlink2.MAVLink_actuator_output_status_message(i, 4, [rng.uniform(900, 2000) for _ in range(32)])
        elif k == 4:
            m = mavlink2.MAVLink_local_position_ned_message(i, *f[:6])
        else:
            m = mavlink2.MAVLink_highres_imu_message(i, *f, 0, 0, 0, 0, 0, 0)
        if i % 5 == 0:
            enc.signing.secret_key = bytes(32)
            enc.signing.sign_outgoing = True
            enc.signing.timestamp = 10**9 + i
        out.append(m.pack(enc, force_mavlink1=(i % 7 == 0 and k in (0, 1, 4))))
    return out


def _mutate(data: bytes, rng: random.Random) -> bytes:
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        if not b:
            break
        op = rng.randrange(7)
        j = rng.randrange(len(b))
        if op == 0:
            b[j] ^= 1 << rng.randrange(8)
        elif op == 1:
            b[j] = rng.choice(INTERESTING)
        elif op == 2:
            del b[j:]
        elif op == 3:
            del b[j : j + rng.randint(1, 64)]
        elif op == 4:
            b[j:j] = b[j : j + rng.randint(1, 64)]
        elif op == 5:
            b[j:j] = rng.randbytes(rng.randint(1, 32))
        else:
            b[j:j] = bytes(rng.choices(HOSTILE, k=rng.randint(1, 300)))
    return bytes(b)


def _big_crafted(rng: random.Random, pool: list[bytes]) -> bytes:
    n = rng.randint(4096, 65000)
    kind = rng.randrange(5)
    if kind == 0:  # one marker repeated
        return bytes([rng.choice((0xFD, 0xFE))]) * n
    if kind == 1:  # a valid frame behind many markers, repeated (the crafted datagram)
        unit = bytes([0xFD]) * rng.randint(1, 300) + rng.choice(pool)
        return (unit * (n // len(unit) + 1))[:n]
    if kind == 2:  # a short hostile pattern repeated: plausible headers at a fixed stride
        unit = bytes(rng.choices(HOSTILE, k=rng.randint(1, 12)))
        return (unit * (n // len(unit) + 1))[:n]
    if kind == 3:
        return bytes(rng.choices(HOSTILE, k=n))
    return rng.randbytes(n)


class Tally:
    """Cases, crashes (summarised), hangs, worst cost per byte."""

    def __init__(self) -> None:
        self.cases = 0
        self.crashes: collections.Counter = collections.Counter()
        self.examples: dict = {}
        self.hangs = 0
        self.worst_us_per_byte = 0.0
        self.worst_case = ""  # what the worst case was (for a look at it)
        self.lost_frames = 0

    def crash(self, key: tuple, exc: BaseException) -> None:
        tb = traceback.extract_tb(exc.__traceback__)
        where = f"{Path(tb[-1].filename).name}:{tb[-1].lineno} {tb[-1].name}" if tb else "?"
        k = key + (type(exc).__name__, where)
        self.crashes[k] += 1
        self.examples.setdefault(k, str(exc)[:160])


def _time_parse(data: bytes, final: bool, chunks) -> float:
    p = FastParser()
    t = time.process_time()
    if chunks is None:
        p.parse(data, final=final)
    else:
        for c in chunks:
            p.parse(c)
    return time.process_time() - t


def fuzz_decoder(n_cases: int, seed: int, hang_s: float, tally: Tally) -> None:
    _vector_tables()  # built once per process (~0.2 s): not a per-input cost
    rng = random.Random(seed)
    pool = _frame_pool(seed)
    t0 = time.monotonic()
    for case in range(n_cases):
        kind = case % 4
        want: list[bytes] = []
        final = True
        chunks = None
        if case % 500 == 499:
            data = _big_crafted(rng, pool)
        elif kind == 0:
            data = rng.randbytes(min(int(rng.expovariate(1 / 120)), 4000))
        elif kind == 1:
            want = rng.sample(pool, rng.randint(1, 6))
            parts = []
            for f in want:
                if rng.random() < 0.6:
                    parts.append(bytes(rng.choices(HOSTILE, k=rng.randint(0, 40))))
                parts.append(f)
            data = b"".join(parts)
        elif kind == 2:
            data = _mutate(b"".join(rng.sample(pool, rng.randint(1, 6))), rng)
        else:
            data = _mutate(b"".join(rng.sample(pool, rng.randint(2, 8))), rng)
            final = False
            cuts = sorted(rng.sample(range(len(data) + 1), min(3, len(data) + 1)))
            chunks = [data[a:b] for a, b in zip([0] + cuts, cuts + [len(data)])]
        signal.setitimer(signal.ITIMER_REAL, hang_s)
        try:
            p = FastParser()
            t = time.process_time()  # CPU time: the machine's other load does not count as cost
            if chunks is None:
                out = p.parse(data, final=final)
            else:
                out = []
                for c in chunks:
                    out += p.parse(c)
            dt = time.process_time() - t
        except Hang:
            tally.hangs += 1
            continue
        except Exception as exc:  # noqa: BLE001 - that is what we count
            tally.crash(("decoder",), exc)
            continue
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            tally.cases += 1
        if len(data) >= 1024 and dt * 1e6 / len(data) > tally.worst_us_per_byte:
            # a new worst: time it again (best of 3) so that a scheduler pause is not taken for cost
            dt = min([dt] + [_time_parse(data, final, chunks) for _ in range(2)])
            if dt * 1e6 / len(data) > tally.worst_us_per_byte:
                tally.worst_us_per_byte = dt * 1e6 / len(data)
                what = "crafted" if case % 500 == 499 else ("random", "frames+junk", "mutated", "mutated stream")[kind]
                tally.worst_case = (f"case {case} ({what}, {len(data)} bytes, {len(out)} frames out, "
                                    f"starts {data[:12].hex()})")
        if want:
            got = {bytes(m.get_msgbuf()) for m in out}
            tally.lost_frames += sum(1 for f in want if f not in got)
        if case and case % 100_000 == 0:
            print(f"  decoder: {case} cases, {time.monotonic() - t0:.0f} s, worst {tally.worst_us_per_byte:.3f} µs/byte",
                  flush=True)


def atheris_child(runs: int, out_path: str) -> None:
    """Run under atheris (coverage-guided); exceptions are caught and counted, stats written to out_path."""
    import atheris

    with atheris.instrument_imports():
        from skydrift.telemetry import mavlink_frames  # noqa: F401
    stats = {"cases": 0, "crashes": {}, "worst_us_per_byte": 0.0}

    def dump() -> None:
        Path(out_path).write_text(json.dumps(stats))

    def one(data: bytes) -> None:
        stats["cases"] += 1
        try:
            t = time.perf_counter()
            FastParser().parse(data, final=bool(data[:1]) and data[0] & 1 == 1)
            dt = time.perf_counter() - t
            if len(data) >= 1024:
                stats["worst_us_per_byte"] = max(stats["worst_us_per_byte"], dt * 1e6 / len(data))
        except Exception as exc:  # noqa: BLE001
            tb = traceback.extract_tb(exc.__traceback__)
            key = f"{type(exc).__name__} {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else type(exc).__name__
            stats["crashes"][key] = stats["crashes"].get(key, 0) + 1
        if stats["cases"] % 5000 == 0:
            dump()

    import atexit

    atexit.register(dump)
    atheris.Setup([sys.argv[0], f"-runs={runs}", "-max_len=8192", "-timeout=10", "-rss_limit_mb=4096"], one)
    try:
        atheris.Fuzz()
    finally:
        dump()


def run_atheris(runs: int, hang_s: float, tally: Tally) -> str:
    try:
        import atheris  # noqa: F401
    except ImportError:
        return "atheris not installed: skipped (pip install atheris)"
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "stats.json"
        proc = subprocess.run([sys.executable, __file__, "--atheris-child", str(out), "--atheris-runs", str(runs)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, timeout=max(600, runs // 100))
        if not out.exists():
            tally.hangs += 1 if "timeout" in proc.stderr.lower() else 0
            return f"atheris child failed (exit {proc.returncode}): {proc.stderr.strip().splitlines()[-1:]}"
        st = json.loads(out.read_text())
    if "ERROR: libFuzzer: timeout" in proc.stderr:
        tally.hangs += 1
    tally.cases += st["cases"]
    # (its timings are of coverage-instrumented code: not used for worst_us_per_byte)
    for k, v in st["crashes"].items():
        tally.crashes[("decoder/atheris", k)] += v
    return f"atheris: {st['cases']} coverage-guided cases, {sum(st['crashes'].values())} crashes"


def _log_bases(max_bytes: int) -> dict[str, list[tuple[str, bytes]]]:
    bases: dict[str, list[tuple[str, bytes]]] = {"tlog": [], "ulog": [], "dataflash": []}
    cands = sorted((REPO / "tests" / "data").glob("*.xz"))
    if SHARED.is_dir():
        real = SHARED / "real"
        for pat in ("*/*.tlog", "*/*.ulg", "*/*.BIN", "*/*.bin"):
            cands += sorted(real.glob(pat))[:3]
    for p in cands:
        name = p.name.lower().removesuffix(".xz")
        kind = "tlog" if name.endswith(".tlog") else "ulog" if name.endswith(".ulg") else "dataflash" if name.endswith(".bin") else None
        if kind is None:
            continue
        if p.name.endswith(".xz"):
            with lzma.open(p) as f:
                data = f.read(max_bytes)
        else:
            with open(p, "rb") as f:
                data = f.read(max_bytes)
        bases[kind].append((p.name, data))
    return bases


def fuzz_logs(n_cases: int, seed: int, max_bytes: int, hang_s: float, tally: Tally) -> list[str]:
    from skydrift.alignment.logs import read_log

    rng = random.Random(seed + 1)
    notes = []
    suffix = {"tlog": ".tlog", "ulog": ".ulg", "dataflash": ".bin"}
    with tempfile.TemporaryDirectory() as tmp, open(os.devnull, "w") as devnull:
        for kind, bases in _log_bases(max_bytes).items():
            if not bases:
                notes.append(f"{kind}: no base log found (tests/data, ../shared/data/real): skipped")
                continue
            path = Path(tmp) / f"case{suffix[kind]}"
            t0 = time.monotonic()
            n_err = 0
            for case in range(n_cases):
                name, base = bases[case % len(bases)]
                path.write_bytes(_mutate(base, rng) if case else base)
                signal.setitimer(signal.ITIMER_REAL, hang_s)
                try:
                    with contextlib.redirect_stdout(devnull):  # pymavlink prints each bad DataFlash header
                        read_log(path)
                except Hang:
                    tally.hangs += 1
                except TelemetryError:
                    n_err += 1
                except Exception as exc:  # noqa: BLE001 - that is what we count
                    tally.crash((kind,), exc)
                finally:
                    signal.setitimer(signal.ITIMER_REAL, 0)
                    tally.cases += 1
            notes.append(f"{kind}: {n_cases} mutated files of {', '.join(n for n, _ in bases)} "
                         f"({n_err} TelemetryError) in {time.monotonic() - t0:.0f} s")
            print("  " + notes[-1], flush=True)
    return notes


def valid_traffic_reference(seed: int) -> str:
    """µs per frame on valid traffic: FastParser vs pymavlink's parse_buffer (same datagrams)."""
    pool = _frame_pool(seed)
    dgrams = [b"".join(pool[i : i + 3]) for i in range(0, len(pool), 3)] * 25
    n_frames = sum(len(mavlink2.MAVLink(None).parse_buffer(d) or []) for d in dgrams[: len(pool) // 3]) * 25
    best = {}
    for name in ("fast", "pymavlink"):
        times = []
        for _ in range(5):
            t = time.process_time()
            if name == "fast":
                p = FastParser()
                for d in dgrams:
                    p.parse(d, final=True)
            else:
                m = mavlink2.MAVLink(None)
                m.robust_parsing = True
                for d in dgrams:
                    m.parse_buffer(d)
            times.append(time.process_time() - t)
        best[name] = min(times) * 1e6 / n_frames
    return f"valid traffic: FastParser {best['fast']:.2f} µs/frame, pymavlink parse_buffer {best['pymavlink']:.2f} µs/frame"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--decoder-cases", type=int, default=1_000_000)
    ap.add_argument("--atheris-runs", type=int, default=100_000)
    ap.add_argument("--log-cases", type=int, default=10_000)
    ap.add_argument("--log-bytes", type=int, default=24_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hang-s", type=float, default=2.0)
    ap.add_argument("--atheris-child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.atheris_child:
        atheris_child(args.atheris_runs, args.atheris_child)
        return
    logging.disable(logging.WARNING)  # readers log each skipped record once; not the point here
    signal.signal(signal.SIGALRM, _on_alarm)
    tally = Tally()
    print(valid_traffic_reference(args.seed), flush=True)
    t0 = time.monotonic()
    fuzz_decoder(args.decoder_cases, args.seed, args.hang_s, tally)
    print(f"decoder: {tally.cases} cases in {time.monotonic() - t0:.0f} s, lost_frames={tally.lost_frames}; "
          f"worst {tally.worst_us_per_byte:.3f} µs/byte: {tally.worst_case}", flush=True)
    if args.atheris_runs > 0:
        print(run_atheris(args.atheris_runs, args.hang_s, tally), flush=True)
    fuzz_logs(args.log_cases, args.seed, args.log_bytes, max(args.hang_s, 10.0), tally)
    for k, v in tally.crashes.most_common():
        print(f"crash x{v}: {' | '.join(k)}: {tally.examples.get(k, '')}")
    print(f"cases={tally.cases} crashes={sum(tally.crashes.values())} hangs={tally.hangs} "
          f"worst_us_per_byte={tally.worst_us_per_byte:.3f}")


if __name__ == "__main__":
    main()
