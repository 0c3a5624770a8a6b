"""The classical grasp policy: no training, driven only by a target estimator and the
object's offline grasp candidates.

Phases (``Phase``): ``approach`` (walk and turn until the arm base stands ``standoff`` in front
of the target) → ``align`` (stop, let the base settle, re-plan) → ``pregrasp`` (move the
end-effector to the chosen candidate backed off ``pregrasp_offset`` along its approach axis,
gripper open to the object's width plus a margin) → ``grasp`` (advance along the approach
axis, close) → ``lift`` → ``hold``. A ``wait`` phase stops the base and the arm whenever the
target estimate is invalid, so the policy never charges toward a stale goal; it resumes the
interrupted phase when the estimate comes back. In the final reach (``pregrasp``, ``grasp``) a
target no camera has a line of sight to (the open jaws stand in front of it:
``perception.point_visibility``) is hidden, not lost, and its estimate is held up to
``occluded_max_age`` steps; a ``retreat`` backs off to a fixed pose and needs no target.

**What the policy knows.** The robot's own pose (odometry) and arm state; the identity of the
object (its size and candidate set, as a known-object grasp pipeline does); and, per step, the
*estimate* of the target's 3-D position from the configured estimator (``raw``, ``ema``,
``kalman``, ``thm``) fed with the degraded views — never the true pose, except for
``oracle``, which reads the privileged object pose (the upper bound of DESIGN §7).

**From the views to an object pose.** The policy knows the object's model
(``obs.object_model``, a ``perception.ObjectModel``). Each step, each view's degraded mask and
depth give a pose measurement (``perception.estimate_pose``: the model's silhouette fitted to
the mask, the clean depth where there is any, on the table top seen around the object,
``perception.estimate_support``), started from the current estimate. The task's localisation
jitter moves each view's measured position (DESIGN §5); the estimator fuses the
measurements' positions and yaws (modulo the model's symmetry) over time. The object rests on
the table: the estimate's height is the median table top of the last ``support_window``
readings.

**Candidate score** (the classical counterpart of the paper's state-conditioned grasp
attention), for each candidate transformed into the arm-base frame by the current base pose::

    score = reach · (w_quality·quality + w_top·top + w_clear·clearance + w_near·nearness
                     + w_turn·turn + w_com·com + profile)

- ``reach`` ∈ {0, 1}: an approach axis tilted at most ``max_back_tilt`` back toward the robot,
  and DLS IK (``controllers.DLSArmIK``, λ = 0.05) reaches both the grasp and
  the pre-grasp pose within 1 cm / 0.1 rad inside the joint limits, from the current arm
  configuration (ROBOT-NOTES: top-down and tilted approaches reach, side approaches mostly
  do not; the base pose is the lever: ``approach`` sets it so the target sits ``standoff``
  ahead);
- ``quality``: the sampler's geometric score (antipodality, centring on the pads);
- ``top`` = −approach·z: 1 for a vertical top-down approach, 0 for a horizontal one;
- ``clearance``: height of the pinch point above the table top, saturating at 3 cm
  (robust to estimate error in z);
- ``nearness`` = exp(−‖p_grasp − p_ee‖ / 0.3): shorter arm motions;
- ``turn`` = exp(−θ / 1 rad), θ the largest roll/pitch/yaw change from the commanded
  orientation to the candidate's: the goal turns at most 0.06 rad per step and angle;
- ``com`` = exp(−d / 5 cm), d the horizontal distance from the pinch point to the object's
  centre of mass: a hammer pinched at the end of its handle (14 cm from the centre of mass,
  which sits in the head) turned out of the jaws 3 cm into the lift;
- plus the object's execution profile (``devigrasp.grasps.profiles``): ``tilt_weight ·
  tilt_score(−approach·z)`` and −1 for a candidate that breaks the profile's geometry (a box
  pinched too shallow for the closing jaw's tip, a cap pinched too near its top), so such
  candidates are tried last. The pinch point, fixed-jaw clearance and opening come from the
  profile too.

A candidate that fails in the episode (pre-grasp or grasp not reached in
``max_reach_steps``, the jaw blocked on the object: ``blocked_steps``, ``blocked_goal_gap``,
closed on nothing, a corner pinched: ``min_pinch_fraction``, or the object slipped out in the
lift: ``drop_steps``) is excluded from the re-plans that follow, until only failed candidates
reach after a re-approach (the failures come from the estimate, so they are tried again);
after a drop the hand opens, goes back to the ready pose and ALIGN re-plans from a fresh
estimate.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from controllers.command import close_command
from controllers.gripper import tip_aperture
from controllers.model import matrix_to_rpy, rpy_to_matrix
from perception import point_visibility
from perception.pose import ObjectModel, estimate_pose, estimate_support

from ..task.grasp_task import ACTION_SCALE, StepObservation, normalize_action

CLASSICAL_ESTIMATORS = ("oracle", "raw", "ema", "kalman", "thm")

JAWS_SHUT = 0.02
"""[rad] ``|jointGripper|`` below this: the jaws are shut on nothing (CLOSE, and a drop in the lift)."""

ESTIMATOR_OPTIONS = {
    "ema": {"alpha": 0.3},
    "kalman": {"r0": 0.045, "accel_std": 0.002},
    "thm": {"inertia": 30.0},
}
"""Estimator settings for a static table-top target (what every row of the benchmark tracks
until it is lifted). EMA keeps the paper's VBC+EMA α = 0.3. The pose fits are millimetre-exact
before the jitter, so what is left to average is the jitter: Kalman's R₀ (0.045 m) is the
per-axis jitter of ``difficult``, its acceleration noise small; THM's recovery inertia 30
(``perception`` defaults to 3) averages the persistent hypothesis over ~30 measurements."""


class Phase(str, enum.Enum):
    APPROACH = "approach"
    ALIGN = "align"
    PREGRASP = "pregrasp"
    GRASP = "grasp"
    CLOSE = "close"
    LIFT = "lift"
    HOLD = "hold"
    WAIT = "wait"
    RETREAT = "retreat"


@dataclass(frozen=True)
class ClassicalConfig:
    standoff: float = 0.45
    """Target distance ahead of the arm base at which the base stops [m]."""
    standoff_tolerance: float = 0.04
    edge_clearance: float = 0.12
    """[m] closest the arm base comes to the table's face (front feet ~8 cm off it)."""
    edge_tolerance: float = 0.015
    """[m] how near ``edge_clearance`` a re-approach stops when the table holds it back.
    Always (not only after an unreachable plan) it lost 2 mugs of 33 and won a hammer."""
    edge_band: tuple = (0.01, 0.10)
    """[m] below the object's base height: where the table's face is looked for."""
    heading_tolerance: float = 0.08
    """[rad]"""
    k_v: float = 1.2
    k_omega: float = 1.5
    pregrasp_offset: float = 0.10
    """[m] back-off along the approach axis before the final advance."""
    pregrasp_offset_min: float = 0.065
    """[m] the back-off used when ``pregrasp_offset`` is out of reach (the open jaws' tips
    still clear a ball's top by ~3 cm)."""
    pregrasp_offset_last: float = 0.035
    """[m] the last resort: a top-down pre-grasp above a box 0.54 m out, 2 cm above the table
    top, is out of the Z1's reach at 6.5 cm (joint 4 binds) and within it at 3.5 cm; the
    jaws, opened ~4 cm wider than the object, still straddle it."""
    position_tolerance: float = 0.008
    """[m] the arm has reached a waypoint when the measured EE is this close."""
    rotation_tolerance: float = 0.12
    """[rad]"""
    lost_hold_steps: int = 6
    """Steps the hand stands still when the target is lost near the object, before it backs
    off to look (thm at difficult: 2 of the 10 failures of the 30 benchmark episodes waited
    there to the timeout, the target hidden by the hand)."""
    converge_window: int = 5
    converge_std: float = 0.006
    """[m] ALIGN waits (standing) until the object estimate's std over the last
    ``converge_window`` steps is below this, or ``max_align_steps`` have passed."""
    max_align_steps: int = 18
    blocked_steps: int = 6
    """GRASP: the goal has sat on the grasp this many steps but the EE is not there: a jaw is
    on the object (estimate off) -> retreat and re-plan."""
    blocked_goal_gap: float = 0.005
    """[m] GRASP: the hand, farther from the grasp than ``_reached``'s loose tolerance (16 mm),
    came no nearer in 3 steps (by 2 mm) while the goal is this near it: blocked as well. The
    base creeps back 1–3 mm a step while the arm presses on the object, which keeps the 1 mm
    goal test of ``blocked_steps`` from counting: a soap box's hand stood 29 mm above its
    grasp for 11 steps until ``max_reach_steps`` gave it up."""
    max_reach_steps: int = 40
    """Steps PREGRASP + GRASP may take before the candidate is given up."""
    close_steps: int = 3
    min_pinch_fraction: float = 0.35
    """CLOSE: jaws that stop at less than this fraction of the candidate's width hold a corner
    or an edge (the estimate was off by centimetres): open, give the candidate up, re-plan.
    Oracle and thm benchmark logs (flat, seen, 120 episodes): the grasps held at 23 % (a
    65 mm tea box pinched at 15 mm) and 9 % (a screwdriver) slipped out in the lift; the
    lowest that held was 51 % (a soap box)."""
    drop_steps: int = 2
    """LIFT/HOLD: the jaws fully closed (``JAWS_SHUT``) this many steps: the object has
    slipped out. Open, go back to the ready pose and re-plan from a fresh estimate (before,
    the policy held an empty hand to the timeout: a 5 cm cube pinched off-centre slid out
    at 0.25 m)."""
    follow_goal: bool = False
    """DAgger labelling (``devigrasp.training`` sets it): the lift continues from the remaining
    waypoint nearest the accumulated goal, which a learner may have moved ahead of the path.
    Off for the classical policy itself: skipping ahead by position dropped the path's
    rotations and tilted the robot with a screwdriver (held-out seeds, oracle)."""
    lift_label_lookahead: int = 0
    """DAgger labelling: ``lift_aim`` names the lift waypoint this many past the one the
    policy moves toward (the last one at most); the policy's own command is unchanged. A lift
    head trained on the waypoint being moved to learned a target ~1 mm ahead of the goal
    where a learner's lift left the path (the pointer student's lifts crawled at 1–2 mm a
    step and timed out with the object in its jaws, fourteenth session)."""
    in_hand_distance: float = 0.06
    """[m] the hand (the EE frame) nearer the object's bounding box than this while the
    gripper holds something: the object is in the jaws (``_in_hand``; measured in oracle
    grasps: 0 inside a bottle's box; 4–8 cm from the origin of a hammer, a tea box, a bowl and
    a mug, whose boxes hold the hand)."""
    grasp_speed: float = 0.012
    """[m/step] the final advance along the approach axis: at the command's 2 cm/step the
    whole-body tracking swung the jaws 1.5 cm sideways on the way down (bowl rims missed)."""
    ready_position: tuple = (0.30, 0.0, 0.22)
    """[m] arm-base frame: where the gripper waits while the base approaches."""
    ready_rpy: tuple = (0.0, 1.2, 0.0)
    """[rad] pointing down and ahead: close to most top-down and tilted candidates; the
    pitch is the steepest the look-at ready pose uses (``_ready_pose``)."""
    min_ready_pitch: float = 0.3
    """[rad] the flattest the ready pose looks (at a high table's object)."""
    lift_height: float = 0.42
    lift_top: float = 0.60
    """[m] arm-base frame: the highest the lift pose goes. At 0.55 the IK's pose landed at
    0.533 and a tall mug gripped at its rim hung 4 mm short of the task's 0.35 m
    (thm at difficult, held-out seed 4). Benched against 0.55 (flat, seen, 30 episodes a cell):
    oracle unchanged on seeds 0–2 and 3–5 (93.3 %, 90.0 %); thm 70.0 → 73.3 % on 0–2 (a
    bottle), 63.3 % on 3–5 (the mug won, a screwdriver lost: it slipped from 0.03 rad jaws
    on a lift path that turned the wrist earlier)."""
    initial_lift: float = 0.03
    """[m] straight up (no rotation) before the lift swings to its final pose."""
    step_in: float = 0.06
    """[m] ALIGN: when the best candidate reaches only with the last-resort back-off
    (``pregrasp_offset_last``) and the table's face leaves this much room, the base steps this much
    closer first (once per episode). An oracle's 60 mm block 0.49 m ahead (the table's face
    0.28 m) planned a 35 mm back-off, and the open jaws pushed the block on the way in."""
    replan_distance: float = 0.03
    """[m] re-plan when the estimated object moves this much (twice this in GRASP)."""
    replan_yaw: float = 0.15
    """[rad] ... or (``oracle`` only) turns this much about the vertical, modulo a half turn
    (twice in GRASP):
    the open jaws nudged a 60 mm block 1.6 cm and turned it on the way to a pre-grasp 3.5 cm
    above it, and the oracle's final advance, planned for the old yaw, landed a jaw on its top
    (held-out seed 3)."""
    max_estimate_age: int = 8
    """An estimate not refreshed by a measurement for more steps than this counts as lost
    (1.3 s): short holds are what THM and the filters are for; acting longer on a stale
    estimate would be charging on."""
    occluded_max_age: int = 24
    """PREGRASP/GRASP: an estimate older than ``max_estimate_age`` still counts, up to this age,
    while no camera has a clear line of sight to it (``perception.point_visibility``: something,
    here the robot's own jaws, stands nearer at its pixel, or it is off every image, or no
    depth there: a dropped mask takes its depth along) two steps running. The
    wrist camera looks past the open jaws, and a thin tool or a low box under the pre-grasp
    drops behind the near jaw: thm at level ``none`` lost a screwdriver there on every try
    and waited, backed off and came back to the timeout. A view that could see the point but
    has no target in it is a real loss (a dropped mask, a moved object): the usual limit."""
    occlusion_margin: float = 0.05
    """[m] how much nearer than the estimate the depth at its pixel must be to hide it."""
    support_window: int = 20
    """table-top readings in the median that sets the object's base height"""
    max_retries: int = 3
    estimate_clearance: dict = field(default_factory=lambda: {
        "bowl": 0.015, "box": 0.010, "mug": 0.010, "tool": 0.010, "bottle": 0.006, "ball": 0.003,
        "user": 0.008})
    """[m] fixed jaw to the object's face when the target is estimated (``_profile``), per
    category. 15 mm for every category (thm at difficult, 33 episodes): bowls 4/6 → 6/6, but
    balls rolled away from the longer push of the closing jaw and boxes' top-edge rule failed;
    balls keep their profile's 3 mm."""
    estimate_margin: float = 0.010
    """[m] extra opening when the target is estimated."""
    estimate_uncertainty_full: float = 0.01
    """[m] estimate uncertainty (``estimate_uncertainty``) at which the clearance and opening
    are widened fully; a millimetre-exact fit (clean views) grasps with the true-pose profile."""
    max_back_tilt: float = 0.17
    """Largest component of the approach axis pointing back at the robot (sin 10°)."""
    w_quality: float = 0.3
    w_top: float = 0.4
    w_clear: float = 0.2
    w_near: float = 0.1
    w_turn: float = 0.3
    """The hand turns at most 0.06 rad per step: a candidate rolled 180° about its approach
    axis (the one-moving-jaw gripper's fixed jaw on the other side) costs 52 steps of turning,
    more than ``max_reach_steps`` (seen on balls, whose candidates come at every roll)."""
    w_com: float = 0.4
    com_scale: float = 0.05
    """[m] the ``com`` term halves every ~3.5 cm of pinch-to-centre-of-mass distance."""


