"""DLS arm IK and Jacobians, on a fixed-base Z1 (the arm-only model) and the full B1 + Z1."""

import itertools

import numpy as np
import pytest

from controllers import ArmKinematics, DLSArmIK, RobotModel
from controllers.errors import ConfigError


@pytest.fixture(scope="module")
def urdf():
    from devigrasp.sim.robot import load_robot_description

    return load_robot_description().urdf_path


@pytest.fixture(scope="module")
def arm(urdf):
    return ArmKinematics(urdf)


def _random_q(arm, rng):
    lo, hi = np.maximum(arm.lower, -1.2), np.minimum(arm.upper, 1.2)
    return rng.uniform(lo, hi)


def test_dls_converges_with_falling_error(arm):
    """From arm home to 10 random reachable poses: the 6-D error falls at every iteration and
    ends below 0.1 mm / 0.1 mrad within 100 iterations (λ = 0.05)."""
    ik = DLSArmIK(arm, lam=0.05)
    rng = np.random.default_rng(0)
    q_home = np.array([0.0, 0.6, -0.9, 0.3, 0.0, 0.0])
    for _ in range(10):
        goal = arm.fk(_random_q(arm, rng) * 0.5 + q_home * 0.5)
        q, hist = ik.solve(goal, q_home, iters=100, tol=1e-4)
        assert hist[-1] < 1e-4, hist[-5:]
        assert all(b <= a + 1e-12 for a, b in itertools.pairwise(hist)), "error must fall monotonically"
        assert np.allclose(arm.fk(q), goal, atol=1e-4)


def test_dls_lambda_validated(arm):
    with pytest.raises(ConfigError, match="λ"):
        DLSArmIK(arm, lam=-1.0)


def test_arm_jacobian_matches_finite_differences(arm):
    """Local 6-D Jacobian vs central differences of fk (log map), 5 seeded configurations."""
    import pinocchio as pin

    rng = np.random.default_rng(1)
    for _ in range(5):
        q = _random_q(arm, rng)
        J = arm.jacobian(q)
        T0 = pin.SE3(arm.fk(q))
        Jfd = np.zeros((6, 6))
        h = 1e-6
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = h
            Jfd[:, i] = (pin.log6(T0.actInv(pin.SE3(arm.fk(q + dq)))).vector
                         - pin.log6(T0.actInv(pin.SE3(arm.fk(q - dq)))).vector) / (2 * h)
        assert np.allclose(J, Jfd, atol=1e-6)


def test_full_model_jacobian_local_world_aligned(urdf):
    """Placo's "local_world_aligned" grasp-frame Jacobian vs finite differences of its world
    position over the whole velocity (free flyer in Pinocchio's local convention + joints)."""
    import pinocchio as pin

    m = RobotModel(urdf)
    rng = np.random.default_rng(2)
    q = m.q_stand + rng.normal(0, 0.1, m.n_joints)
    yaw, roll = 0.7, 0.1
    quat = pin.Quaternion(pin.rpy.rpyToMatrix(roll, 0.05, yaw)).coeffs()
    m.set_configuration([0.3, -0.2, 0.5], quat, q)
    J = m.frame_jacobian("grasp_point")
    q_full = np.array(m.robot.state.q)
    p0 = m.frame_pose("grasp_point")[:3, 3].copy()
    h = 1e-6
    Jfd = np.zeros((3, m.nv))
    model = m.robot.model
    for i in range(m.nv):
        dv = np.zeros(m.nv)
        dv[i] = h
        plus = pin.integrate(model, q_full, dv)
        m.set_configuration(plus[:3], plus[3:7], plus[7:])
        Jfd[:, i] = (m.frame_pose("grasp_point")[:3, 3] - p0) / h
    assert np.allclose(J[:3], Jfd, atol=1e-4)


def test_rpy_round_trip_including_top_down():
    """``matrix_to_rpy`` inverts ``rpy_to_matrix`` everywhere, gimbal lock included: an
    exactly top-down frame turned about the vertical has R[2,1] = R[2,2] = R[1,0] = R[0,0] = 0,
    and the turn was once lost (the policy then aimed a box grasp 80° off)."""
    import math

    from controllers.model import matrix_to_rpy, rpy_to_matrix, rotation_angle

    rng = np.random.default_rng(0)
    cases = [tuple(rng.uniform(-math.pi, math.pi, 3) * (1, 0.5, 1)) for _ in range(200)]
    cases += [(r, s * math.pi / 2, y) for r in (0.0, 0.7, -2.0) for y in (0.0, 0.18, -2.9) for s in (1, -1)]
    for rpy in cases:
        R = rpy_to_matrix(*rpy)
        assert rotation_angle(R.T @ rpy_to_matrix(*matrix_to_rpy(R))) < 1e-7, rpy
    # the exact matrix the policy built: top-down, turned 0.178 rad about the vertical
    c, s = math.cos(0.1778), math.sin(0.1778)
    R = np.array([[0.0, -c, s], [0.0, s, c], [-1.0, 0.0, 0.0]])
    assert rotation_angle(R.T @ rpy_to_matrix(*matrix_to_rpy(R))) < 1e-9
