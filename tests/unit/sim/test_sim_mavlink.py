"""MAVLink output: the tlog parses in pymavlink at the stated rates, decodes to ``flight.telemetry``,
same seed -> identical files, live UDP delivers every packet."""

from __future__ import annotations

import collections
import gzip
import json
import socket
import struct
import threading

import numpy as np
import pytest
from pymavlink import mavutil

from skydrift.sim import simulate
from skydrift.sim.mavlink_out import stream_udp, write_tlog

FIFTY_HZ = ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "HIGHRES_IMU", "SCALED_IMU", "ATTITUDE_TARGET",
            "SERVO_OUTPUT_RAW", "ACTUATOR_OUTPUT_STATUS")


@pytest.fixture(scope="module")
def written(tmp_path_factory, square_nominal):
    out = tmp_path_factory.mktemp("sim")
    paths = square_nominal.write(out)
    return square_nominal, paths


def _read(path):
    conn = mavutil.mavlink_connection(str(path))
    msgs = collections.defaultdict(list)
    while True:
        m = conn.recv_match()
        if m is None:
            break
        msgs[m.get_type()].append(m)
    return msgs


def test_tlog_parses_with_the_stated_rates(written):
    flight, paths = written
    msgs = _read(paths["tlog"])
    assert "BAD_DATA" not in msgs
    dur = flight.duration_s
    for name in FIFTY_HZ:
        ms = msgs[name]
        assert len(ms) == len(flight.telemetry), name
        t = np.array([m._timestamp for m in ms])
        # 50 Hz within the last frame's scheduling latency (<= 8 ms over the flight)
        assert (len(t) - 1) / (t[-1] - t[0]) == pytest.approx(50.0, rel=0.008 / dur), name
    assert len(msgs["ESTIMATOR_STATUS"]) == int(dur * 10) + 1 == len(msgs["ODOMETRY"])
    assert len(msgs["HEARTBEAT"]) == int(dur) + 1 and len(msgs["EXTENDED_SYS_STATE"]) == int(dur) + 1
    hb = msgs["HEARTBEAT"][0]
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4 and hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
    assert msgs["EXTENDED_SYS_STATE"][0].landed_state == mavutil.mavlink.MAV_LANDED_STATE_IN_AIR
    assert all(m.get_header().mlen > 0 for m in msgs["LOCAL_POSITION_NED"][:3])


def test_tlog_records_have_8_byte_big_endian_unix_us(written):
    flight, paths = written
    raw = paths["tlog"].read_bytes()
    (ts,) = struct.unpack(">Q", raw[:8])
    assert ts == flight.meta["epoch_unix_us"] + flight.meta["first_time_boot_ms"] * 1000
    # every record: timestamp, then one unsigned MAVLink 2 packet (0xFD, payload length, ... 12 bytes framing)
    i, n, last = 0, 0, 0
    while i < len(raw):
        (ts,) = struct.unpack(">Q", raw[i:i + 8])
        assert raw[i + 8] == 0xFD and ts >= last
        last = ts
        i += 8 + raw[i + 9] + 12
        n += 1
    assert i == len(raw) and n == flight.meta.get("n_packets", n)


def test_decoding_the_tlog_gives_exactly_the_telemetry(written):
    """Decode by hand with a ground station's arithmetic: every value equals ``flight.telemetry``."""
    flight, paths = written
    msgs = _read(paths["tlog"])
    tel = flight.telemetry
    lp, aq, at, ao = (msgs[k] for k in ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ATTITUDE_TARGET", "ACTUATOR_OUTPUT_STATUS"))
    raw = paths["tlog"].read_bytes()
    t0 = struct.unpack(">Q", raw[:8])[0] * 1e-6
    assert np.array_equal(np.array([[m.x, m.y, m.z] for m in lp]), tel.pos_ned_m)
    assert np.array_equal(np.array([[m.vx, m.vy, m.vz] for m in lp]), tel.vel_ned_m_s)
    q = np.array([[m.q1, m.q2, m.q3, m.q4] for m in aq])
    assert np.abs(q - tel.q_nb).max() < 1e-7  # the field values; telemetry holds them normalized:
    n = np.sqrt(q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1] + q[:, 2] * q[:, 2] + q[:, 3] * q[:, 3])
    assert np.array_equal(q / np.where(q[:, 0] < 0, -n, n)[:, None], tel.q_nb)
    assert np.array_equal(np.array([[m.rollspeed, m.pitchspeed, m.yawspeed] for m in aq]), tel.omega_frd_rad_s)
    assert np.array_equal(np.array([m.thrust for m in at]), tel.thrust)
    assert np.array_equal(np.array([[m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate] for m in at]), tel.rate_sp_frd_rad_s)
    assert np.array_equal((np.array([m.actuator[:4] for m in ao]) - 1000.0) * 0.001, tel.motors)
    assert np.array_equal(np.array([m.time_boot_ms for m in lp]) * 0.001, tel.t_boot_s)
    assert np.array_equal(np.array([m._timestamp for m in lp]) - t0, tel.t_s)
    servo = np.array([[m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw] for m in msgs["SERVO_OUTPUT_RAW"]])
    assert np.abs((servo - 1000) / 1000 - tel.motors).max() <= 0.0005 + 1e-9
    es = msgs["ESTIMATOR_STATUS"]
    names = flight.estimator_ratio_names
    assert np.array_equal(np.array([[getattr(m, n) for n in names] for m in es]), flight.estimator_test_ratios)
    assert np.array_equal(np.array([m._timestamp for m in es]) - t0, flight.estimator_t_s)


