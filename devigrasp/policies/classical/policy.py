"""The classical grasp policy: no training, driven only by a target estimator and the
object's offline grasp candidates.

Phases (``Phase``): ``approach`` (walk and turn until the arm base stands ``standoff`` in front
of the target; the ``oracle``'s hand goes ahead to the pre-grasp it will plan there,
``stage_distance``) → ``align`` (stop, let the base settle, re-plan) → ``pregrasp`` (move the
end-effector to the chosen candidate backed off ``pregrasp_offset`` along its approach axis,
gripper open to the object's width plus a margin) → ``grasp`` (advance along the approach
axis, close) → ``lift`` → ``hold``. A ``wait`` phase stops the base and the arm whenever the
target estimate is invalid, so the policy never charges toward a stale goal; it resumes the
interrupted phase when the estimate comes back. In the final reach (``pregrasp``, ``grasp``) a
target no camera has a line of sight to (the open jaws stand in front of it:
``perception.point_visibility``) is hidden, not lost, and its estimate is held up to
``occluded_max_age`` steps; a ``retreat`` backs off to a fixed pose and needs no target.

**A moving target** (a table that moves, DQ-Bench; ``TargetMotion``): the approach heads for
where the target will be when the base gets there; from the align on, the base keeps pace
(holding the target where it was when the grasp was planned), the plan's pre-grasp and grasp
poses ride with the object's position and yaw (what the table carries; not a nudged object's
roll), and the hand's goal leads it by ``motion_lead``. As the table turns, the candidate's
reach is checked again every ``replan_yaw`` of turn, and in the pre-grasp a candidate turned
out of reach gives way to one that reaches. The jaws take the widest clearance of an estimated
pose (the hand trails a moving grasp by up to a step). A still target meets none of this.

**What the policy knows.** The robot's own pose (odometry) and arm state; the identity of the
object (its size and candidate set, as a known-object grasp pipeline does); and, per step, the
*estimate* of the target's 3-D position from the configured estimator (``raw``, ``ema``,
``kalman``, ``thm``) fed with the degraded views — never the true pose, except for
``oracle``, which reads the privileged object pose (the upper bound of DESIGN §7).

**Its parts.** ``TargetTracker`` (``target``): the object pose from the views;
``TableFace`` (``table_face``): how close the table lets the base walk; ``GraspPlanner``
(``planning``): the candidate score and the reach checks; ``LiftPath`` (``lift``): the path
from the grasp to the carry pose. This module is the phase machine that sequences them: every
re-plan, retry and phase change is decided in ``ClassicalGraspPolicy.act``.

A candidate that fails in the episode (pre-grasp or grasp not reached in
``max_reach_steps``, the jaw blocked on the object: ``blocked_steps``, ``blocked_goal_gap``,
closed on nothing, a corner pinched: ``min_pinch_fraction``, or the object slipped out in the
lift: ``drop_steps``) is excluded from the re-plans that follow, until only failed candidates
reach after a re-approach (the failures come from the estimate, so they are tried again);
after a drop the hand opens, goes back to the ready pose and ALIGN re-plans from a fresh
estimate.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from controllers.command import close_command
from controllers.gripper import tip_aperture

from ...task.grasp_task import ACTION_SCALE, StepObservation, normalize_action
from .config import CLASSICAL_ESTIMATORS, ESTIMATOR_OPTIONS, JAWS_SHUT, ClassicalConfig, Phase
from .geometry import pixels_to_world, pose, rpy_delta, wrap_half_turn, yaw_of
from .lift import LiftPath
from .motion import TargetMotion
from .planning import GraspPlanner
from .table_face import TableFace
from .target import TargetTracker, box_model

STEP_S = 0.16
"""[s] one high-level step (DESIGN §3)."""
TURNING = 0.05
"""[rad/s] a moving table turning slower than this is taken to slide only (the gait's own
turn deadband: a slower turn command leaves the robot standing)."""


def _carried(T_world_object: np.ndarray) -> np.ndarray:
    """The frame a table carries the object in: its position and its yaw about the vertical.
    A plan rides on this, not on the full pose: an object the jaws nudge rolls (a handle, a
    ball), and a grasp that follows its roll spins round it."""
    return pose(T_world_object[:3, 3], (0.0, 0.0, yaw_of(T_world_object)))


def _planar(forward: float, turn: float) -> np.ndarray:
    """4×4 motion of a frame that advances ``forward`` [m] along its x while turning ``turn``
    [rad] about its z (the chord of the arc)."""
    T = np.eye(4)
    c, s = math.cos(turn), math.sin(turn)
    T[:2, :2] = [[c, -s], [s, c]]
    T[0, 3], T[1, 3] = forward * math.cos(0.5 * turn), forward * math.sin(0.5 * turn)
    return T


class ClassicalGraspPolicy:
    """``act(obs) -> normalized 9-D action``; ``reset(obs, grasps, object_size)`` per episode."""

    def __init__(self, estimator: str = "thm", config: ClassicalConfig | None = None, urdf_path=None,
                 estimator_options: dict | None = None):
        """estimator_options: keyword options of the estimator over ``ESTIMATOR_OPTIONS``'
        (``{"model": PATH}``: the ``tma`` estimator's ONNX model)."""
        if estimator not in CLASSICAL_ESTIMATORS:
            raise ValueError(f"unknown estimator {estimator!r}; valid: {', '.join(CLASSICAL_ESTIMATORS)}")
        self.estimator_name = estimator
        cfg = config or ClassicalConfig()
        self.estimator = None
        if estimator != "oracle":
            from perception import make_estimator

            self.estimator = make_estimator(estimator, **{**ESTIMATOR_OPTIONS.get(estimator, {}),
                                                          **(estimator_options or {})})
        from controllers import ArmKinematics, DLSArmIK

        if urdf_path is None:
            from ...sim.robot import load_robot_description

            urdf_path = load_robot_description().urdf_path
        self.ik = DLSArmIK(ArmKinematics(urdf_path), lam=0.05)
        self.target = TargetTracker(self.estimator, cfg)
        self.table = TableFace(cfg)
        self.planner = GraspPlanner(cfg, self.ik, None if self.estimator is None else self.target.uncertainty)
        self.lift = LiftPath(cfg, self.planner)
        self.motion = TargetMotion()
        self.cfg = cfg
        self.phase = Phase.APPROACH
        self.log: list[str] = []

    @property
    def cfg(self) -> ClassicalConfig:
        return self._cfg

    @cfg.setter
    def cfg(self, cfg: ClassicalConfig) -> None:
        """One config for the policy and its parts (a re-approach changes ``standoff``)."""
        self._cfg = self.target.cfg = self.table.cfg = self.planner.cfg = self.lift.cfg = cfg

    # -- episode ---------------------------------------------------------------------------
    def reset(self, obs: StepObservation, grasps, object_size, com=None) -> None:
        """``grasps``: a ``devigrasp.grasps.GraspSet`` in the object frame; ``com``: the
        object's centre of mass in that frame (``devigrasp.sim.objects.object_com``; None:
        the footprint's centre)."""
        if self.estimator is not None:
            self.estimator.reset()
        self.grasps = grasps
        self.size = np.asarray(object_size, float)
        self.phase = Phase.APPROACH
        self._resume = Phase.APPROACH
        self._plan = None
        self._plan_origin = None
        self.target.reset(getattr(obs, "object_model", None) or box_model(self.size))
        self.planner.reset(grasps, self.size, com, getattr(obs, "object_category", None), self.target.symmetry)
        self.table.reset()
        self.motion.reset()
        self._estimate_now = None
        self._table_turn = None
        self._last_time = None
        self._time = obs.time
        self.pose_estimate = None
        self.committed_pose = None
        self.commits = 0
        self._counter = 0
        self._retries = 0
        self._align_hist = []
        self._dwell = 0
        self._phase_steps = 0
        self._unreachable = 0
        self._lost_steps = 0
        self._gap_hist: list = []
        self._closed_steps = 0
        self._stepped_in = False
        self._staged = None
        self._staged_key = None
        self._stage_age = -1
        self.drops = 0
        self.object_world = None
        self._aim = None
        self.log = []

    @property
    def model(self):
        """The object's model (``perception.ObjectModel``) the pose fits use."""
        return self.target.model

    @property
    def symmetry(self) -> str:
        return self.target.symmetry

    @property
    def last_estimate(self):
        """The estimator's output of the last step (None: the oracle, or before any)."""
        return self.target.last_estimate

    # -- perception ------------------------------------------------------------------------
    def _estimate_object(self, obs: StepObservation):
        """World 4×4 object pose hypothesis, or None when the target is lost."""
        fwd = obs.views.get("forward")
        last = getattr(self, "_last_time", None)
        if self.motion.moving and self.table.point is not None and last is not None:
            # the table's face moves with the target it carries
            self.table.point = self.table.point + self.motion.velocity * (obs.time - last)
        self._last_time = obs.time
        if fwd is not None and self.phase == Phase.APPROACH and self.object_world is not None:
            self.table.update(obs, fwd, self.object_world)
        if self.estimator is None:
            return obs.object_pose_world.copy()
        self.estimator.set_moving(self.motion.moving)
        return self.target.estimate(obs, self.phase, self.log)

    # -- acting ----------------------------------------------------------------------------
    def _toward(self, obs: StepObservation, T_world_target: np.ndarray, gripper: float, v=0.0, omega=0.0,
                max_step: float | None = None, carried: bool = False):
        """Action moving the accumulated goal toward a world pose (seen from the current base,
        so that base drift after planning is compensated); ``max_step`` [m] caps the goal's
        travel per step (the command's own limit otherwise); ``carried``: the target rides with
        the arm base (a lift while the base turns), so the walk is not aimed ahead of."""
        self._aim = T_world_target
        T_ab = obs.arm_base_world
        if self.motion.moving and (v or omega) and not carried:
            # the goal lives in the arm-base frame, which the base carries on during the step:
            # aim from where the commanded walk and turn put it
            T_ab = T_ab @ _planar(v * STEP_S, omega * STEP_S)
        T_target = np.linalg.inv(T_ab) @ T_world_target
        u = np.zeros(9)
        goal = obs.ee_goal
        dp = T_target[:3, 3] - goal[:3]
        if max_step is not None and np.linalg.norm(dp) > max_step:
            dp *= max_step / np.linalg.norm(dp)
        u[:3] = np.clip(dp, -ACTION_SCALE[:3], ACTION_SCALE[:3])
        u[3:6] = np.clip(rpy_delta(goal[3:], T_target[:3, :3]), -ACTION_SCALE[3:6], ACTION_SCALE[3:6])
        u[6] = gripper
        u[7], u[8] = v, omega
        return normalize_action(u)

    def _reached(self, obs: StepObservation, T_world_target: np.ndarray, tight: bool = False) -> bool:
        """The goal is on the target and the measured EE within tolerance of it (``tight``:
        within ``position_tolerance``/``rotation_tolerance``; else twice those)."""
        T_target = np.linalg.inv(obs.arm_base_world) @ T_world_target
        T = obs.ee_pose_arm_base
        dp = np.linalg.norm(T[:3, 3] - T_target[:3, 3])
        R = T[:3, :3].T @ T_target[:3, :3]
        ang = math.acos(max(-1.0, min(1.0, (np.trace(R) - 1) / 2)))
        goal_dp = np.linalg.norm(obs.ee_goal[:3] - T_target[:3, 3])
        k = 1.0 if tight else 2.0
        trail, turn = self._step_trail()
        on_goal = self.cfg.position_tolerance + trail if self.motion.moving else 1e-3
        return (goal_dp < on_goal and dp < self.cfg.position_tolerance * k + trail
                and ang < self.cfg.rotation_tolerance * k + turn)

    def _step_trail(self) -> tuple[float, float]:
        """([m], [rad]) how far a moving target travels and turns in one step, (0, 0) for a still
        one: goal and hand trail it by up to that."""
        if not self.motion.moving:
            return 0.0, 0.0
        return float(np.linalg.norm(self.motion.velocity)) * STEP_S, abs(self.motion.yaw_rate) * STEP_S

    def _turned(self, obs: StepObservation) -> float:
        """[rad] how far the target has turned since the plan, modulo a half turn: the oracle's
        yaw; an estimator's yaw swings between steps under degradation (round bottles and bowls
        have none), so for it the turn its motion fit gives, none on a still target."""
        if self.estimator is None:
            return abs(wrap_half_turn(yaw_of(self.object_world) - self._plan_yaw))
        if self.motion.moving:
            return abs(self.motion.yaw_rate) * max(0.0, obs.time - self._plan_time)
        return 0.0

    def _replan_same_first(self, obs: StepObservation, full: bool = True):
        """Re-plan on the object where it is now: the plan's candidate first (hysteresis: no
        hopping between near-equal candidates on every noisy step), with ``full`` the best
        candidate if that one no longer reaches; the new plan, adopted, or None (kept as it was)."""
        plan = self.planner.plan_first(obs, self.object_world, self._plan[4:6], full)
        if plan is not None:
            self._set_plan(plan, obs)
        return plan

    def _start_lift(self, obs: StepObservation) -> None:
        """LIFT from the plan's grasp (``LiftPath.start``); a turning table's rate is kept for
        ``_ride_table``."""
        self.phase = Phase.LIFT
        self.lift.start(obs, self._plan)
        w = self.motion.yaw_rate if self.motion.moving else 0.0
        self._table_turn = w if abs(w) >= TURNING else None

    def _ride_table(self, obs: StepObservation) -> float:
        """[rad/s] the base's turn while the hand lifts from a turning table (0 otherwise); on
        the first call of a turning lift the lift path starts riding with the arm base.

        A turning table sweeps its faces into a robot that stands still, and a kinematic table
        shoves it over. Turning with the table at its rate leaves only the table's slide along
        its face; walking along as well (the table's velocity under the arm base, along the
        heading) lost more to the trot with a load in the hand than it saved.
        """
        if self._table_turn is None:
            return 0.0
        self.lift.ride(obs)
        return float(np.clip(self._table_turn, -ACTION_SCALE[8], ACTION_SCALE[8]))

    def _in_hand(self, obs: StepObservation) -> bool:
        """The gripper holds something (``gripper_holding``) and the hand is within
        ``in_hand_distance`` of the object's bounding box at its last known pose (object frame:
        origin under the body's centre on its resting face, z up)."""
        if not obs.gripper_holding or self.object_world is None:
            return False
        hand = np.linalg.inv(self.object_world) @ obs.arm_base_world @ obs.ee_pose_arm_base[:, 3]
        half = 0.5 * self.size
        lo, hi = np.array([-half[0], -half[1], 0.0]), np.array([half[0], half[1], self.size[2]])
        outside = np.maximum(lo - hand[:3], 0.0) + np.maximum(hand[:3] - hi, 0.0)
        return float(np.linalg.norm(outside)) < self.cfg.in_hand_distance

    def _fail_candidate(self, obs: StepObservation, why: str) -> None:
        """Give up the current candidate for this episode: retreat to its pre-grasp, re-plan."""
        self.planner.excluded.add((self._plan[4], self._plan[5]))
        # back off from where the hand is now (the failed pre-grasp itself may be out of reach):
        # 8 cm against the approach and 5 cm up
        T = obs.arm_base_world @ obs.ee_pose_arm_base
        T[:3, 3] -= 0.08 * T[:3, 0]
        T[2, 3] += 0.05
        self._retreat_target = T
        self.phase, self._counter = Phase.RETREAT, 0
        self.log.append(f"{obs.step}: {why}: retreat and re-plan")

    def _set_plan(self, plan, obs: StepObservation | None = None) -> None:
        """Adopt ``plan`` and remember the object pose it was made for (``replan_distance``,
        ``replan_yaw``; a moving target: the plan's poses in the object frame, and where the
        target stood from the arm base)."""
        self._plan, self._plan_origin = plan, self.object_world[:3, 3].copy()
        self._plan_yaw = yaw_of(self.object_world)
        self._plan_time = self._time
        inv = np.linalg.inv(_carried(self.object_world))
        self._plan_rel = (inv @ plan[1], inv @ plan[2])
        if obs is not None:
            p = (np.linalg.inv(obs.arm_base_world) @ self.object_world)[:3, 3]
            self._plan_seen = (math.hypot(p[0], p[1]), math.atan2(p[1], p[0]))

    def _follow_plan(self) -> None:
        """The plan's grasp and pre-grasp poses on the object where it is now (a moving target)."""
        rel_grasp, rel_pre = self._plan_rel
        p = self._plan
        T = _carried(self.object_world)
        self._plan = (p[0], T @ rel_grasp, T @ rel_pre, *p[3:])

    @property
    def _stages(self) -> bool:
        """The oracle stages its pre-grasp (``stage_distance`` > 0); an estimator keeps the ready
        pose: a staged hand stands in the forward view's line of sight to the target."""
        return self.estimator is None and self.cfg.stage_distance > 0

    def _staged_pregrasp(self, obs: StepObservation, err: float, bearing: float):
        """APPROACH, ``oracle``: the world pose of the pre-grasp planned from where the base will
        stop (``err`` on, turned by ``bearing``), carried along in the arm-base frame; None
        beyond ``stage_distance``, for a moving target or with nothing in reach. ALIGN keeps
        that candidate while it reaches from the settled base, and the pre-grasp starts next
        to it."""
        cfg = self.cfg
        if (not self._stages or self.motion.moving or self.object_world is None
                or err > cfg.stage_distance):
            self._staged, self._staged_key, self._stage_age = None, None, -1
            return None
        if self._stage_age < 0 or self._stage_age >= cfg.stage_replan:
            T_stop = obs.arm_base_world @ _planar(max(0.0, err), bearing)
            plan = self.planner.plan(replace(self._from_ready(obs), arm_base_world=T_stop), self.object_world)
            self._stage_age = 0
            self._staged_key = None if plan is None else plan[4:6]
            if plan is None:
                self._staged = None
            else:
                # backed off a little more: the base may stop a few centimetres past the standoff
                T = plan[2].copy()
                T[:3, 3] -= cfg.stage_margin * plan[1][:3, 0]
                self._staged = np.linalg.inv(T_stop) @ T
        self._stage_age += 1
        return None if self._staged is None else obs.arm_base_world @ self._staged

    def _from_ready(self, obs: StepObservation) -> StepObservation:
        """``obs`` with the hand and its goal at the fixed ready pose, for the plans of the
        oracle's staged pre-grasp and of its align on a still target: the candidate is chosen
        as from the ready pose, not for being nearest a hand that went ahead to an earlier
        plan's. A moving target is planned from the hand where it is (time counts there)."""
        if not self._stages or self.motion.moving_seen:
            return obs
        cfg = self.cfg
        return replace(obs, ee_pose_arm_base=pose(cfg.ready_position, cfg.ready_rpy),
                       ee_goal=np.array([*cfg.ready_position, *cfg.ready_rpy], float))

    def _clear_ahead(self, obs: StepObservation) -> bool:
        """Nothing in the forward view's middle third stands higher than 15 cm under the arm
        base within ``cfg.search_clear_range`` of it (a table; a ramp or steps rising ahead
        are lower). Fewer than 5 such points count as none."""
        frame = obs.views.get("forward")
        if frame is None:
            return False
        h, w = frame.depth.shape
        v, u = np.mgrid[0:h:2, w // 3: 2 * w // 3: 2]
        d = frame.depth[v, u].astype(float)
        ok = np.isfinite(d) & (d > 0.05)
        if not ok.any():
            return True
        pw = pixels_to_world(frame, u[ok], v[ok], d[ok])
        base = obs.arm_base_world[:3, 3]
        near = np.hypot(pw[0] - base[0], pw[1] - base[1]) < self.cfg.search_clear_range
        return int(np.count_nonzero(near & (pw[2] > base[2] - 0.15))) < 5

    def _pace(self, obs: StepObservation) -> tuple[float, float]:
        """(v, ω) that keep a moving target where it stood from the arm base when the grasp
        was planned (``_plan_seen``), within the command's limits; (0, 0) for a still one."""
        seen = getattr(self, "_plan_seen", None)
        if not self.motion.moving or self.object_world is None or seen is None:
            return 0.0, 0.0
        T_ab_inv = np.linalg.inv(obs.arm_base_world)
        p = (T_ab_inv @ self.object_world)[:3, 3]
        vel = T_ab_inv[:3, :3] @ self.motion.velocity  # the target's velocity in the arm-base frame
        dist, bearing = math.hypot(p[0], p[1]), math.atan2(p[1], p[0])
        radial = np.array([p[0], p[1]]) / max(dist, 1e-6)
        cfg = self.cfg
        # feed-forward: walk and turn as the target moves (its range and bearing rates), plus a
        # gentle pull back to where it stood (the gait's sway makes a stiff loop chatter)
        v = float(np.dot(vel[:2], radial)) + cfg.pace_gain * (dist - seen[0])
        omega = (radial[0] * vel[1] - radial[1] * vel[0]) / max(dist, 0.2) + cfg.pace_gain * (bearing - seen[1])
        return (float(np.clip(v, -cfg.pace_speed, cfg.pace_speed)),
                float(np.clip(omega, -ACTION_SCALE[8], ACTION_SCALE[8])))

    def _dropped(self, obs: StepObservation) -> np.ndarray:
        """The object slipped out of the jaws in LIFT/HOLD: give the candidate up, open and
        go back to the ready pose (looking at the table where the object stood), then ALIGN
        re-plans from the estimate the views refresh meanwhile (the oracle: the true pose)."""
        self.planner.excluded.add((self._plan[4], self._plan[5]))
        self.drops += 1
        self._closed_steps = 0
        self._align_hist = []
        self._retreat_target = self._ready_pose(obs)
        self.log.append(f"{obs.step}: dropped in {self.phase.value}: open, back off and re-plan")
        self.phase, self._counter = Phase.RETREAT, 0
        return self._toward(obs, self._retreat_target, self._open_command())

    def _goal_dwell(self, obs: StepObservation, T_world_target: np.ndarray) -> int:
        """Steps the commanded goal has sat on ``T_world_target`` (the arm had time to get there)."""
        on = np.linalg.norm(obs.ee_goal[:3] - (np.linalg.inv(obs.arm_base_world) @ T_world_target)[:3, 3]) < 1e-3
        self._dwell = self._dwell + 1 if on else 0
        return self._dwell

    def _stalled(self, obs: StepObservation) -> bool:
        """The measured EE has stopped moving (blocked by contact) for 3 steps."""
        p = obs.ee_pose_arm_base[:3, 3].copy()
        hist = self._ee_hist = (getattr(self, "_ee_hist", []) + [p])[-4:]
        return len(hist) == 4 and max(np.linalg.norm(h - p) for h in hist) < 0.002

    def _ready_pose(self, obs: StepObservation) -> np.ndarray:
        """World pose of the hand while the base walks: at ``ready_position``, turned so that
        the wrist camera (looking along the approach axis) points at the object's last
        estimate, but never flatter than ``min_ready_pitch`` nor steeper than ``ready_rpy``'s
        pitch: near a high table a fixed down-and-ahead pose looks short of the object and
        the estimate goes stale. The ``oracle`` needs no view and keeps the fixed pose (a look
        costs it the extra turn to a top-down candidate)."""
        cfg = self.cfg
        pitch, yaw = cfg.ready_rpy[1], cfg.ready_rpy[2]
        if self.object_world is not None and self.estimator is not None:
            c = np.linalg.inv(obs.arm_base_world) @ self.object_world
            d = c[:3, 3] + np.array([0.0, 0.0, 0.5 * self.size[2]]) - np.asarray(cfg.ready_position)
            horizontal = math.hypot(d[0], d[1])
            if horizontal > 0.05:
                pitch = float(np.clip(math.atan2(-d[2], horizontal), cfg.min_ready_pitch, cfg.ready_rpy[1]))
                yaw = float(np.clip(math.atan2(d[1], d[0]), -0.6, 0.6))
        return obs.arm_base_world @ pose(cfg.ready_position, (0.0, pitch, yaw))

    def estimate_uncertainty(self) -> float:
        """[m] horizontal uncertainty of the fused object position (``TargetTracker.uncertainty``)."""
        return self.target.uncertainty()

    def _open_command(self) -> float:
        """g ≥ 0 opens: aperture = 0.03 + 0.067·g m at the tips (see ``task``)."""
        if self._plan is None:
            return 0.5
        # the profile's margin over the width (profiles; 38 mm as measured)
        width = self._plan[3]
        return self.planner.profile(width).open_command(width)

    def _close_command(self) -> float:
        """g < 0 closes with the profile's force bound (``close_torque``: 2 N·m, a mug's rim
        3 N·m; ``controllers.command.close_command`` maps it to g). Only called with a plan."""
        return close_command(self.planner.profile(self._plan[3]).close_torque)

    @property
    def hand_target(self) -> np.ndarray | None:
        """World 4×4 pose the last ``act`` moved the hand's goal toward (None: it held the
        goal where it was)."""
        return self._aim

    @property
    def grasp_aim(self) -> tuple | None:
        """``(candidate index, T_world_target (4, 4), stage)`` when the last ``act`` drove the
        hand to the chosen candidate's pre-grasp (``stage="pregrasp"``) or grasp pose
        (``"grasp"``: the slow final advance and the close), else None. The labels of a
        learner that points at candidates (``learning.teacher``, ``head="pointer"``)."""
        if self._aim is None or self._plan is None:
            return None
        if self._aim is self._plan[1]:
            return int(self._plan[4]), self._aim, "grasp"
        if self._aim is self._plan[2]:
            return int(self._plan[4]), self._aim, "pregrasp"
        return None

    @property
    def lift_aim(self) -> tuple | None:
        """``(T_world_anchor, T_world_target)`` (4×4 each) when the last ``act`` moved the hand
        along the lift (LIFT and HOLD): the grasp pose the lift started from and the waypoint
        it moved the goal toward, else None. The labels of a learner's lift head
        (``learning.teacher``, ``lift_head``)."""
        if self.phase not in (Phase.LIFT, Phase.HOLD) or self._aim is None or self._plan is None:
            return None
        k = self.cfg.lift_label_lookahead
        path = self.lift.path
        if k and self.phase == Phase.LIFT and path:
            return self._plan[1], path[min(self.lift.index + k, len(path) - 1)]
        return self._plan[1], self._aim

    @property
    def grasp_targets(self) -> tuple | None:
        """``(candidate index, T_world_pregrasp, T_world_grasp)`` (4×4 each) of the plan
        whenever ``grasp_aim`` is not None: both stages' targets at every such step, so that a
        pointer learner's offsets are labelled for the stage it is not in yet too."""
        if self.grasp_aim is None:
            return None
        return int(self._plan[4]), self._plan[2], self._plan[1]

    def adopt(self, obs: StepObservation, index: int) -> bool:
        """Switch the pre-grasp to candidate ``index`` (true yaw) when it is reachable and not
        excluded; True if the plan now uses it. Only in the pre-grasp phase, and only for the
        ``oracle`` (its object pose is exact). DAgger (``devigrasp.training``) calls it with the
        candidate a pointer-head learner drives to, so that the expert's labels (which stage,
        which offset) refer to the learner's grasp rather than to a near-equal one of its own."""
        if self.estimator is not None or self.phase != Phase.PREGRASP or self._plan is None:
            return False
        if self._plan[4] == index:
            return True
        if (index, 0.0) in self.planner.excluded or self.object_world is None:
            return False
        plan = self.planner.plan(obs, self.object_world, only=(int(index), 0.0))
        if plan is None:
            return False
        self._set_plan(plan)
        self.log.append(f"{obs.step}: adopted candidate {index} (score {plan[0]:.2f})")
        return True

    def _lead(self, obs: StepObservation, T_obj: np.ndarray) -> float:
        """[s] how far ahead of a moving target the policy aims: in the approach, the walk to
        the standoff at ``cfg.intercept_speed`` plus the time the grasp takes to set up
        (``intercept_extra``); later, the command's lag (``motion_lead``)."""
        if not self.motion.moving:
            return 0.0
        cfg = self.cfg
        if self.phase == Phase.APPROACH:
            p = (np.linalg.inv(obs.arm_base_world) @ T_obj)[:3, 3]
            left = max(0.0, math.hypot(p[0], p[1]) - cfg.standoff)
            # the set-up time fades out over the last 0.3 m: at the standoff the base faces the
            # target itself (a lead that stays ahead of it would be chased for ever)
            lead = left / cfg.intercept_speed + cfg.intercept_extra * min(1.0, left / 0.3)
            return max(cfg.motion_lead, min(cfg.max_intercept_lead, lead))
        return cfg.motion_lead

    def act(self, obs: StepObservation) -> np.ndarray:
        cfg = self.cfg
        self._time = obs.time
        self._aim = None
        T_obj = self._estimate_object(obs)
        holding_phase = self.phase in (Phase.CLOSE, Phase.LIFT, Phase.HOLD)
        # RETREAT backs away to a fixed pose and needs no target: it carries on when the target
        # is lost; ALIGN, next, waits
        if T_obj is None and not holding_phase and self.phase != Phase.RETREAT:
            if self.phase != Phase.WAIT:
                self._resume = self.phase
                self.phase = Phase.WAIT
                self.log.append(f"{obs.step}: target lost in {self._resume.value}: stop and wait")
            if self._resume in (Phase.PREGRASP, Phase.GRASP):
                self._lost_steps += 1
                if self._lost_steps <= cfg.lost_hold_steps:
                    return normalize_action(np.array([0, 0, 0, 0, 0, 0, self._open_command(), 0.0, 0.0]))
                # still lost: the hand over the object hides it from the forward camera and its
                # jaws fill the wrist view. Back off to the pose that looks at the last estimate
                # (away from the object, not toward a stale grasp) and start over from the
                # pre-grasp once the target is back.
                if self._lost_steps == cfg.lost_hold_steps + 1:
                    self.log.append(f"{obs.step}: still lost: back off to look")
                self._resume, self._phase_steps = Phase.PREGRASP, 0
                return self._toward(obs, self._ready_pose(obs), self._open_command())
            # base stopped; the wrist camera keeps looking where the target was last seen.
            # Never seen at all: the wrist camera looks straight ahead and after a few steps
            # the base walks ahead when nothing is near in front (the target is too far to
            # segment), else backs off slowly (a high table's object above the forward view:
            # backing lowers it into the view)
            self._lost_steps += 1
            if self.object_world is None:
                if self._lost_steps > 5 and self._clear_ahead(obs):
                    # the walk's own hand pose: a hand held out level tips the trunk on a ramp
                    return self._toward(obs, obs.arm_base_world @ pose(cfg.ready_position, cfg.ready_rpy), 0.5,
                                        cfg.search_speed)
                v = -0.12 if self._lost_steps > 5 else 0.0
                return self._toward(obs, obs.arm_base_world @ pose(cfg.ready_position, (0.0, 0.0, 0.0)), 0.5, v)
            return self._toward(obs, self._ready_pose(obs), 0.5)
        self._lost_steps = 0
        if self.phase == Phase.WAIT:
            self.phase = self._resume
            self.log.append(f"{obs.step}: target re-acquired, resume {self.phase.value}")
        if T_obj is not None and not holding_phase:
            self._estimate_now = T_obj
            # the motion fit reads the views' own measurements, not the estimate: an estimate
            # converging on a still target drifts for seconds, the measurements do not
            if self.estimator is None:
                self.motion.update(obs.time, T_obj)
            elif self.target.measured is not None:
                T_meas = T_obj.copy()
                T_meas[:3, 3] = self.target.measured
                self.motion.update(obs.time, T_meas, heading=obs.arm_base_world[:3, 0])
            self.object_world = self.motion.predict(T_obj, self._lead(obs, T_obj))
            self.planner.moving = self.motion.moving
            if self.estimator is not None:
                self.pose_estimate = T_obj

        if not holding_phase and self._in_hand(obs):
            # the jaws hold the object although this policy never closed them (a DAgger learner
            # drove the step before): lift from where the hand is, rather than open and start
            # over. The classical policy alone keeps its jaws open until its CLOSE phase.
            T_hand = obs.arm_base_world @ obs.ee_pose_arm_base
            q = self.planner.reach(obs.ee_pose_arm_base, self.planner.q_home)
            if q is not None:
                self._plan = (0.0, T_hand, T_hand, 0.0, -1 if self._plan is None else self._plan[4], 0.0, q)
                self._start_lift(obs)
                self.log.append(f"{obs.step}: the object is in the jaws in {self.phase.value}: lift")
                holding_phase = True

        T_ab_inv = np.linalg.inv(obs.arm_base_world)
        if self.phase == Phase.APPROACH:
            p = (T_ab_inv @ self.object_world)[:3, 3]
            dist = math.hypot(p[0], p[1])
            bearing = math.atan2(p[1], p[0])
            err = dist - cfg.standoff
            edge = self.table.distance(obs)
            tol = cfg.standoff_tolerance
            if edge is not None and edge - cfg.edge_clearance < err:
                # never closer than the table's face allows (the front feet stand under the
                # arm base: closer and they kick the table)
                err = edge - cfg.edge_clearance
                if self._unreachable:
                    # nothing was in reach from where the base stopped: close the last
                    # centimetres to the table (with the standoff tolerance the re-approach
                    # stopped where it stood and re-planned in a loop)
                    tol = cfg.edge_tolerance
            v = cfg.k_v * err
            if self.motion.moving and dist > 1e-6:
                # feed-forward of the target's range rate: a table moving away would otherwise
                # hold the proportional walk a few centimetres short for the whole episode
                vel = T_ab_inv[:3, :3] @ self.motion.velocity
                v += float(vel[0] * p[0] + vel[1] * p[1]) / dist
            v = float(np.clip(v, -ACTION_SCALE[7], ACTION_SCALE[7]))
            if abs(bearing) > 0.4:
                v = min(v, 0.05)
            omega = float(np.clip(cfg.k_omega * bearing, -ACTION_SCALE[8], ACTION_SCALE[8]))
            # a moving target drifts off the heading as the base turns after it: the arm's
            # lateral reach makes up the rest
            heading_tol = cfg.heading_tolerance * (3.0 if self.motion.moving else 1.0)
            if self.motion.moving:
                # the led point runs ahead for as long as the base walks after it: the walk
                # ends on the target itself at the standoff
                q = (T_ab_inv @ T_obj)[:3, 3]
                err_now = math.hypot(q[0], q[1]) - cfg.standoff
                if edge is not None:
                    err_now = min(err_now, edge - cfg.edge_clearance)
                near, facing = abs(err_now) < tol, abs(math.atan2(q[1], q[0])) < heading_tol
            else:
                near, facing = abs(err) < tol or err < 0, abs(bearing) < heading_tol
            if near and facing:
                self.phase, self._counter = Phase.ALIGN, 0
                where = f", table face {edge:.2f} m" if edge is not None else ""
                self.log.append(f"{obs.step}: at standoff ({dist:.2f} m{where}): align")
                v = omega = 0.0
            # meanwhile bring the gripper to a ready pose, pointing down and ahead (saves the
            # ~25 steps the 0.06 rad/step rotation limit costs after stopping); the oracle's,
            # near the standoff, to the pre-grasp it will plan there
            hand = self._staged_pregrasp(obs, err, bearing)
            return self._toward(obs, self._ready_pose(obs) if hand is None else hand, 0.5, v, omega)

        if self.phase == Phase.ALIGN:
            self._counter += 1
            settled = abs(obs.base_velocity[0]) < 0.03 and abs(obs.base_velocity[1]) < 0.05
            self._align_hist.append(self.object_world[:3, 3].copy())
            recent = np.array(self._align_hist[-cfg.converge_window:])
            converged = len(recent) >= cfg.converge_window and float(recent.std(axis=0).max()) < cfg.converge_std
            if self.motion.moving:
                # the target does not stand still for the base to settle: plan on the fitted
                # motion once it has the window
                settled = converged = len(recent) >= cfg.converge_window
            # after three fruitless re-approaches, re-plan only every ~12 steps (each plan runs
            # the IK on every candidate; nothing changes while the object stays out of reach)
            wait = 3 if self._unreachable < 3 else 12
            if self._counter < wait or ((not settled or not converged) and self._counter < cfg.max_align_steps):
                if self.motion.moving:  # keep the target at the standoff, dead ahead
                    p = (T_ab_inv @ self.object_world)[:3, 3]
                    v = float(np.clip(cfg.k_v * (math.hypot(p[0], p[1]) - cfg.standoff), -cfg.pace_speed, cfg.pace_speed))
                    omega = float(np.clip(cfg.k_omega * math.atan2(p[1], p[0]), -ACTION_SCALE[8], ACTION_SCALE[8]))
                    return normalize_action(np.array([0, 0, 0, 0, 0, 0, 0.5, v, omega]))
                return normalize_action(np.array([0, 0, 0, 0, 0, 0, 0.5, 0, 0]))
            # the candidate the hand went ahead to first, while it still reaches from here
            key = self._staged_key
            if key is not None and tuple(key) in self.planner.excluded:
                key = None
            plan = self.planner.plan_first(self._from_ready(obs), self.object_world, key)
            if plan is None and self.planner.excluded and self._unreachable >= 1:
                # stepping closer did not help (the table holds the base back) and only the
                # candidates that failed reach: a failure came from the estimate, not the
                # candidate, so try them again on the refreshed estimate
                self.planner.excluded.clear()
                plan = self.planner.plan(self._from_ready(obs), self.object_world)
                if plan is not None:
                    self.log.append(f"{obs.step}: only failed candidates reach: try them again")
            if plan is None:
                # nothing reachable from here: step closer (or back) and try again
                p = (T_ab_inv @ self.object_world)[:3, 3]
                self._unreachable += 1
                self.log.append(f"{obs.step}: no reachable candidate at {p[0]:.2f} m: re-approach")
                self.cfg = replace(self.cfg, standoff=max(0.3, self.cfg.standoff - 0.05))
                self.phase = Phase.APPROACH
                return normalize_action(np.array([0, 0, 0, 0, 0, 0, 0.5, 0, 0]))
            back_off = float(np.linalg.norm(plan[2][:3, 3] - plan[1][:3, 3]))
            edge = self.table.distance(obs)
            room = None if edge is None else edge - cfg.edge_clearance
            if (back_off < cfg.pregrasp_offset_min - 1e-3 and not self._stepped_in and room is not None
                    and room > cfg.step_in and self.cfg.standoff - cfg.step_in >= 0.3):
                # only a short back-off reaches from here, which brushes the open jaws over the
                # object's top on the way to the pre-grasp: step in once, as the table allows
                self._stepped_in = True
                self.cfg = replace(self.cfg, standoff=self.cfg.standoff - cfg.step_in)
                self.phase = Phase.APPROACH
                self.log.append(f"{obs.step}: back-off {back_off * 1e3:.0f} mm only, table face {edge:.2f} m:"
                                " step in")
                return normalize_action(np.array([0, 0, 0, 0, 0, 0, 0.5, 0, 0]))
            self._set_plan(plan, obs)
            self._align_hist = []
            self._phase_steps = 0
            self.phase = Phase.PREGRASP
            self.log.append(f"{obs.step}: candidate {plan[4]} (score {plan[0]:.2f}, width {plan[3]*1000:.0f} mm,"
                            f" back-off {back_off * 1e3:.0f} mm)")

        if self.motion.moving and self._plan is not None and self.phase in (Phase.PREGRASP, Phase.GRASP, Phase.CLOSE):
            self._follow_plan()
            turned = self._turned(obs)
            k = 1.0 if self.phase == Phase.PREGRASP else 2.0
            if self.phase != Phase.CLOSE and turned > k * cfg.replan_yaw:
                # a turning table turns the grasp riding on it out of the arm's reach: check the
                # candidate where it is now, and in the pre-grasp change to one that reaches if
                # it does not (in the final advance the jaws are at the object: carry on)
                before = self._plan[4:6]
                plan = self._replan_same_first(obs, full=self.phase == Phase.PREGRASP)
                if plan is not None and plan[4:6] != before:
                    self.log.append(f"{obs.step}: the target turned {math.degrees(turned):.0f}°:"
                                    f" re-planned (candidate {plan[4]})")
        elif self.phase in (Phase.PREGRASP, Phase.GRASP) and self._plan_origin is not None:
            moved = np.linalg.norm(self.object_world[:3, 3] - self._plan_origin)
            # re-planning on an estimator's swinging yaw makes the hand chase a turning grasp
            turned = self._turned(obs)
            k = 1.0 if self.phase == Phase.PREGRASP else 2.0
            if moved > k * cfg.replan_distance or turned > k * cfg.replan_yaw:
                plan = self._replan_same_first(obs)
                if plan is not None:
                    how = f", turned {math.degrees(turned):.0f}°" if self.estimator is None else ""
                    self.log.append(f"{obs.step}: estimate moved {moved * 100:.0f} cm{how}: re-planned (candidate {plan[4]})")

        g_open = self._open_command()
        if self.phase in (Phase.PREGRASP, Phase.GRASP):
            self._phase_steps += 1
            if self._phase_steps > cfg.max_reach_steps and self._retries < cfg.max_retries:
                # the arm cannot get there (the pose is beyond what the whole body reaches in
                # this stance): give the candidate up and re-plan
                self._retries += 1
                self._fail_candidate(obs, f"{self.phase.value} not reached in {cfg.max_reach_steps} steps")
                return self._toward(obs, self._plan[2], g_open)

        if self.phase == Phase.PREGRASP:
            pre = self._plan[2]
            if self._reached(obs, pre):
                self.phase, self._gap_hist = Phase.GRASP, []
                # the final advance starts from this belief (the benchmark's pose error: the
                # estimate of this step, not the lead a moving target is aimed with)
                self.committed_pose = (self._estimate_now if self._estimate_now is not None
                                       else self.object_world).copy()
                self.commits += 1
            return self._toward(obs, pre, g_open, *self._pace(obs))

        if self.phase == Phase.GRASP:
            target = self._plan[1]
            T_target = T_ab_inv @ target
            goal_gap = np.linalg.norm(obs.ee_goal[:3] - T_target[:3, 3])
            self._gap_hist = (self._gap_hist + [np.linalg.norm(obs.ee_pose_arm_base[:3, 3] - T_target[:3, 3])])[-4:]
            # still short of the loose reach (``_reached``'s 2 × tolerance) and no nearer in 3 steps
            no_progress = (len(self._gap_hist) == 4 and self._gap_hist[-1] > 2 * cfg.position_tolerance
                           and self._gap_hist[0] - self._gap_hist[-1] < 0.002)
            # a moving target's goal trails the grasp by up to a step
            blocked_gap = cfg.blocked_goal_gap + self._step_trail()[0]
            if self._reached(obs, target, tight=True) or (self._reached(obs, target) and self._stalled(obs)):
                self.phase, self._counter = Phase.CLOSE, 0
            elif (self._goal_dwell(obs, target) >= cfg.blocked_steps
                  or (no_progress and goal_gap < blocked_gap)):
                # blocked short of the grasp (a jaw landed on the object: the estimate is off)
                if self._retries < cfg.max_retries:
                    self._retries += 1
                    self._fail_candidate(obs, "blocked short of the grasp")
                else:
                    self.phase, self._counter = Phase.CLOSE, 0
            return self._toward(obs, target, g_open, *self._pace(obs), max_step=cfg.grasp_speed)

        if self.phase == Phase.CLOSE:
            self._counter += 1
            fully_closed = abs(obs.gripper_q) < JAWS_SHUT
            if obs.gripper_holding or (self._counter >= cfg.close_steps and not fully_closed
                                       and self._counter >= 2 * cfg.close_steps):
                aperture, width = tip_aperture(obs.gripper_q), self._plan[3]
                if aperture < cfg.min_pinch_fraction * width and self._retries < cfg.max_retries:
                    self._retries += 1
                    self._fail_candidate(obs, f"pinched {aperture * 1e3:.0f} mm of a {width * 1e3:.0f} mm grasp")
                    return self._toward(obs, self._plan[1], self._close_command(), *self._pace(obs))
                self._start_lift(obs)
                self.log.append(f"{obs.step}: holding (aperture {abs(obs.gripper_q):.2f} rad): lift")
            elif self._counter >= cfg.close_steps and fully_closed:
                if self._retries < cfg.max_retries:
                    self._retries += 1
                    self._fail_candidate(obs, "closed on nothing")
            return self._toward(obs, self._plan[1], self._close_command(), *self._pace(obs))

        if self.phase == Phase.RETREAT:
            self._counter += 1
            back = self._retreat_target
            if self._reached(obs, back) or self._counter > 12:
                self.phase, self._counter = Phase.ALIGN, 2
            return self._toward(obs, back, g_open)

        # LIFT (along the joint-space path) and HOLD
        self._closed_steps = self._closed_steps + 1 if abs(obs.gripper_q) < JAWS_SHUT else 0
        if self._closed_steps >= cfg.drop_steps:
            return self._dropped(obs)
        omega = self._ride_table(obs)
        if self.phase == Phase.LIFT:
            target, last = self.lift.advance(obs)
            if last and self._reached(obs, target):
                self.phase = Phase.HOLD
            return self._toward(obs, target, self._close_command(), omega=omega, carried=self.lift.riding)
        return self._toward(obs, self.lift.waypoint(obs, -1), self._close_command(), omega=omega,
                            carried=self.lift.riding)

