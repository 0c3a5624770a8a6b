"""Whole-body QP and controller without a simulator: solves, typed failures, safe fallback,
gripper hold detection, the arm-base frame, and the package's dependency direction."""

import math
import subprocess
import sys

import numpy as np
import pytest

from controllers import (
    Command,
    GripperController,
    NonFiniteState,
    QPFailure,
    RobotModel,
    RobotState,
    SafeHold,
    TorqueLimitExceeded,
    WBCConfig,
    WholeBodyController,
)
from controllers.errors import ConfigError


@pytest.fixture(scope="module")
def model(robot_description):
    return RobotModel(robot_description.urdf_path)


def _stand_state(model, yaw=0.3):
    s = RobotState(model.n_joints)
    s.base_pos[:] = (0.2, -0.1, 0.5)
    s.base_quat[:] = (0, 0, math.sin(yaw / 2), math.cos(yaw / 2))
    s.q[:] = model.q_stand
    return s


@pytest.fixture()
def ctrl(model):
    c = WholeBodyController(model)
    c.reset(_stand_state(model))
    return c


def test_stand_qp_holds_the_weight(ctrl, model):
    """Standing still: torques finite and within limits, contact forces carry the robot's
    weight (±5 %: the soft trunk and posture tasks trade a little of it), and the solve is
    timed. How fast it is belongs to ``devigrasp perf`` (``controller.qp_solve_ms``, a median):
    a single solve timed here failed under a concurrent bench on the 2 cores."""
    act = ctrl.step(_stand_state(model))
    assert np.isfinite(act.tau).all()
    assert (np.abs(act.tau) <= model.effort_limit + 1e-6).all()
    fz = sum(c.wrench[2] for c in ctrl.qp.contacts)
    assert fz == pytest.approx(model.mass * 9.81, rel=0.05)
    assert ctrl.timing["qp_ms"] > 0.0


def test_arm_base_frame_is_yaw_aligned_and_gravity_aligned(model):
    """With the trunk rolled and pitched, the arm-base frame keeps z up and x along the heading."""
    s = RobotState(model.n_joints)
    s.q[:] = model.q_stand
    import pinocchio as pin

    s.base_quat[:] = pin.Quaternion(pin.rpy.rpyToMatrix(0.2, -0.15, 0.8)).coeffs()
    model.update(s)
    p, R = model.arm_base_pose()
    assert np.allclose(R[:, 2], [0, 0, 1])
    assert np.allclose(R[:, 0], [math.cos(0.8), math.sin(0.8), 0], atol=1e-12)
    assert np.allclose(p, model.frame_pose("link00")[:3, 3])
    pw, _ = model.arm_base_to_world([0.4, 0.0, 0.1], [0, 0, 0])
    assert np.allclose(pw, p + R @ [0.4, 0.0, 0.1])


def test_forced_qp_failure_raises_typed_error_with_problem(ctrl, model):
    ctrl.qp.fail_next = True
    with pytest.raises(QPFailure) as info:
        ctrl.step(_stand_state(model))
    prob = info.value.problem
    assert set(prob) >= {"contacts", "q", "qd", "feet_targets"} and len(prob["contacts"]) == 4


def test_nan_state_is_refused(ctrl, model):
    s = _stand_state(model)
    s.dq[3] = np.nan
    with pytest.raises(NonFiniteState) as info:
        ctrl.step(s)
    assert info.value.fields == ["dq"]


def test_torque_beyond_limit_is_refused(model):
    """A tolerance below 1 makes the standing torques 'exceed' a shrunken limit: the error
    names the joints and carries the rejected torques."""
    c = WholeBodyController(model, wbc=WBCConfig(torque_tolerance=0.05))
    c.reset(_stand_state(model))
    with pytest.raises(TorqueLimitExceeded) as info:
        c.step(_stand_state(model))
    assert info.value.joints and info.value.tau.shape == (model.n_joints,)


def test_safe_hold_keeps_last_good_torques_then_decays():
    from controllers import Actuation

    safe = SafeHold(3, max_failures=2, decay=0.5)
    safe.good(Actuation(np.array([1.0, -2.0, 4.0]), 0.0, 4.0))
    err = QPFailure("x", {"contacts": []})
    a1, a2, a3 = safe.fallback(err), safe.fallback(err), safe.fallback(err)
    assert a1.safe and np.allclose(a1.tau, [1, -2, 4]) and np.allclose(a2.tau, [1, -2, 4])
    assert np.allclose(a3.tau, [0.5, -1, 2]) and safe.gave_up and "QPFailure" in a3.error