class ClassicalGraspPolicy:
    """``act(obs) -> normalized 9-D action``; ``reset(obs, grasps, object_size)`` per episode."""

    def __init__(self, estimator: str = "thm", config: ClassicalConfig | None = None, urdf_path=None):
        if estimator not in CLASSICAL_ESTIMATORS:
            raise ValueError(f"unknown estimator {estimator!r}; valid: {', '.join(CLASSICAL_ESTIMATORS)}")
        self.estimator_name = estimator
        self.cfg = config or ClassicalConfig()
        self.estimator = None
        if estimator != "oracle":
            from perception import make_estimator

            self.estimator = make_estimator(estimator, **ESTIMATOR_OPTIONS.get(estimator, {}))
        from controllers import ArmKinematics, DLSArmIK

        if urdf_path is None:
            from ..sim.robot import load_robot_description

            urdf_path = load_robot_description().urdf_path
        self.ik = DLSArmIK(ArmKinematics(urdf_path), lam=0.05)
        self._q_home = np.array([0.0, 0.6, -0.9, 0.3, 0.0, 0.0])
        self.phase = Phase.APPROACH
        self.log: list[str] = []

    # -- episode ---------------------------------------------------------------------------
    def reset(self, obs: StepObservation, grasps, object_size, com=None) -> None:
        """``grasps``: a ``devigrasp.grasps.candidates.GraspSet`` in the object frame; ``com``: the
        object's centre of mass in that frame (``devigrasp.sim.objects.object_com``; None:
        the footprint's centre)."""
        if self.estimator is not None:
            self.estimator.reset()
        self.grasps = grasps
        self.size = np.asarray(object_size, float)
        com = np.zeros(3) if com is None else np.asarray(com, float).reshape(3)
        # horizontal pinch-to-centre-of-mass distance of every candidate (the lever the
        # object's weight turns the grasp with)
        self._com_term = np.exp(-np.linalg.norm(grasps.poses[:, :2, 3] - com[:2], axis=1) / self.cfg.com_scale)
        self.phase = Phase.APPROACH
        self._resume = Phase.APPROACH
        self._plan = None
        self._plan_origin = None
        self._category = getattr(obs, "object_category", None)
        self.model = getattr(obs, "object_model", None) or _box_model(self.size)
        self.symmetry = self.model.symmetry
        self.pose_estimate = None
        self.committed_pose = None
        self.commits = 0
        self._scatter: list = []
        self._n_measured = 0
        self._counter = 0
        self._retries = 0
        self._align_hist = []
        self._support: list = []
        self._dwell = 0
        self._phase_steps = 0
        self._excluded: set = set()
        self._unreachable = 0
        self._lost_steps = 0
        self._occluded_logged = False
        self._visible_misses = 0
        self._gap_hist: list = []
        self._edge_world = None
        self._closed_steps = 0
        self._stepped_in = False
        self.drops = 0
        self.object_world = None
        self.last_estimate = None
        self._aim = None
        self.log = []

    # -- perception ------------------------------------------------------------------------
    def _estimate_object(self, obs: StepObservation):
        """World 4×4 object pose hypothesis, or None when the target is lost."""
        fwd = obs.views.get("forward")
        if fwd is not None and self.phase == Phase.APPROACH:
            self._update_edge(obs, fwd)
        if self.estimator is None:
            return obs.object_pose_world.copy()
        prior = None
        est = self.last_estimate
        if est is not None and est.valid and est.position is not None:
            prior = (float(est.position[0]), float(est.position[1]), float(est.yaw or 0.0))
        measurements = []
        for name, frame in obs.views.items():
            reading = estimate_support(frame)
            if reading is not None:
                self._support.append(reading.height)
            support = self._support_z() if self._support else None
            if support is None:
                measurements.append(None)
                continue
            m = estimate_pose(frame, self.model, support, prior)
            if m.valid:
                m = m.with_position(obs.jitter(m.position, name))
            measurements.append(m)
        est = self.estimator.update(measurements, obs.time)
        self.last_estimate = est
        if not est.valid or est.position is None:
            return None
        for m in measurements:
            if m is not None and m.valid:
                self._scatter = (self._scatter + [float(np.linalg.norm(m.position[:2] - est.position[:2]))])[-20:]
                self._n_measured += 1
        if est.age <= self.cfg.max_estimate_age:
            self._occluded_logged, self._visible_misses = False, 0
        elif not self._hidden_by_the_hand(obs, est):
            return None
        origin = np.asarray(est.position, float).copy()
        # the object rests on the table: its base is the table top seen around it
        origin[2] = self._support_z()
        T = np.eye(4)
        T[:3, :3] = rpy_to_matrix(0.0, 0.0, float(est.yaw or 0.0))
        T[:3, 3] = origin
        return T

    def _hidden_by_the_hand(self, obs: StepObservation, est) -> bool:
        """In the final reach, a stale estimate that no camera could see (``occluded_max_age``):
        lost once a view had a clear line of sight to it and no target in it twice running
        (once may be the estimate's error placing the point beside the object)."""
        if self.phase not in (Phase.PREGRASP, Phase.GRASP) or est.age > self.cfg.occluded_max_age:
            return False
        p = np.asarray(est.position, float)
        seen = any(point_visibility(f, p, margin=self.cfg.occlusion_margin) == "visible"
                   for f in obs.views.values())
        self._visible_misses = self._visible_misses + 1 if seen else 0
        if self._visible_misses >= 2:
            return False
        if not self._occluded_logged:
            self._occluded_logged = True
            self.log.append(f"{obs.step}: target hidden by the hand in {self.phase.value}: hold its estimate")
        return True

    def _update_edge(self, obs: StepObservation, frame) -> None:
        """Track the table's front face from the forward depth image (not the target mask).

        Points just below the object's base height (``edge_band``: 1–10 cm under it, so the
        terrain's steps and ramps, lower than any table top, are left out), in a corridor
        ±0.35 m wide ahead of the arm base and nearer than the object, are the table's face
        below its top edge; the 5th percentile of their distance along the heading is kept in
        the world frame (the face leaves the view as the robot closes in; the table is static).
        """
        if self.object_world is None:
            return
        d = frame.depth[::2, ::2]
        m = frame.mask[::2, ::2]
        v, u = np.nonzero((d > 0.05) & (d < 2.5) & ~m)
        if u.size < 5:
            return
        pw = _pixels_to_world(frame, 2 * u, 2 * v, d[v, u].astype(float))
        base_z = self.object_world[2, 3]
        band = (pw[2] < base_z - self.cfg.edge_band[0]) & (pw[2] > base_z - self.cfg.edge_band[1])
        if band.sum() < 5:
            return
        T_ab = obs.arm_base_world
        rel = np.linalg.inv(T_ab)[:3, :3] @ (pw[:, band] - T_ab[:3, 3:4])
        obj_x = (np.linalg.inv(T_ab) @ self.object_world)[0, 3]
        keep = (np.abs(rel[1]) < 0.35) & (rel[0] > 0.05) & (rel[0] < obj_x)
        if keep.sum() < 5:
            return
        face = float(np.percentile(rel[0, keep], 5))
        point = T_ab[:3, 3] + T_ab[:3, 0] * face
        if self._edge_world is None or self._edge_dist(obs, point) < self._edge_dist(obs, self._edge_world):
            self._edge_world = point

    @staticmethod
    def _edge_dist(obs: StepObservation, point) -> float:
        T = obs.arm_base_world
        return float(np.dot(np.asarray(point) - T[:3, 3], T[:3, 0]))

    def _edge_distance(self, obs: StepObservation) -> float | None:
        """Distance [m] from the arm base to the table's face along the heading, if seen."""
        if self._edge_world is None:
            return None
        return self._edge_dist(obs, self._edge_world)

    def _support_z(self) -> float:
        """The object's base height: median of the last ``support_window`` table-top readings."""
        return float(np.median(self._support[-self.cfg.support_window:]))

    # -- planning --------------------------------------------------------------------------
    def _plan_grasp(self, obs: StepObservation, T_obj: np.ndarray, only: tuple | None = None):
        """Best reachable candidate as ``(score, T_world_grasp_point, T_world_pregrasp, width,
        index, yaw_flip, q_grasp)``, or None. ``only=(index, yaw_flip)`` re-evaluates one candidate."""

        T_ab_inv = np.linalg.inv(obs.arm_base_world)
        ee = obs.ee_pose_arm_base[:3, 3]
        goal_rpy = np.asarray(obs.ee_goal[3:], float)
        best = None
        # the model's symmetric equivalents of the estimated yaw (one for the oracle's pose)
        yaws = [0.0] if self.estimator is None else _equivalent_yaws(self.symmetry)
        if only is not None:
            yaws = [only[1]]
        for dyaw in yaws:
            Tz = np.eye(4)
            Tz[:3, :3] = rpy_to_matrix(0.0, 0.0, dyaw)
            T_ab_obj = T_ab_inv @ T_obj @ Tz
            for i in (range(len(self.grasps.widths)) if only is None else [only[0]]):
                if only is None and (i, dyaw) in self._excluded:
                    continue  # this candidate already failed in this episode
                width = float(self.grasps.widths[i])
                # per-category execution geometry (grasp_profiles: pinch position along the
                # jaws, fixed-jaw clearance, top-edge rule), measured in devigrasp.grasps.lab
                prof = self._profile(width)
                T_exec, feasible = prof.execution_pose(self.grasps.poses[i], width, self.size)
                T_gp = T_ab_obj @ T_exec
                approach = T_gp[:3, 0]
                if approach[0] < -self.cfg.max_back_tilt:
                    # pointing back toward the robot: the IK reaches it with the wrist flipped,
                    # a configuration the arm's continuous motion from the ready pose never gets
                    # to (seen: pre-grasp position reached, orientation stuck 166° off)
                    continue
                top = max(0.0, -approach[2])
                clear = min(1.0, (T_ab_obj @ self.grasps.poses[i])[2, 3] - T_ab_obj[2, 3])
                clear = min(1.0, max(0.0, clear / 0.03))
                near = math.exp(-np.linalg.norm(T_gp[:3, 3] - ee) / 0.3)
                turn = math.exp(-_rpy_travel(goal_rpy, T_gp[:3, :3]) / 1.0)
                score = (self.cfg.w_quality * float(self.grasps.scores[i]) + self.cfg.w_top * top
                         + self.cfg.w_clear * clear + self.cfg.w_near * near + self.cfg.w_turn * turn
                         + self.cfg.w_com * float(self._com_term[i]))
                score += prof.tilt_weight * prof.tilt_score(-approach[2]) - (0.0 if feasible else 1.0)
                if best is not None and score <= best[0]:
                    continue
                q = self._reach(T_gp, self._q_home)
                if q is None:
                    continue
                # the full back-off first; a shorter one where the full one is out of reach
                # (a top-down pre-grasp above a high table: the arm cannot point down there)
                for off in (self.cfg.pregrasp_offset, self.cfg.pregrasp_offset_min, self.cfg.pregrasp_offset_last):
                    pre = T_gp.copy()
                    pre[:3, 3] -= off * approach
                    if self._reach(pre, q) is not None:
                        break
                else:
                    continue
                T_w = obs.arm_base_world
                best = (score, T_w @ T_gp, T_w @ pre, width, i, dyaw, q)
        return best

    def _reach(self, T_goal, q0):
        for seed in (q0, self._q_home):
            q, hist = self.ik.solve(T_goal, seed, iters=60, tol=1e-3)
            e = self.ik.error(q, T_goal)
            if np.linalg.norm(e[:3]) < 0.01 and np.linalg.norm(e[3:]) < 0.1:
                return q
        return None

    def _lift_pose(self, obs: StepObservation) -> np.ndarray:
        """A reachable world pose ``lift_height`` above the grasp.

        Lifting a top-down grasp straight up runs joint 4 into its ±1.52 rad limit within
        ~0.15 m; tilting the approach axis (a rotation about the grasp frame's y axis) and
        drawing the hand in keeps the lift inside the Z1's workspace. The first reachable of
        a small set (least tilt first) wins; without one, the straight lift is kept.
        """
        T_ab_inv = np.linalg.inv(obs.arm_base_world)
        G = T_ab_inv @ self._plan[1]
        z = min(self.cfg.lift_top, G[2, 3] + self.cfg.lift_height)
        y_axis = G[:3, 1]
        for tilt in (0.0, 0.4, -0.4, 0.8, -0.8, 1.2, -1.2):
            R = _axis_angle(y_axis, tilt) @ G[:3, :3]
            for x in (G[0, 3], 0.40, 0.33, 0.26):
                T = np.eye(4)
                T[:3, :3] = R
                T[:3, 3] = [x, G[1, 3], z]
                q = self._reach(T, self._plan[6])
                if q is not None and _inside_limits(q, self.ik.arm, margin=0.08):
                    return obs.arm_base_world @ T
        # No tilt of the grasp orientation reaches: carry the object in a pose near the arm's
        # home (any orientation holds it; the joint-space path swings it there smoothly).
        yaw = math.atan2(G[1, 0], G[0, 0])
        for pitch in (0.9, 0.6, 0.3, 0.0):
            for x in (0.33, 0.26, 0.20):
                T = _pose((x, G[1, 3], z), (0.0, pitch, yaw if abs(yaw) < 1.0 else 0.0))
                q = self._reach(T, self._plan[6])
                if q is not None and _inside_limits(q, self.ik.arm, margin=0.08):
                    return obs.arm_base_world @ T
        T = G.copy()
        T[2, 3] = z
        return obs.arm_base_world @ T

    def _lift_waypoints(self, obs: StepObservation) -> list:
        """World poses from the grasp to the lift pose.

        ``initial_lift`` straight up (when the IK reaches it), then along the joint-space line
        to the lift pose's IK solution: a Cartesian line between a top-down grasp and a tilted
        lift pose crosses configurations beyond joint 4's limit, while the FK of a joint-space
        line stays inside the (convex) joint box. Waypoints are spaced within the command's
        per-step limits.
        """
        T_ab = obs.arm_base_world
        T_ab_inv = np.linalg.inv(T_ab)
        grasp = self._plan[1]
        q_g = self._plan[6]
        path, q_start = [], q_g
        up = grasp.copy()
        up[2, 3] += self.cfg.initial_lift
        q_up = self._reach(T_ab_inv @ up, q_g)
        if q_up is not None:
            n = int(math.ceil(self.cfg.initial_lift / 0.015))
            for k in range(1, n + 1):
                w = grasp.copy()
                w[2, 3] += self.cfg.initial_lift * k / n
                path.append(w)
            q_start = q_up
        q_l = self._reach(T_ab_inv @ self._lift, q_start)
        if q_l is None:
            return path + [self._lift]
        n = int(max(5, math.ceil(np.abs(q_l - q_start).max() / 0.07)))
        return path + [T_ab @ self.ik.arm.fk(q_start + (q_l - q_start) * k / n) for k in range(1, n + 1)]

    # -- acting ----------------------------------------------------------------------------
    def _toward(self, obs: StepObservation, T_world_target: np.ndarray, gripper: float, v=0.0, omega=0.0,
                max_step: float | None = None):
        """Action moving the accumulated goal toward a world pose (seen from the current base,
        so that base drift after planning is compensated); ``max_step`` [m] caps the goal's
        travel per step (the command's own limit otherwise)."""
        self._aim = T_world_target
        T_target = np.linalg.inv(obs.arm_base_world) @ T_world_target
        u = np.zeros(9)
        goal = obs.ee_goal
        dp = T_target[:3, 3] - goal[:3]
        if max_step is not None and np.linalg.norm(dp) > max_step:
            dp *= max_step / np.linalg.norm(dp)
        u[:3] = np.clip(dp, -ACTION_SCALE[:3], ACTION_SCALE[:3])
        u[3:6] = np.clip(_rpy_delta(goal[3:], T_target[:3, :3]), -ACTION_SCALE[3:6], ACTION_SCALE[3:6])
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
        return goal_dp < 1e-3 and dp < self.cfg.position_tolerance * k and ang < self.cfg.rotation_tolerance * k

    def _start_lift(self, obs: StepObservation) -> None:
        """LIFT from the plan's grasp: clear the table straight up first (no twist while the
        object still rests on it), then swing along the joint-space path to the lift pose."""
        self.phase = Phase.LIFT
        self._lift = self._lift_pose(obs)
        self._lift_path = self._lift_waypoints(obs)
        self._lift_index = 0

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
        self._excluded.add((self._plan[4], self._plan[5]))
        # back off from where the hand is now (the failed pre-grasp itself may be out of reach):
        # 8 cm against the approach and 5 cm up
        T = obs.arm_base_world @ obs.ee_pose_arm_base
        T[:3, 3] -= 0.08 * T[:3, 0]
        T[2, 3] += 0.05
        self._retreat_target = T
        self.phase, self._counter = Phase.RETREAT, 0
        self.log.append(f"{obs.step}: {why}: retreat and re-plan")

    def _set_plan(self, plan) -> None:
        """Adopt ``plan`` and remember the object pose it was made for (``replan_distance``,
        ``replan_yaw``)."""
        self._plan, self._plan_origin = plan, self.object_world[:3, 3].copy()
        self._plan_yaw = _yaw_of(self.object_world)

    def _dropped(self, obs: StepObservation) -> np.ndarray:
        """The object slipped out of the jaws in LIFT/HOLD: give the candidate up, open and
        go back to the ready pose (looking at the table where the object stood), then ALIGN
        re-plans from the estimate the views refresh meanwhile (the oracle: the true pose)."""
        self._excluded.add((self._plan[4], self._plan[5]))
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
        pitch. A fixed down-and-ahead pose lost the target near high tables: the forward
        camera's view ends ~11° above the horizon and the wrist camera looked at the table
        20 cm short of the object, so the estimate went stale and the policy waited forever.
        The ``oracle`` needs no view and keeps the fixed pose: looking cost it 4 of 33
        episodes (64 % → 52 %), the extra turn to a top-down candidate after a flat look."""
        cfg = self.cfg
        pitch, yaw = cfg.ready_rpy[1], cfg.ready_rpy[2]
        if self.object_world is not None and self.estimator is not None:
            c = np.linalg.inv(obs.arm_base_world) @ self.object_world
            d = c[:3, 3] + np.array([0.0, 0.0, 0.5 * self.size[2]]) - np.asarray(cfg.ready_position)
            horizontal = math.hypot(d[0], d[1])
            if horizontal > 0.05:
                pitch = float(np.clip(math.atan2(-d[2], horizontal), cfg.min_ready_pitch, cfg.ready_rpy[1]))
                yaw = float(np.clip(math.atan2(d[1], d[0]), -0.6, 0.6))
        return obs.arm_base_world @ _pose(cfg.ready_position, (0.0, pitch, yaw))

    def _profile(self, width: float):
        """The category's execution profile (``devigrasp.grasps.profiles``), widened for an
        estimated target: the profiles were tuned on true poses (±3 mm), and a fixed jaw set
        3 mm off the object's face lands on its top under the centimetre errors of an estimate.
        The fixed jaw stands up to ``estimate_clearance`` off and the jaws open up to
        ``estimate_margin`` wider, in proportion to the estimate's uncertainty."""
        from ..grasps.profiles import profile_for

        prof = profile_for(self._category, width)
        if self.estimator is None:
            return prof
        # widened as far as the estimate is uncertain: fully at a centimetre
        k = min(1.0, self.estimate_uncertainty() / self.cfg.estimate_uncertainty_full)
        c = self.cfg.estimate_clearance.get(self._category, self.cfg.estimate_clearance["user"])
        clearance = prof.fixed_jaw_clearance + k * max(0.0, c - prof.fixed_jaw_clearance)
        return prof.with_(fixed_jaw_clearance=clearance, open_margin=prof.open_margin + k * self.cfg.estimate_margin)

    def estimate_uncertainty(self) -> float:
        """[m] horizontal uncertainty of the fused object position: the scatter (RMS) of the
        last 20 measurements about the estimate over the square root of how many were fused
        (capped at 20, what a static average keeps); 1 m before any measurement."""
        if not self._scatter:
            return 1.0
        rms = math.sqrt(float(np.mean(np.square(self._scatter))))
        return rms / math.sqrt(min(self._n_measured, 20))

    def _open_command(self) -> float:
        """g ≥ 0 opens: aperture = 0.03 + 0.067·g m at the tips (see ``task``)."""
        if self._plan is None:
            return 0.5
        # the profile's margin over the width (grasp_profiles; 38 mm as measured)
        width = self._plan[3]
        return self._profile(width).open_command(width)

    def _close_command(self) -> float:
        """g < 0 closes with the profile's force bound (``close_torque``: 2 N·m, a mug's rim
        3 N·m; ``controllers.command.close_command`` maps it to g). Only called with a plan."""
        return close_command(self._profile(self._plan[3]).close_torque)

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
        if k and self.phase == Phase.LIFT and self._lift_path:
            return self._plan[1], self._lift_path[min(self._lift_index + k, len(self._lift_path) - 1)]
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
        if (index, 0.0) in self._excluded or self.object_world is None:
            return False
        plan = self._plan_grasp(obs, self.object_world, only=(int(index), 0.0))
        if plan is None:
            return False
        self._set_plan(plan)
        self.log.append(f"{obs.step}: adopted candidate {index} (score {plan[0]:.2f})")
        return True

    def act(self, obs: StepObservation) -> np.ndarray:
        cfg = self.cfg
        self._aim = None
        T_obj = self._estimate_object(obs)
        holding_phase = self.phase in (Phase.CLOSE, Phase.LIFT, Phase.HOLD)
        # RETREAT backs away to a fixed pose and needs no target: it carries on when the target
        # is lost (it stopped and waited there before, 3–8 steps a time); ALIGN, next, waits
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
            # Never seen at all (a high table's object above the forward camera's view): the
            # wrist camera looks straight ahead, and after a few steps the base backs off
            # slowly, which lowers the target into the forward view.
            self._lost_steps += 1
            if self.object_world is None:
                v = -0.12 if self._lost_steps > 5 else 0.0
                return self._toward(obs, obs.arm_base_world @ _pose(self.cfg.ready_position, (0.0, 0.0, 0.0)), 0.5, v)
            return self._toward(obs, self._ready_pose(obs), 0.5)
        self._lost_steps = 0
        if self.phase == Phase.WAIT:
            self.phase = self._resume
            self.log.append(f"{obs.step}: target re-acquired, resume {self.phase.value}")
        if T_obj is not None and not holding_phase:
            self.object_world = T_obj
            if self.estimator is not None:
                self.pose_estimate = T_obj

        if not holding_phase and self._in_hand(obs):
            # the jaws hold the object although this policy never closed them (a DAgger learner
            # drove the step before): lift from where the hand is, rather than open and start
            # over. The classical policy alone keeps its jaws open until its CLOSE phase.
            T_hand = obs.arm_base_world @ obs.ee_pose_arm_base
            q = self._reach(obs.ee_pose_arm_base, self._q_home)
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
            edge = self._edge_distance(obs)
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
            v = float(np.clip(cfg.k_v * err, -ACTION_SCALE[7], ACTION_SCALE[7]))
            if abs(bearing) > 0.4:
                v = min(v, 0.05)
            omega = float(np.clip(cfg.k_omega * bearing, -ACTION_SCALE[8], ACTION_SCALE[8]))
            if (abs(err) < tol or err < 0) and abs(bearing) < cfg.heading_tolerance:
                self.phase, self._counter = Phase.ALIGN, 0
                where = f", table face {edge:.2f} m" if edge is not None else ""
                self.log.append(f"{obs.step}: at standoff ({dist:.2f} m{where}): align")
                v = omega = 0.0
            # meanwhile bring the gripper to a ready pose, pointing down and ahead (saves the
            # ~25 steps the 0.06 rad/step rotation limit costs after stopping)
            a = self._toward(obs, self._ready_pose(obs), 0.5, v, omega)
            return a

        if self.phase == Phase.ALIGN:
            self._counter += 1
            settled = abs(obs.base_velocity[0]) < 0.03 and abs(obs.base_velocity[1]) < 0.05
            self._align_hist.append(self.object_world[:3, 3].copy())
            recent = np.array(self._align_hist[-cfg.converge_window:])
            converged = len(recent) >= cfg.converge_window and float(recent.std(axis=0).max()) < cfg.converge_std
            # after three fruitless re-approaches, re-plan only every ~12 steps (each plan runs
            # the IK on every candidate; nothing changes while the object stays out of reach)
            wait = 3 if self._unreachable < 3 else 12
            if self._counter < wait or ((not settled or not converged) and self._counter < cfg.max_align_steps):
                return normalize_action(np.array([0, 0, 0, 0, 0, 0, 0.5, 0, 0]))
            plan = self._plan_grasp(obs, self.object_world)
            if plan is None and self._excluded and self._unreachable >= 1:
                # stepping closer did not help (the table holds the base back) and only the
                # candidates that failed reach: a failure came from the estimate, not the
                # candidate, so try them again on the refreshed estimate
                self._excluded.clear()
                plan = self._plan_grasp(obs, self.object_world)
                if plan is not None:
                    self.log.append(f"{obs.step}: only failed candidates reach: try them again")
            if plan is None:
                # nothing reachable from here: step closer (or back) and try again
                p = (T_ab_inv @ self.object_world)[:3, 3]
                self._unreachable += 1
                self.log.append(f"{obs.step}: no reachable candidate at {p[0]:.2f} m: re-approach")
                self.cfg = _with(self.cfg, standoff=max(0.3, self.cfg.standoff - 0.05))
                self.phase = Phase.APPROACH
                return normalize_action(np.array([0, 0, 0, 0, 0, 0, 0.5, 0, 0]))
            back_off = float(np.linalg.norm(plan[2][:3, 3] - plan[1][:3, 3]))
            edge = self._edge_distance(obs)
            room = None if edge is None else edge - cfg.edge_clearance
            if (back_off < cfg.pregrasp_offset_min - 1e-3 and not self._stepped_in and room is not None
                    and room > cfg.step_in and self.cfg.standoff - cfg.step_in >= 0.3):
                # only a short back-off reaches from here, which brushes the open jaws over the
                # object's top on the way to the pre-grasp: step in once, as the table allows
                self._stepped_in = True
                self.cfg = _with(self.cfg, standoff=self.cfg.standoff - cfg.step_in)
                self.phase = Phase.APPROACH
                self.log.append(f"{obs.step}: back-off {back_off * 1e3:.0f} mm only, table face {edge:.2f} m:"
                                " step in")
                return normalize_action(np.array([0, 0, 0, 0, 0, 0, 0.5, 0, 0]))
            self._set_plan(plan)
            self._align_hist = []
            self._phase_steps = 0
            self.phase = Phase.PREGRASP
            self.log.append(f"{obs.step}: candidate {plan[4]} (score {plan[0]:.2f}, width {plan[3]*1000:.0f} mm,"
                            f" back-off {back_off * 1e3:.0f} mm)")

        if self.phase in (Phase.PREGRASP, Phase.GRASP) and self._plan_origin is not None:
            moved = np.linalg.norm(self.object_world[:3, 3] - self._plan_origin)
            turned = 0.0
            if self.estimator is None:
                # the oracle's yaw only: the estimators' mask yaw swings 10–25° between steps at
                # ``difficult`` (round bottles and bowls have none), and re-planning on it made
                # the hand chase a turning grasp (thm, held-out seeds 3–5: 63 → 47 %)
                turned = abs(_wrap_half_turn(_yaw_of(self.object_world) - self._plan_yaw))
            k = 1.0 if self.phase == Phase.PREGRASP else 2.0
            if moved > k * cfg.replan_distance or turned > k * cfg.replan_yaw:
                # the same candidate on the moved estimate first (hysteresis: no hopping between
                # near-equal candidates on every noisy step), a full re-plan only if it is lost
                plan = self._plan_grasp(obs, self.object_world, only=self._plan[4:6])
                if plan is None:
                    plan = self._plan_grasp(obs, self.object_world)
                if plan is not None:
                    self._set_plan(plan)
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
                # the final advance starts from this belief (the benchmark's pose error)
                self.committed_pose = self.object_world.copy()
                self.commits += 1
            return self._toward(obs, pre, g_open)

        if self.phase == Phase.GRASP:
            target = self._plan[1]
            T_target = T_ab_inv @ target
            goal_gap = np.linalg.norm(obs.ee_goal[:3] - T_target[:3, 3])
            self._gap_hist = (self._gap_hist + [np.linalg.norm(obs.ee_pose_arm_base[:3, 3] - T_target[:3, 3])])[-4:]
            # still short of the loose reach (``_reached``'s 2 × tolerance) and no nearer in 3 steps
            no_progress = (len(self._gap_hist) == 4 and self._gap_hist[-1] > 2 * cfg.position_tolerance
                           and self._gap_hist[0] - self._gap_hist[-1] < 0.002)
            if self._reached(obs, target, tight=True) or (self._reached(obs, target) and self._stalled(obs)):
                self.phase, self._counter = Phase.CLOSE, 0
            elif (self._goal_dwell(obs, target) >= cfg.blocked_steps
                  or (no_progress and goal_gap < cfg.blocked_goal_gap)):
                # blocked short of the grasp (a jaw landed on the object: the estimate is off)
                if self._retries < cfg.max_retries:
                    self._retries += 1
                    self._fail_candidate(obs, "blocked short of the grasp")
                else:
                    self.phase, self._counter = Phase.CLOSE, 0
            return self._toward(obs, target, g_open, max_step=cfg.grasp_speed)

        if self.phase == Phase.CLOSE:
            self._counter += 1
            fully_closed = abs(obs.gripper_q) < JAWS_SHUT
            if obs.gripper_holding or (self._counter >= cfg.close_steps and not fully_closed
                                       and self._counter >= 2 * cfg.close_steps):
                aperture, width = tip_aperture(obs.gripper_q), self._plan[3]
                if aperture < cfg.min_pinch_fraction * width and self._retries < cfg.max_retries:
                    self._retries += 1
                    self._fail_candidate(obs, f"pinched {aperture * 1e3:.0f} mm of a {width * 1e3:.0f} mm grasp")
                    return self._toward(obs, self._plan[1], self._close_command())
                self._start_lift(obs)
                self.log.append(f"{obs.step}: holding (aperture {abs(obs.gripper_q):.2f} rad): lift")
            elif self._counter >= cfg.close_steps and fully_closed:
                if self._retries < cfg.max_retries:
                    self._retries += 1
                    self._fail_candidate(obs, "closed on nothing")
            return self._toward(obs, self._plan[1], self._close_command())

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
        if self.phase == Phase.LIFT:
            goal = obs.arm_base_world @ _pose(obs.ee_goal[:3], obs.ee_goal[3:])
            if cfg.follow_goal:
                # DAgger labelling: continue from the remaining waypoint nearest the goal (a
                # learner that lifted faster than the path left the expert's waypoint below its
                # goal, and the labels said "down" to a hand holding the object 10 cm up)
                rest = [np.linalg.norm(goal[:3, 3] - w[:3, 3]) for w in self._lift_path[self._lift_index:]]
                self._lift_index += int(np.argmin(rest))
            target = self._lift_path[self._lift_index]
            if np.linalg.norm(goal[:3, 3] - target[:3, 3]) < 0.005 and self._lift_index < len(self._lift_path) - 1:
                self._lift_index += 1
                target = self._lift_path[self._lift_index]
            if self._lift_index == len(self._lift_path) - 1 and self._reached(obs, target):
                self.phase = Phase.HOLD
            return self._toward(obs, target, self._close_command())
        return self._toward(obs, self._lift_path[-1], self._close_command())


