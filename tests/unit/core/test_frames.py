import numpy as np
from skydrift import frames


def test_euler_roundtrip_matches_scipy():
    rng = np.random.default_rng(0)
    eul = np.column_stack((rng.uniform(-3, 3, 50), rng.uniform(-1.5, 1.5, 50), rng.uniform(-3, 3, 50)))
    q = frames.quat_from_euler(eul[:, 0], eul[:, 1], eul[:, 2])
    np.testing.assert_allclose(frames.euler_from_quat(q), eul, atol=1e-9)
    # scipy's ZYX intrinsic (yaw, pitch, roll) is the same convention
    ref = frames.as_scipy_rotation(q).as_euler("ZYX")
    np.testing.assert_allclose(ref[:, ::-1], eul, atol=1e-9)


def test_rotmat_matches_scipy_and_body_z():
    rng = np.random.default_rng(1)
    q = frames.quat_normalize(rng.normal(size=(20, 4)))
    np.testing.assert_allclose(frames.quat_to_rotmat(q), frames.as_scipy_rotation(q).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(frames.body_z_in_ned(q), frames.quat_to_rotmat(q)[:, :, 2], atol=1e-12)


def test_rotvec_roundtrip_and_small_angles():
    for v in ([0.0, 0.0, 0.0], [1e-10, 0, 0], [0.3, -0.2, 0.1], [0, 0, 3.0]):
        v = np.array(v)
        np.testing.assert_allclose(frames.quat_to_rotvec(frames.quat_from_rotvec(v)), v, atol=1e-12)


def test_integrate_constant_rate_exact():
    q0 = frames.quat_from_euler(0.0, 0.0, 0.0)
    q1 = frames.quat_integrate(q0, [0.0, 0.0, 1.0], 0.5)
    np.testing.assert_allclose(frames.euler_from_quat(q1), [0, 0, 0.5], atol=1e-12)


def test_attitude_error_is_measured_relative_to_predicted():
    qp = frames.quat_from_euler(0.1, 0.2, 0.3)
    qm = frames.quat_multiply(qp, frames.quat_from_rotvec([0.01, -0.02, 0.03]))
    np.testing.assert_allclose(frames.attitude_error_frd(qm, qp), [0.01, -0.02, 0.03], atol=1e-12)


def test_rotate_roundtrip():
    q = frames.quat_from_euler(0.4, -0.3, 2.0)
    v = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(frames.rotate_ned_to_frd(q, frames.rotate_frd_to_ned(q, v)), v, atol=1e-12)