def test_the_team_tlog_reader_decodes_the_same_samples(written):
    """``skydrift.alignment.logs.read_tlog`` (the ground-station path) gives the same numbers."""
    tlog = pytest.importorskip("skydrift.alignment.logs")
    flight, paths = written
    data = tlog.read_tlog(paths["tlog"])
    s, tel = data.samples, flight.telemetry
    assert len(s) > 0.5 * len(tel)  # the reader trims the ends of an airborne stretch, nothing else
    idx = np.searchsorted(tel.t_boot_s, s.t_boot_s)
    assert np.array_equal(tel.t_boot_s[idx], s.t_boot_s)
    for name in ("t_s", "pos_ned_m", "vel_ned_m_s", "q_nb", "omega_frd_rad_s", "thrust", "motors", "rate_sp_frd_rad_s"):
        assert np.array_equal(getattr(s, name), getattr(tel, name)[idx]), name
    # the IMU fields, once the reader takes them from SCALED_IMU (a reader that leaves them NaN is not wrong)
    for name in ("accel_frd_m_s2", "gyro_frd_rad_s", "imu_t_boot_s"):
        got = getattr(s, name, None)
        if got is not None and np.isfinite(got).any():
            assert np.array_equal(got, getattr(tel, name)[idx]), name
    assert np.array_equal(np.asarray(data.estimator_test_ratios), flight.estimator_test_ratios)
    assert np.array_equal(np.asarray(data.estimator_t_s), flight.estimator_t_s)