def test_gripper_closes_with_bounded_force_and_detects_holding():
    """Closed on a 30 mm object (jaw stops at -0.3 rad): holding after the settle time; closed
    on nothing (jaw reaches 0): not holding; the commanded torque never exceeds the bound."""
    g = GripperController(dt=0.01)
    g.command(closed=True)
    for _ in range(20):
        target, tau = g.update(-0.3, 0.0)
    assert target == 0.0 and tau == g.cfg.close_torque and g.holding
    g.command(closed=True, torque=3.5)                    # the command's own force bound
    assert g.update(-0.3, 0.0) == (0.0, 3.5)
    with pytest.raises(ConfigError, match="torque"):
        g.command(closed=True, torque=0.0)
    g.command(closed=True)
    for _ in range(20):
        g.update(0.0, 0.0)
    assert not g.holding
    g.command(closed=False)
    assert g.update(-0.7, 0.0)[0] == g.cfg.open_angle and not g.holding
    with pytest.raises(ConfigError):
        g.command(True, open_angle=-2.0)


def test_command_validation():
    with pytest.raises(ConfigError):
        Command(v=float("nan"))
    c = Command(ee_pos=(0.4, 0, 0.1))
    assert np.allclose(c.ee_rpy, 0)


def test_dls_arm_mode_runs_behind_the_same_interface(model):
    c = WholeBodyController(model, arm="dls")
    c.reset(_stand_state(model))
    c.set_command(Command(ee_pos=(0.45, 0.0, 0.1), ee_rpy=(0, 0.5, 0)))
    act = c.step(_stand_state(model))
    assert np.isfinite(act.tau).all()
    with pytest.raises(ConfigError, match="'qp' or 'dls'"):
        WholeBodyController(model, arm="ik")


def test_controllers_import_no_simulator():
    code = ("import sys, controllers, controllers.interface; "
            "bad=[m for m in ('pybullet','devigrasp','perception','learning') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stdout + r.stderr


def test_high_level_command_accumulates_and_clips():
    """DESIGN §3: Δp clipped to ±0.02 m per step and accumulated, goal clipped to its box,
    g < 0 closes, v and ω clipped; normalized actions scale by the same bounds."""
    from controllers import CommandAccumulator

    acc = CommandAccumulator((0.69, 0.0, 0.0))
    c = acc.step([0.5, 0.01, 0, 0, 0, 0.1, -1.0, 1.0, -2.0])
    assert np.allclose(c.ee_pos, [0.7, 0.01, 0.0]) and np.allclose(c.ee_rpy, [0, 0, 0.06])
    assert c.gripper_closed and c.v == 0.22 and c.omega == -0.6
    assert c.gripper_torque == 4.0                       # g = -1: the strongest squeeze
    c = acc.step_normalized([-1, 0, 0, 0, 0, 0, 1, 0.5, 0])
    assert np.allclose(c.ee_pos, [0.68, 0.01, 0.0]) and not c.gripper_closed and c.v == pytest.approx(0.11)
    assert c.gripper_torque is None


def test_the_close_command_sets_the_squeeze():
    """g < 0 closes with 4 N·m·|g|, never under 0.5 N·m; close_command inverts it."""
    from controllers.command import close_command, gripper_torque

    assert gripper_torque(0.0) is None and gripper_torque(0.3) is None
    assert gripper_torque(-0.5) == 2.0 and gripper_torque(-0.875) == 3.5 and gripper_torque(-3.0) == 4.0
    assert gripper_torque(-1e-6) == 0.5
    for tau in (0.5, 2.0, 3.5, 4.0):
        assert gripper_torque(close_command(tau)) == pytest.approx(tau)
    assert close_command(9.0) == -1.0 and close_command(0.1) == -0.125
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ConfigError):
            close_command(bad)
    with pytest.raises(ConfigError, match="gripper_torque"):
        Command(gripper_closed=True, gripper_torque=float("inf"))
