"""Which messages feed the aligner (``alignment.streams``): the batch form (``feed_types``) and the
streaming form (``FeedFilter``) drop the same fallbacks, from one table."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from skydrift.alignment.streams import FALLBACKS, MESSAGE_TYPES, FeedFilter, feed_types

PX4_FEED = ["HEARTBEAT", "ATTITUDE_QUATERNION", "ATTITUDE", "LOCAL_POSITION_NED", "ATTITUDE_TARGET",
            "ACTUATOR_OUTPUT_STATUS", "SERVO_OUTPUT_RAW", "SCALED_IMU", "HIGHRES_IMU", "ESTIMATOR_STATUS"]


def test_px4_feed_drops_the_euler_attitude_the_pwm_copy_and_the_highres_imu():
    kept = feed_types(PX4_FEED)
    assert "SERVO_OUTPUT_RAW" not in kept and "ATTITUDE" not in kept and "HIGHRES_IMU" not in kept
    assert {"ACTUATOR_OUTPUT_STATUS", "ATTITUDE_QUATERNION", "SCALED_IMU", "LOCAL_POSITION_NED"} <= set(kept)


def test_ardupilot_feed_keeps_its_only_motor_stream():
    kept = feed_types(["HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "VFR_HUD", "SERVO_OUTPUT_RAW", "SCALED_IMU"])
    assert {"SERVO_OUTPUT_RAW", "ATTITUDE", "VFR_HUD"} <= set(kept)


def test_streaming_form_refuses_what_the_batch_form_drops_once_the_primary_came():
    f = FeedFilter()
    # a fallback before its primary is fed (nothing better is there yet)
    assert f.accept("SERVO_OUTPUT_RAW")
    assert f.accept("ACTUATOR_OUTPUT_STATUS")
    accepted = [t for t in PX4_FEED if f.accept(t)]
    assert accepted == [t for t in PX4_FEED if t in feed_types(PX4_FEED)]
    assert f.refused_ids == frozenset({mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, mavlink2.MAVLINK_MSG_ID_ATTITUDE,
                                       mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU, mavlink2.MAVLINK_MSG_ID_VFR_HUD})


def test_every_fallback_and_primary_is_a_type_the_aligner_reads():
    assert set(FALLBACKS) | set(FALLBACKS.values()) <= set(MESSAGE_TYPES)