def test_imu_and_estimator_messages_decode_to_the_telemetry(written):
    """SCALED_IMU (mG, mrad/s) decodes to ``accel_frd_m_s2``/``gyro_frd_rad_s`` exactly; HIGHRES_IMU is the
    same reading minus the estimator's bias estimate; ESTIMATOR_STATUS.flags and ODOMETRY.reset_counter
    are the last ``est_flags``/``est_reset_count`` sent at or before each sample."""
    flight, paths = written
    msgs = _read(paths["tlog"])
    tel, tr = flight.telemetry, flight.truth
    si, hr = msgs["SCALED_IMU"], msgs["HIGHRES_IMU"]
    assert np.array_equal(np.array([[m.xacc, m.yacc, m.zacc] for m in si]) * 9.80665e-3, tel.accel_frd_m_s2)
    assert np.array_equal(np.array([[m.xgyro, m.ygyro, m.zgyro] for m in si]) * 1e-3, tel.gyro_frd_rad_s)
    assert np.array_equal(np.array([m.time_boot_ms for m in si]) * 0.001, tel.imu_t_boot_s)
    acc_hr = np.array([[m.xacc, m.yacc, m.zacc] for m in hr])
    gyr_hr = np.array([[m.xgyro, m.ygyro, m.zgyro] for m in hr])
    # raw - bias estimate, up to the 1 mG / 1 mrad/s quantization of SCALED_IMU and float32
    assert np.abs(tel.accel_frd_m_s2 - acc_hr - tr.est_accel_bias_frd_m_s2).max() <= 0.5 * 9.80665e-3 + 1e-5
    assert np.abs(tel.gyro_frd_rad_s - gyr_hr - tr.est_gyro_bias_frd_rad_s).max() <= 0.5e-3 + 1e-6
    # in hover the accelerometer reads about -g along body z
    assert np.mean(tel.accel_frd_m_s2[:, 2]) == pytest.approx(-9.80665, abs=0.3)
    es, od = msgs["ESTIMATOR_STATUS"], msgs["ODOMETRY"]
    boot_ms = np.array([m.time_usec // 1000 for m in es])
    idx = np.searchsorted(np.round(tel.t_boot_s * 1000).astype(np.int64), boot_ms)
    assert np.array_equal(tel.est_flags[idx], [m.flags for m in es])
    assert np.all(tel.est_flags[idx] == 895)  # a healthy PX4 solution, as SIH reports it
    assert np.array_equal(tel.est_reset_count[idx], [m.reset_counter for m in od])


def test_same_seed_gives_identical_files(tmp_path):
    a = simulate("slow", attack=None, seed=7, duration_s=3.0).write(tmp_path / "a")
    b = simulate("slow", attack=None, seed=7, duration_s=3.0).write(tmp_path / "b")
    c = simulate("slow", attack=None, seed=8, duration_s=3.0).write(tmp_path / "c")
    for k in ("tlog", "truth", "meta"):
        assert a[k].read_bytes() == b[k].read_bytes(), k
    assert a["tlog"].read_bytes() != c["tlog"].read_bytes()
    meta = json.loads(a["meta"].read_text())
    assert meta["seed"] == 7 and meta["scenario"] == "slow" and meta["onset_s"] is None
    header = gzip.decompress(a["truth"].read_bytes()).decode().splitlines()[0].split(",")
    assert header[0] == "t_s" and "tracking_error_m" in header and header[-1] == "attack_magnitude"


def test_truth_csv_matches_the_flight(written):
    flight, paths = written
    text = gzip.decompress(paths["truth"].read_bytes()).decode().splitlines()
    header = text[0].split(",")
    data = np.loadtxt(text[1:], delimiter=",")
    assert data.shape == (len(flight.truth.t_s), len(header))
    assert np.allclose(data[:, header.index("tracking_error_m")], flight.truth.tracking_error_m, rtol=1e-8, atol=1e-9)
    assert np.allclose(data[:, header.index("pos_ned_m_2")], flight.truth.pos_ned_m[:, 2], rtol=1e-8)


def test_udp_stream_delivers_every_packet_in_order():
    flight = simulate("hover", seed=1, duration_s=2.0)
    packets = list(flight.mavlink_packets())
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    rx.settimeout(2.0)
    port = rx.getsockname()[1]
    got: list[bytes] = []

    def receive():
        try:
            while len(got) < len(packets):
                got.append(rx.recv(65536))
        except socket.timeout:
            pass

    th = threading.Thread(target=receive)
    th.start()
    n = stream_udp(packets, f"udpout:127.0.0.1:{port}", speed=0)
    th.join()
    rx.close()
    assert n == len(packets)
    assert got == [p for _, p in packets]


def test_udp_rejects_bad_urls_and_speeds():
    with pytest.raises(ValueError):
        stream_udp([], "udpin:0.0.0.0:14550")
    with pytest.raises(ValueError):
        stream_udp([], "udpout:127.0.0.1:14550", speed=-1)


def test_write_tlog_counts_packets(tmp_path):
    n = write_tlog(tmp_path / "x.tlog", [(1, b"\xfdabc"), (2, b"\xfddef")])
    raw = (tmp_path / "x.tlog").read_bytes()
    assert n == 2 and raw == struct.pack(">Q", 1) + b"\xfdabc" + struct.pack(">Q", 2) + b"\xfddef"


def test_fast_framing_is_byte_identical_to_pymavlink(square_nominal):
    """The precompiled framing gives exactly pymavlink's ``msg.pack`` bytes, packet by packet, sequence included."""
    from skydrift.sim.mavlink_out import iter_packets, iter_packets_pymavlink

    fast = list(iter_packets(square_nominal.mavlink))
    ref = list(iter_packets_pymavlink(square_nominal.mavlink))
    assert len(fast) == len(ref) > 256  # the sequence number wraps
    for i, (a, b) in enumerate(zip(fast, ref)):
        assert a == b, f"packet {i}"


def test_fast_framing_truncates_zero_payloads_like_pymavlink():
    """An all-zero payload keeps one byte, trailing zeros go, extension defaults are filled, arrays spliced."""
    from pymavlink.dialects.v20 import common as mavlink2

    from skydrift.sim.mavlink_out import _encoder, _packer

    cases = [
        (mavlink2.MAVLink_attitude_message, (0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
        (mavlink2.MAVLink_attitude_message, (7, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0)),
        (mavlink2.MAVLink_scaled_imu_message, (1, -1, 2, -3, 4, -5, 6, 7, 8, 9)),  # temperature: default
        (mavlink2.MAVLink_attitude_target_message, (5, 0, [1.0, 0.0, -0.0, 0.5], 0.1, 0.2, 0.3, 0.4)),
        (mavlink2.MAVLink_actuator_output_status_message, (9, 16, [1500.0] * 4 + [900.0] * 12 + [0.0] * 16)),
    ]
    mav = _encoder()
    for seq, (cls, args) in enumerate(cases, start=250):
        mav.seq = seq
        assert _packer(cls).pack(seq, args) == cls(*args).pack(mav), cls.msgname
