"""Whole-body control: a placo ``DynamicsSolver`` QP (task-space inverse dynamics) and the
``WholeBodyController`` that drives it from the gait and the command.

Tasks of the QP (ROBOT-NOTES, measured on this robot):

- feet: position tasks (kp 1000, hard) with unilateral point contacts (μ 0.6,
  ``weight_tangentials`` 1e-4, normal from the terrain), the contact switched off in swing;
- trunk: position + orientation, soft (kp 400), with velocity feed-forward;
- end effector (``grasp_point``): position + orientation, soft (weights 10 / 10, kp 200), with
  the arm base's velocity fed forward and a leaky integral set-point shift (3 /s, ≤ 4 cm) for
  what the model lacks (a payload) — or, with ``arm="dls"``, an arm joint task (kp 200)
  tracking the DLS IK's joint targets instead;
- posture: all joints, soft 1e-2 (kp 50); the gripper's entry follows its servo target;
- torque limits (URDF efforts) and joint limits on, with braking rates of 200 (legs) and
  50 rad/s² (arm) — placo's default of 1 rad/s² made every swing infeasible. The gripper is
  servoed outside the QP (see ``controllers.gripper``), so the QP's model has its limits lifted.

Every tick is checked: non-finite state → ``NonFiniteState``; a failed or non-finite solve →
``QPFailure`` (with the problem attached); a torque beyond its limit → ``TorqueLimitExceeded``.
``SafeHold`` is the fallback the bridge applies then.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .command import Actuation, Command
from .dls import ArmKinematics, DLSArmIK
from .errors import ConfigError, QPFailure, TorqueLimitExceeded
from .gait import FootholdPlanner, GaitConfig, GaitScheduler, HeightFn, flat_ground
from .gripper import GripperConfig, GripperController
from .model import RobotModel, rpy_to_matrix, yaw_of
from .state import RobotState


@dataclass
class WBCConfig:
    dt: float = 0.01
    """[s] control period (100 Hz)"""
    foot_kp: float = 1000.0
    foot_priority: str = "hard"
    foot_weight: float = 100.0
    """used when ``foot_priority`` is soft"""
    trunk_kp: float = 400.0
    trunk_weight: float = 1.0
    trunk_ori_weight: float = 1.0
    ee_kp: float = 200.0
    ee_weight: float = 10.0
    ee_ori_weight: float = 10.0
    arm_joint_kp: float = 200.0
    arm_joint_weight: float = 10.0
    posture_kp: float = 50.0
    posture_weight: float = 1e-2
    stance_at_measured: bool = True
    """stance feet target their measured position (a pure zero-velocity contact task) instead
    of the latched touchdown point: a latched target drives the trunk when the foot slips"""
    mu: float = 0.6
    qdd_safe_legs: float = 200.0
    """[rad/s²] braking the joint-limit constraint may assume (legs)"""
    qdd_safe_arm: float = 50.0
    """[rad/s²] (arm)"""
    arm_limit_margin: float = 0.03
    """[rad] the QP keeps the arm joints this far inside their URDF limits"""
    weight_tangentials: float = 1e-4
    torque_tolerance: float = 1.02
    """a torque beyond ``limit·tolerance`` raises ``TorqueLimitExceeded``"""
    height_filter: float = 0.25
    """[s] time constant of the trunk height / pitch reference following the terrain"""
    ee_integral: float = 3.0
    """[1/s] integral gain of the end-effector pose error (0: off)"""
    ee_integral_clamp: float = 0.04
    """[m] (orientation: 5× this in rad) bound of the integral set-point shift"""
    ee_ff_filter: float = 0.5
    """low-pass factor per tick of the fed-forward arm-base velocity (0: none, first tick spikes)"""

    def __post_init__(self):
        for name in ("dt", "foot_kp", "trunk_kp", "ee_kp", "posture_kp", "mu"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"WBCConfig.{name} must be > 0, got {getattr(self, name)}")


class WholeBodyQP:
    """The QP alone: set targets, ``solve()`` → joint torques (controller order)."""

    def __init__(self, model: RobotModel, cfg: WBCConfig | None = None, arm: str = "qp"):
        import placo

        cfg = cfg or WBCConfig()

        if arm not in ("qp", "dls"):
            raise ConfigError(f"arm must be 'qp' or 'dls', got {arm!r}")
        self.model, self.cfg, self.arm = model, cfg, arm
        sp = model.spec
        s = self.solver = placo.DynamicsSolver(model.robot)
        s.dt = cfg.dt
        s.mask_fbase(False)
        s.enable_torque_limits(True)
        s.enable_joint_limits(True)
        # The gripper is servoed outside the QP: its limits (it rests at its upper limit 0 when
        # closed) must not constrain the QP, which made every swing infeasible.
        model.robot.set_joint_limits(sp.gripper_joint, -100.0, 100.0)
        # The QP brakes the arm ``arm_limit_margin`` inside the URDF limits: at the URDF limit
        # itself the simulator's hard stop jolts the joint velocity and the next QP, whose
        # braking constraint then cannot be met, is infeasible (seen lifting with joint 4 at
        # 1.52 rad).
        self._limits = {}
        for n in model.joint_names:
            if n == sp.gripper_joint:
                continue
            i = model.joint(n)
            margin = cfg.arm_limit_margin if n in sp.arm_joints else 0.0
            lo, hi = float(model.lower[i]) + margin, float(model.upper[i]) - margin
            model.robot.set_joint_limits(n, lo, hi)
            qdd = cfg.qdd_safe_arm if n in sp.arm_joints else cfg.qdd_safe_legs
            self._limits[n] = (i, lo, hi, lo, hi, 2.0 * qdd)  # index, QP limits, limits in force, 2·q̈_safe
        # placo's joint-limit constraint bounds the velocity toward a limit to √(2·Δq·q̈_safe);
        # its default q̈_safe = 1 rad/s² caps a swinging calf at ~1.3 rad/s and made swings
        # infeasible. Braking rates the actuators can deliver:
        for n in model.joint_names:
            s.set_qdd_safe(n, cfg.qdd_safe_arm if n in sp.arm_joints else cfg.qdd_safe_legs)
        self.feet = []
        self.contacts = []
        for f in sp.foot_frames:
            t = s.add_position_task(f, np.zeros(3))
            t.configure(f, cfg.foot_priority, cfg.foot_weight)
            t.kp = cfg.foot_kp
            c = s.add_unilateral_point_contact(t)
            c.mu = cfg.mu
            c.weight_tangentials = cfg.weight_tangentials
            self.feet.append(t)
            self.contacts.append(c)
        self.trunk_pos = s.add_position_task(sp.trunk_frame, np.zeros(3))
        self.trunk_pos.configure("trunk_pos", "soft", cfg.trunk_weight)
        self.trunk_pos.kp = cfg.trunk_kp
        self.trunk_ori = s.add_orientation_task(sp.trunk_frame, np.eye(3))
        self.trunk_ori.configure("trunk_ori", "soft", cfg.trunk_ori_weight)
        self.trunk_ori.kp = cfg.trunk_kp
        self.posture = s.add_joints_task()
        self.posture.configure("posture", "soft", cfg.posture_weight)
        self.posture.kp = cfg.posture_kp
        self.posture.set_joints({n: float(v) for n, v in zip(model.joint_names, model.q_stand)})
        if arm == "qp":
            self.ee_pos = s.add_position_task(sp.ee_frame, np.zeros(3))
            self.ee_pos.configure("ee_pos", "soft", cfg.ee_weight)
            self.ee_pos.kp = cfg.ee_kp
            self.ee_ori = s.add_orientation_task(sp.ee_frame, np.eye(3))
            self.ee_ori.configure("ee_ori", "soft", cfg.ee_ori_weight)
            self.ee_ori.kp = cfg.ee_kp
        else:
            self.arm_joints = s.add_joints_task()
            self.arm_joints.configure("arm_joints", "soft", cfg.arm_joint_weight)
            self.arm_joints.kp = cfg.arm_joint_kp
            self.arm_joints.set_joints({n: float(model.q_stand[model.joint(n)]) for n in sp.arm_joints})
        self._active = [True] * 4
        self._flat = [True] * 4
        self._normals = [None] * 4
        self._tau = np.zeros(model.n_joints)
        self._limit = model.effort_limit * cfg.torque_tolerance
        self._limit_mask = np.ones(model.n_joints, bool)
        self._limit_mask[model.gripper_idx] = False  # the gripper is servoed, its QP torque is unused
        self.fail_next = False
        """Testing hook: make the next ``solve`` fail as if the QP were infeasible."""

    def set_contact(self, i: int, active: bool, normal=None) -> None:
        if active != self._active[i]:
            self.contacts[i].active = active
            self._active[i] = active
        if normal is not None and active:
            n = normal
            if n[2] > 0.9999:  # flat: the common case, keep it cheap
                if self._flat[i]:
                    return
                self.contacts[i].R_world_surface = np.eye(3)
                self._flat[i] = True
                return
            last = self._normals[i]
            if not self._flat[i] and last is not None and abs(last[0] - n[0]) + abs(last[1] - n[1]) + abs(
                    last[2] - n[2]) < 1e-9:
                return  # a stance foot keeps its foothold's normal: nothing to rebuild
            nx, ny, nz = float(n[0]), float(n[1]), float(n[2])
            ax, ay = (1.0, 0.0) if abs(nx) < 0.9 else (0.0, 1.0)
            d = ax * nx + ay * ny
            x = np.array([ax - d * nx, ay - d * ny, -d * nz])
            x /= math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
            y = np.array([ny * x[2] - nz * x[1], nz * x[0] - nx * x[2], nx * x[1] - ny * x[0]])
            R = np.empty((3, 3))
            R[:, 0], R[:, 1], R[:, 2] = x, y, (nx, ny, nz)
            self.contacts[i].R_world_surface = R
            self._normals[i] = (nx, ny, nz)
            self._flat[i] = False

    def problem_snapshot(self) -> dict:
        r = self.model.robot
        return {
            "contacts": [self.model.spec.foot_frames[i] for i in range(4) if self._active[i]],
            "feet_targets": [np.array(t.target_world).tolist() for t in self.feet],
            "trunk_target": np.array(self.trunk_pos.target_world).tolist(),
            "q": np.array(r.state.q).tolist(),
            "qd": np.array(r.state.qd).tolist(),
        }

    def relax_limits(self, q: np.ndarray, dq: np.ndarray | None = None) -> None:
        """Widen a joint's QP limits to include its current position when it is at or beyond them.

        A joint at a limit with velocity toward it (pushed there by contact, a straightened leg,
        an overshooting wrist) makes placo's braking constraint demand more deceleration than
        the torque limits allow: the QP is infeasible every tick after, and the safe
        fallback's held torques then fling the arm. With the limit moved to where the joint
        can still brake (v² / 2q̈_safe beyond it), the QP stays feasible and the tasks bring
        the joint back; the limit snaps back once the joint is inside.
        """
        robot = self.model.robot
        for n, (i, lo, hi, cur_lo, cur_hi, brake) in self._limits.items():
            qi = float(q[i])
            v = 0.0 if dq is None else float(dq[i])
            stop = v * v / brake + 0.01
            new_lo = min(lo, qi - (stop if v < 0 else 0.01)) if qi - lo < stop else lo
            new_hi = max(hi, qi + (stop if v > 0 else 0.01)) if hi - qi < stop else hi
            if new_lo != cur_lo or new_hi != cur_hi:
                robot.set_joint_limits(n, new_lo, new_hi)
                self._limits[n] = (i, lo, hi, new_lo, new_hi, brake)

    def solve(self) -> np.ndarray:
        """Solve the QP at the model's current state; returns torques (controller order)."""
        if self.fail_next:
            self.fail_next = False
            raise QPFailure("forced failure (test hook)", self.problem_snapshot())
        try:
            res = self.solver.solve(False)
        except RuntimeError as exc:  # placo raises for malformed problems (e.g. NaN in a task)
            raise QPFailure(f"solver raised: {exc}", self.problem_snapshot()) from exc
        if not res.success:
            raise QPFailure("infeasible or solver error", self.problem_snapshot())
        tau = self._tau
        tau[:] = np.asarray(res.tau)[6:]
        if not np.isfinite(tau).all():
            raise QPFailure("non-finite torques", self.problem_snapshot())
        tau[self.model.gripper_idx] = 0.0
        over = (np.abs(tau) > self._limit) & self._limit_mask
        if over.any():
            names = self.model.joint_names
            raise TorqueLimitExceeded(
                {names[i]: (float(tau[i]), float(self.model.effort_limit[i])) for i in np.flatnonzero(over)}, tau
            )
        return tau


