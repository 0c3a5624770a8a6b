"""Which candidate to grasp, and whether the arm reaches it.

**Candidate score** (the classical counterpart of the paper's state-conditioned grasp
attention), for each candidate transformed into the arm-base frame by the current base pose::

    score = reach · (w_quality·quality + w_top·top + w_clear·clearance + w_near·nearness
                     + w_turn·turn + w_com·com + profile)

- ``reach`` ∈ {0, 1}: an approach axis tilted at most ``max_back_tilt`` back toward the robot,
  and DLS IK (``controllers.DLSArmIK``, λ = 0.05) reaches both the grasp and
  the pre-grasp pose within 1 cm / 0.1 rad inside the joint limits, from the current arm
  configuration (ROBOT-NOTES: top-down and tilted approaches reach, side approaches mostly
  do not; the base pose is the lever);
- ``quality``: the sampler's geometric score (antipodality, centring on the pads);
- ``top`` = −approach·z: 1 for a vertical top-down approach, 0 for a horizontal one;
- ``clearance``: height of the pinch point above the table top, saturating at 3 cm
  (robust to estimate error in z);
- ``nearness`` = exp(−‖p_grasp − p_ee‖ / 0.3): shorter arm motions;
- ``turn`` = exp(−θ / 1 rad), θ the largest roll/pitch/yaw change from the commanded
  orientation to the candidate's: the goal turns at most 0.06 rad per step and angle;
- ``com`` = exp(−d / 5 cm), d the horizontal distance from the pinch point to the object's
  centre of mass: the object's weight turns a grasp far from it out of the jaws;
- plus the object's execution profile (``devigrasp.grasps.profiles``): ``tilt_weight ·
  tilt_score(−approach·z)`` and −1 for a candidate that breaks the profile's geometry (a box
  pinched too shallow for the closing jaw's tip, a cap pinched too near its top), so such
  candidates are tried last. The pinch point, fixed-jaw clearance and opening come from the
  profile too.

A candidate that failed in the episode is in ``excluded`` (by index and yaw offset) and is
left out of the plans that follow.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from controllers.model import rpy_to_matrix

from ...task.grasp_task import StepObservation
from .config import ClassicalConfig
from .geometry import equivalent_yaws, rpy_travel

Q_HOME = np.array([0.0, 0.6, -0.9, 0.3, 0.0, 0.0])
"""[rad] the arm configuration every IK solve falls back to as a seed."""


class GraspPlanner:
    """``plan(obs, T_obj)`` → the best reachable candidate; ``reach(T, q0)`` → joints or None.

    A plan is ``(score, T_world_grasp_point, T_world_pregrasp, width, index, yaw_flip, q_grasp)``.
    uncertainty: the target estimate's uncertainty [m] (``TargetTracker.uncertainty``), which
    widens the execution profile; None for an exact pose (the oracle).
    """

    def __init__(self, cfg: ClassicalConfig, ik, uncertainty: Callable[[], float] | None = None):
        self.cfg = cfg
        self.ik = ik
        self.uncertainty = uncertainty
        self.moving = False
        """the target rides a moving table: the jaws take the widest clearance (the hand trails
        a moving grasp by up to a step, as far as a centimetre's estimate error)"""
        self.q_home = Q_HOME.copy()

    def reset(self, grasps, size, com, category, symmetry: str) -> None:
        """``grasps``: a ``devigrasp.grasps.GraspSet`` in the object frame; ``com``:
        the centre of mass in that frame (None: the footprint's centre)."""
        self.grasps = grasps
        self.size = size
        com = np.zeros(3) if com is None else np.asarray(com, float).reshape(3)
        # horizontal pinch-to-centre-of-mass distance of every candidate (the lever the
        # object's weight turns the grasp with)
        self.com_term = np.exp(-np.linalg.norm(grasps.poses[:, :2, 3] - com[:2], axis=1) / self.cfg.com_scale)
        self.category = category
        self.symmetry = symmetry
        self.excluded: set = set()
        self.moving = False

    def plan(self, obs: StepObservation, T_obj: np.ndarray, only: tuple | None = None):
        """Best reachable candidate (see the module) for the world object pose ``T_obj``, or
        None. ``only=(index, yaw_flip)`` re-evaluates one candidate."""

        T_ab_inv = np.linalg.inv(obs.arm_base_world)
        ee = obs.ee_pose_arm_base[:3, 3]
        goal_rpy = np.asarray(obs.ee_goal[3:], float)
        # the model's symmetric equivalents of the estimated yaw (one for the oracle's pose)
        yaws = [0.0] if self.uncertainty is None else equivalent_yaws(self.symmetry)
        if only is not None:
            yaws = [only[1]]
        cands = []
        for dyaw in yaws:
            Tz = np.eye(4)
            Tz[:3, :3] = rpy_to_matrix(0.0, 0.0, dyaw)
            T_ab_obj = T_ab_inv @ T_obj @ Tz
            for i in (range(len(self.grasps.widths)) if only is None else [only[0]]):
                if only is None and (i, dyaw) in self.excluded:
                    continue  # this candidate already failed in this episode
                width = float(self.grasps.widths[i])
                # per-category execution geometry (pinch position along the jaws, fixed-jaw
                # clearance, top-edge rule), measured in devigrasp.grasps.lab
                prof = self.profile(width)
                T_exec, feasible = prof.execution_pose(self.grasps.poses[i], width, self.size)
                T_gp = T_ab_obj @ T_exec
                approach = T_gp[:3, 0]
                if approach[0] < -self.cfg.max_back_tilt:
                    # pointing back toward the robot: the IK reaches it with the wrist flipped,
                    # a configuration the arm's continuous motion from the ready pose never gets to
                    continue
                top = max(0.0, -approach[2])
                clear = min(1.0, (T_ab_obj @ self.grasps.poses[i])[2, 3] - T_ab_obj[2, 3])
                clear = min(1.0, max(0.0, clear / 0.03))
                near = math.exp(-np.linalg.norm(T_gp[:3, 3] - ee) / 0.3)
                turn = math.exp(-rpy_travel(goal_rpy, T_gp[:3, :3]) / 1.0)
                score = (self.cfg.w_quality * float(self.grasps.scores[i]) + self.cfg.w_top * top
                         + self.cfg.w_clear * clear + self.cfg.w_near * near + self.cfg.w_turn * turn
                         + self.cfg.w_com * float(self.com_term[i]))
                score += prof.tilt_weight * prof.tilt_score(-approach[2]) - (0.0 if feasible else 1.0)
                cands.append((score, T_gp, approach, width, i, dyaw))
        # the IK only from the best score down: the first candidate that reaches is the best
        # one that does (the earliest of equal scores: the sort is stable)
        for score, T_gp, approach, width, i, dyaw in sorted(cands, key=lambda c: -c[0]):
            q = self.reach(T_gp, self.q_home)
            if q is None:
                continue
            # the full back-off first; a shorter one where the full one is out of reach
            # (a top-down pre-grasp above a high table: the arm cannot point down there)
            for off in (self.cfg.pregrasp_offset, self.cfg.pregrasp_offset_min, self.cfg.pregrasp_offset_last):
                pre = T_gp.copy()
                pre[:3, 3] -= off * approach
                if self.reach(pre, q) is not None:
                    break
            else:
                continue
            T_w = obs.arm_base_world
            return (score, T_w @ T_gp, T_w @ pre, width, i, dyaw, q)
        return None

    def plan_first(self, obs: StepObservation, T_obj: np.ndarray, key: tuple | None, full: bool = True):
        """The candidate ``key`` = (index, yaw_flip) if it reaches (hysteresis: no hopping
        between near-equal candidates), else with ``full`` the best one; None if none reaches."""
        plan = None if key is None else self.plan(obs, T_obj, only=tuple(key))
        if plan is None and full:
            plan = self.plan(obs, T_obj)
        return plan

    def reach(self, T_goal, q0):
        """Joint angles that put the grasp point on ``T_goal`` (arm-base frame) within 1 cm /
        0.1 rad, solved from ``q0`` and then from home; None if neither reaches."""
        q0 = np.asarray(q0, float)
        # from home once: the solve is deterministic, a second try from the same seed fails alike
        for seed in ((q0,) if np.array_equal(q0, self.q_home) else (q0, self.q_home)):
            q, hist = self.ik.solve(T_goal, seed, iters=60, tol=1e-3)
            e = self.ik.error(q, T_goal)
            if np.linalg.norm(e[:3]) < 0.01 and np.linalg.norm(e[3:]) < 0.1:
                return q
        return None

    def profile(self, width: float):
        """The category's execution profile (``devigrasp.grasps.profiles``), widened for an
        estimated target: the profiles hold for true poses (±3 mm), and a fixed jaw set 3 mm off
        the object's face lands on its top under the centimetre errors of an estimate. The
        fixed jaw stands up to ``estimate_clearance`` off and the jaws open up to
        ``estimate_margin`` wider, in proportion to the estimate's uncertainty."""
        from ...grasps.profiles import profile_for

        prof = profile_for(self.category, width)
        if self.uncertainty is None and not self.moving:
            return prof
        # widened as far as the estimate is uncertain: fully at a centimetre
        k = 1.0 if self.moving else min(1.0, self.uncertainty() / self.cfg.estimate_uncertainty_full)
        c = self.cfg.estimate_clearance.get(self.category, self.cfg.estimate_clearance["user"])
        clearance = prof.fixed_jaw_clearance + k * max(0.0, c - prof.fixed_jaw_clearance)
        return prof.with_(fixed_jaw_clearance=clearance, open_margin=prof.open_margin + k * self.cfg.estimate_margin)