def _equivalent_yaws(symmetry: str) -> list:
    """Yaw offsets [rad] that map a model of this symmetry onto itself (a free model: two, for
    a choice of candidates)."""
    return {"none": [0.0], "180": [0.0, math.pi], "90": [0.0, math.pi / 2, math.pi, -math.pi / 2],
            "free": [0.0, math.pi]}[symmetry]


def _box_model(size) -> ObjectModel:
    """A box of the object's bounding size: the model of an object known only by its size."""
    x, y, z = (0.5 * float(size[0]), 0.5 * float(size[1]), float(size[2]))
    V = np.array([[sx * x, sy * y, h] for h in (0.0, z) for sx in (-1, 1) for sy in (-1, 1)])
    return ObjectModel.from_pieces([V], name="bounding box")


def _pixels_to_world(frame, u: np.ndarray, v: np.ndarray, z: np.ndarray | None = None) -> np.ndarray:
    """(3, N) world points of pixels (u, v) at depths ``z`` [m] (OpenCV pinhole with the
    frame's ``K`` and ``T_world_camera``); ``z=None``: the rays' world directions (unit depth)."""
    K, T = frame.K, frame.T_world_camera
    zz = np.ones(np.shape(u)) if z is None else z
    cam = np.stack([(u - K[0, 2]) / K[0, 0] * zz, (v - K[1, 2]) / K[1, 1] * zz, zz])
    return T[:3, :3] @ cam if z is None else T[:3, :3] @ cam + T[:3, 3:4]