class WholeBodyController:
    """Gait + whole-body QP + arm controller + gripper, at 100 Hz.

    Usage::

        ctrl = WholeBodyController(RobotModel(urdf), arm="qp")   # or arm="dls"
        ctrl.reset(state)
        ctrl.set_command(Command(ee_pos=(0.4, 0, 0.1), ee_rpy=(0, 0.5, 0), v=0.2))
        act = ctrl.step(state)        # Actuation: tau + gripper servo command
        ctrl.gripper_holding

    ``arm="qp"`` puts an end-effector frame task in the QP (the whole-body controller);
    ``arm="dls"`` runs DLS IK (λ = ``dls_lambda``) on the arm and tracks its joint targets
    (the paper's / VBC's arm controller). Both use the same legs, gait and gripper.
    ``height`` is the terrain height map for footholds, swing apexes and the trunk height.
    """

    def __init__(self, model: RobotModel, arm: str = "qp", gait: GaitConfig | None = None,
                 wbc: WBCConfig | None = None, gripper: GripperConfig | None = None,
                 height: HeightFn = flat_ground, dls_lambda: float = 0.05):
        self.model = model
        self.cfg = wbc or WBCConfig()
        self.arm = arm
        self.qp = WholeBodyQP(model, self.cfg, arm)
        self.height = height
        nominal = model.nominal_feet_base()
        self.planner = FootholdPlanner(nominal, model.spec.foot_radius, height)
        self.gait = GaitScheduler(gait or GaitConfig(), self.planner, self.cfg.dt)
        self.gripper = GripperController(gripper or GripperConfig(), self.cfg.dt)
        self.dls = None
        if arm == "dls":
            self.dls = DLSArmIK(ArmKinematics(model.urdf_path, model.spec.arm_joints, model.spec.arm_base_frame,
                                              model.spec.ee_frame), lam=dls_lambda)
        self.command = Command()
        self._hips = np.array([nominal[i, :2] for i in range(4)])
        self._z_ref = None
        self._pitch_ref = 0.0
        self._refs_key = None
        self._refs_target = (0.0, 0.0)
        self._feet = np.zeros((4, 3))
        self._ab_vel = np.zeros(3)
        self._q_arm_des = model.q_stand[model.arm_idx].copy()
        self._ee_int = np.zeros(3)
        self._ee_int_rot = np.zeros(3)
        self._home_ee = None
        self.timing = {"qp_ms": 0.0, "step_ms": 0.0}

    # -- interface ----------------------------------------------------------------------
    @property
    def gripper_holding(self) -> bool:
        """The gripper is closed on something (see ``controllers.gripper``)."""
        return self.gripper.holding

    def set_terrain(self, height: HeightFn, gait: GaitConfig | None = None) -> None:
        self.height = height
        self.planner.height = height
        if gait is not None:
            self.gait.cfg = gait

    def set_command(self, cmd: Command) -> None:
        """Take a new command (held until the next one)."""
        self.command = cmd
        if cmd.ee_pos is not None:
            self._R_goal = rpy_to_matrix(*cmd.ee_rpy)
        self.gripper.command(cmd.gripper_closed, cmd.gripper_open_angle, cmd.gripper_torque)

    def reset(self, state: RobotState) -> None:
        m = self.model
        m.update(state)
        feet = self._feet_world()
        yaw = yaw_of(m.R_world_base)
        self.gait.reset(state.base_pos[:2], yaw, feet)
        self._z_ref = None
        self._ab_vel[:] = 0.0
        self._ee_int[:] = 0.0
        self._ee_int_rot[:] = 0.0
        self._q_arm_des = state.q[m.arm_idx].copy()
        p, R = m.ee_in_arm_base()
        self._home_ee = (p.copy(), R.copy())
        self.command = Command()
        self.gripper.command(False)
        self._terrain_refs(state, yaw, first=True)

    def _feet_world(self) -> np.ndarray:
        for i, f in enumerate(self.model.spec.foot_frames):
            self._feet[i] = self.model.frame_pose(f)[:3, 3]
        return self._feet

    def _terrain_refs(self, state, yaw, first=False):
        """Trunk height and pitch references from the terrain under the (nominal) hips,
        low-passed; the terrain is queried again only once the base has moved 1 cm / 0.02 rad."""
        x, y = float(state.base_pos[0]), float(state.base_pos[1])
        key = self._refs_key
        if first or key is None or abs(x - key[0]) + abs(y - key[1]) > 0.01 or abs(yaw - key[2]) > 0.02:
            c, s = math.cos(yaw), math.sin(yaw)
            hx = x + c * self._hips[:, 0] - s * self._hips[:, 1]
            hy = y + s * self._hips[:, 0] + c * self._hips[:, 1]
            h = self.height(hx, hy)
            front, rear = 0.5 * (h[0] + h[1]), 0.5 * (h[2] + h[3])
            self._refs_target = (0.25 * float(h[0] + h[1] + h[2] + h[3]) + self.model.spec.stand_height,
                                 -math.atan2(front - rear, self._hips[0, 0] - self._hips[2, 0]))
            self._refs_key = (x, y, yaw)
        z, pitch = self._refs_target
        if first or self._z_ref is None:
            self._z_ref, self._pitch_ref = z, pitch
        else:
            a = self.cfg.dt / (self.cfg.height_filter + self.cfg.dt)
            self._z_ref += a * (z - self._z_ref)
            self._pitch_ref += a * (pitch - self._pitch_ref)

    def step(self, state: RobotState) -> Actuation:
        """One control tick; raises a ``ControllerError`` rather than return anything unsafe."""
        t0 = time.perf_counter()
        state.check_finite()
        m, qp, cmd = self.model, self.qp, self.command
        m.update(state)
        R = m.R_world_base
        yaw = yaw_of(R)
        feet = self._feet_world()
        v_meas = state.base_lin_vel[:2]
        targets = self.gait.update(cmd.v, cmd.omega, state.base_pos[:2], yaw, v_meas, feet)
        self._terrain_refs(state, yaw)
        for i, tg in enumerate(targets):
            qp.set_contact(i, tg.stance, tg.normal if tg.stance else None)
            task = qp.feet[i]
            if tg.stance and self.cfg.stance_at_measured:
                task.target_world = feet[i]
            else:
                task.target_world = tg.pos
            task.dtarget_world = tg.vel
            task.ddtarget_world = tg.acc
        g = self.gait
        cy, sy = math.cos(g.yaw_ref), math.sin(g.yaw_ref)
        qp.trunk_pos.target_world = np.array([g.base_ref[0], g.base_ref[1], self._z_ref])
        qp.trunk_pos.dtarget_world = np.array([cy * g.v, sy * g.v, 0.0])
        qp.trunk_ori.R_world_frame = rpy_to_matrix(0.0, self._pitch_ref, g.yaw_ref)
        qp.trunk_ori.omega_world = np.array([0.0, 0.0, g.omega])
        # arm
        if cmd.ee_pos is not None:
            p_goal, R_goal = cmd.ee_pos, self._R_goal
        else:
            p_goal, R_goal = self._home_ee
        p_ab, R_ab = m.arm_base_pose()
        if self.arm == "qp":
            # arm-base velocity (yaw-only rotation) fed forward, low-passed (first-tick spikes)
            w = state.base_ang_vel
            r = p_ab - state.base_pos
            d = R_ab @ p_goal
            p_w = p_ab + d
            # v_link00 + ω_z ẑ × (p_target − p_link00), crosses written out (np.cross is slow)
            v_ab = state.base_lin_vel + np.array([w[1] * r[2] - w[2] * r[1] - w[2] * d[1],
                                                  w[2] * r[0] - w[0] * r[2] + w[2] * d[0],
                                                  w[0] * r[1] - w[1] * r[0]])
            a = self.cfg.ee_ff_filter
            self._ab_vel += (1.0 - a) * (v_ab - self._ab_vel) if a > 0 else (v_ab - self._ab_vel)
            R_target = R_ab @ R_goal
            ki = self.cfg.ee_integral
            if ki > 0.0:
                # integral action as a set-point shift (world axes), for what the model lacks (a
                # payload, friction): leaky, clamped, so a moving goal's lag barely winds it up.
                # Scalar arithmetic: this runs every tick.
                T_ee = m.frame_pose(m.spec.ee_frame)
                Re = R_target @ T_ee[:3, :3].T
                gain, lk, cl = ki * self.cfg.dt, 1.0 - self.cfg.dt * 0.2, self.cfg.ee_integral_clamp
                ip, ir = self._ee_int, self._ee_int_rot
                e_r = (0.5 * (Re[2, 1] - Re[1, 2]), 0.5 * (Re[0, 2] - Re[2, 0]), 0.5 * (Re[1, 0] - Re[0, 1]))
                for j in range(3):
                    ip[j] = min(cl, max(-cl, lk * ip[j] + gain * (p_w[j] - T_ee[j, 3])))
                    ir[j] = min(5 * cl, max(-5 * cl, lk * ir[j] + gain * e_r[j]))
                p_w = p_w + ip
                th = math.sqrt(ir[0] * ir[0] + ir[1] * ir[1] + ir[2] * ir[2])
                if th > 1e-9:
                    x, y, z = ir[0] / th, ir[1] / th, ir[2] / th
                    c, s_, v = math.cos(th), math.sin(th), 1.0 - math.cos(th)
                    R_shift = np.array([[c + x * x * v, x * y * v - z * s_, x * z * v + y * s_],
                                        [y * x * v + z * s_, c + y * y * v, y * z * v - x * s_],
                                        [z * x * v - y * s_, z * y * v + x * s_, c + z * z * v]])
                    R_target = R_shift @ R_target
            qp.ee_pos.target_world = p_w
            qp.ee_pos.dtarget_world = self._ab_vel
            qp.ee_ori.R_world_frame = R_target
            qp.ee_ori.omega_world = np.array([0.0, 0.0, w[2]])
        else:
            # goal in the link00 frame (the arm-base frame tilted with the trunk's roll/pitch)
            T_l00 = m.frame_pose(m.spec.arm_base_frame)
            Rl = T_l00[:3, :3]
            G = np.eye(4)
            G[:3, :3] = Rl.T @ (R_ab @ R_goal)
            G[:3, 3] = Rl.T @ (R_ab @ p_goal)
            q = self._q_arm_des
            for _ in range(2):
                q, _e = self.dls.iterate(q, G)
            self._q_arm_des = q
            for n, v in zip(m.spec.arm_joints, q):
                qp.arm_joints.set_joint(n, float(v))
        g_target, g_torque = self.gripper.update(state.q[m.gripper_idx], state.dq[m.gripper_idx])
        qp.posture.set_joint(m.spec.gripper_joint, g_target)
        qp.relax_limits(state.q, state.dq)
        t1 = time.perf_counter()
        tau = qp.solve()
        t2 = time.perf_counter()
        self.timing["qp_ms"] = (t2 - t1) * 1e3
        self.timing["step_ms"] = (t2 - t0) * 1e3
        return Actuation(tau.copy(), g_target, g_torque)


class SafeHold:
    """The fallback when a tick fails: hold the last good torques for ``max_failures`` ticks in
    a row (the stance they were holding), then decay them by ``decay`` per tick, and report.

    ``good(act)`` records a successful tick; ``fallback(error)`` returns the safe ``Actuation``.
    """

    def __init__(self, n_joints: int, max_failures: int = 20, decay: float = 0.95):
        self.last = Actuation(np.zeros(n_joints))
        self.failures = 0
        self.max_failures = max_failures
        self.decay = decay
        self.gave_up = False
        self.events: list[str] = []

    def good(self, act: Actuation) -> None:
        self.last = act
        self.failures = 0

    def fallback(self, error: Exception) -> Actuation:
        self.failures += 1
        self.events.append(f"{type(error).__name__}: {error}")
        tau = self.last.tau.copy()
        if self.failures > self.max_failures:
            self.gave_up = True
            tau *= self.decay ** (self.failures - self.max_failures)
        return Actuation(tau, self.last.gripper_target, self.last.gripper_max_torque, safe=True,
                         error=self.events[-1])