def _yaw_of(T: np.ndarray) -> float:
    """Heading [rad] of a 4×4 pose's x axis about the world vertical."""
    return math.atan2(T[1, 0], T[0, 0])


def _wrap_half_turn(angle: float) -> float:
    """``angle`` wrapped to [−π/2, π/2): the candidates are scored at both yaws 180° apart."""
    return (angle + math.pi / 2) % math.pi - math.pi / 2


def _inside_limits(q: np.ndarray, arm, margin: float) -> bool:
    """All joints at least ``margin`` [rad] inside their limits (a pose with room to carry)."""
    return bool(np.all(q > arm.lower + margin) and np.all(q < arm.upper - margin))


def _rpy_delta(goal_rpy: np.ndarray, R_target: np.ndarray) -> np.ndarray:
    """Wrapped roll/pitch/yaw change [rad] from ``goal_rpy`` to ``R_target`` (of its two RPY
    triples, the one nearer the goal)."""
    rpy = _closest_rpy(matrix_to_rpy(R_target), goal_rpy)
    return (rpy - goal_rpy + math.pi) % (2 * math.pi) - math.pi


def _rpy_travel(goal_rpy: np.ndarray, R_target: np.ndarray) -> float:
    """Largest per-angle change [rad] the command makes going from ``goal_rpy`` to
    ``R_target`` (it clips each of roll, pitch and yaw to 0.06 rad per step)."""
    return float(np.abs(_rpy_delta(goal_rpy, R_target)).max())


def _axis_angle(axis, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` [rad] about a unit ``axis`` (Rodrigues)."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _pose(position, rpy) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rpy_to_matrix(*rpy)
    T[:3, 3] = position
    return T


def _closest_rpy(rpy: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Of the two RPY triples of one rotation, the one nearest ``ref`` (avoids wrap-around)."""
    r, p, y = rpy
    alt = np.array([r + math.pi, math.pi - p, y + math.pi])
    cands = [np.asarray(rpy, float), (alt + math.pi) % (2 * math.pi) - math.pi]

    def dist(a):
        return np.abs((a - ref + math.pi) % (2 * math.pi) - math.pi).sum()

    return min(cands, key=dist)


def _with(cfg: ClassicalConfig, **kw) -> ClassicalConfig:
    from dataclasses import replace

    return replace(cfg, **kw)
