"""The lift: from the grasp to a carry pose the Z1 reaches, along a path inside its joint limits."""

from __future__ import annotations

import math

import numpy as np

from ...task.grasp_task import StepObservation
from .config import ClassicalConfig
from .geometry import axis_angle, inside_limits, pose
from .planning import GraspPlanner


class LiftPath:
    """``start(obs, plan)`` computes the lift pose and its waypoints; ``advance(obs)`` gives the
    waypoint the goal moves toward. ``pose`` (world 4×4), ``path`` (world 4×4 waypoints) and
    ``index`` (of the waypoint being moved toward) describe the lift under way."""

    def __init__(self, cfg: ClassicalConfig, planner: GraspPlanner):
        self.cfg = cfg
        self.planner = planner
        self.pose = None
        self.path: list = []
        self.index = 0
        self._ride = None

    def start(self, obs: StepObservation, plan) -> None:
        """Lift from ``plan``'s grasp: clear the table straight up first (no twist while the
        object still rests on it), then swing along the joint-space path to the lift pose."""
        self.pose = self._lift_pose(obs, plan)
        self.path = self._waypoints(obs, plan)
        self.index = 0
        self._ride = None

    def ride(self, obs: StepObservation) -> None:
        """From now on the rest of the path rides with the arm base, as it stands now: the base
        turns while the hand lifts, carrying the object with it."""
        if self._ride is None:
            self._ride = np.linalg.inv(obs.arm_base_world)

    @property
    def riding(self) -> bool:
        return self._ride is not None

    def waypoint(self, obs: StepObservation, i: int) -> np.ndarray:
        """World pose of waypoint ``i`` now (where the arm base carried it, once it rides)."""
        if self._ride is None:
            return self.path[i]
        return obs.arm_base_world @ self._ride @ self.path[i]

    def advance(self, obs: StepObservation) -> tuple[np.ndarray, bool]:
        """The waypoint to move the goal toward and whether it is the last; moves on to the
        next one once the goal is within 5 mm of it (``follow_goal``: first to the remaining
        waypoint nearest the goal)."""
        goal = obs.arm_base_world @ pose(obs.ee_goal[:3], obs.ee_goal[3:])
        if self.cfg.follow_goal:
            # DAgger labelling: continue from the remaining waypoint nearest the goal (a
            # learner that lifted faster than the path leaves the expert's waypoint below its
            # goal, and the labels would say "down" to a hand holding the object up)
            rest = [np.linalg.norm(goal[:3, 3] - self.waypoint(obs, i)[:3, 3]) for i in range(self.index, len(self.path))]
            self.index += int(np.argmin(rest))
        target = self.waypoint(obs, self.index)
        if np.linalg.norm(goal[:3, 3] - target[:3, 3]) < 0.005 and self.index < len(self.path) - 1:
            self.index += 1
            target = self.waypoint(obs, self.index)
        return target, self.index == len(self.path) - 1

    def _lift_pose(self, obs: StepObservation, plan) -> np.ndarray:
        """A reachable world pose ``lift_height`` above the grasp.

        Lifting a top-down grasp straight up runs joint 4 into its ±1.52 rad limit within
        ~0.15 m; tilting the approach axis (a rotation about the grasp frame's y axis) and
        drawing the hand in keeps the lift inside the Z1's workspace. The first reachable of
        a small set (least tilt first) wins; without one, the straight lift is kept.
        """
        reach, arm = self.planner.reach, self.planner.ik.arm
        T_ab_inv = np.linalg.inv(obs.arm_base_world)
        G = T_ab_inv @ plan[1]
        z = min(self.cfg.lift_top, G[2, 3] + self.cfg.lift_height)
        y_axis = G[:3, 1]
        for tilt in (0.0, 0.4, -0.4, 0.8, -0.8, 1.2, -1.2):
            R = axis_angle(y_axis, tilt) @ G[:3, :3]
            for x in (G[0, 3], 0.40, 0.33, 0.26):
                T = np.eye(4)
                T[:3, :3] = R
                T[:3, 3] = [x, G[1, 3], z]
                q = reach(T, plan[6])
                if q is not None and inside_limits(q, arm, margin=0.08):
                    return obs.arm_base_world @ T
        # No tilt of the grasp orientation reaches: carry the object in a pose near the arm's
        # home (any orientation holds it; the joint-space path swings it there smoothly).
        yaw = math.atan2(G[1, 0], G[0, 0])
        for pitch in (0.9, 0.6, 0.3, 0.0):
            for x in (0.33, 0.26, 0.20):
                T = pose((x, G[1, 3], z), (0.0, pitch, yaw if abs(yaw) < 1.0 else 0.0))
                q = reach(T, plan[6])
                if q is not None and inside_limits(q, arm, margin=0.08):
                    return obs.arm_base_world @ T
        T = G.copy()
        T[2, 3] = z
        return obs.arm_base_world @ T

    def _waypoints(self, obs: StepObservation, plan) -> list:
        """World poses from the grasp to the lift pose.

        ``initial_lift`` straight up (when the IK reaches it), then along the joint-space line
        to the lift pose's IK solution: a Cartesian line between a top-down grasp and a tilted
        lift pose crosses configurations beyond joint 4's limit, while the FK of a joint-space
        line stays inside the (convex) joint box. Waypoints are spaced within the command's
        per-step limits.
        """
        reach = self.planner.reach
        T_ab = obs.arm_base_world
        T_ab_inv = np.linalg.inv(T_ab)
        grasp = plan[1]
        q_g = plan[6]
        path, q_start = [], q_g
        up = grasp.copy()
        up[2, 3] += self.cfg.initial_lift
        q_up = reach(T_ab_inv @ up, q_g)
        if q_up is not None:
            n = int(math.ceil(self.cfg.initial_lift / 0.015))
            for k in range(1, n + 1):
                w = grasp.copy()
                w[2, 3] += self.cfg.initial_lift * k / n
                path.append(w)
            q_start = q_up
        q_l = reach(T_ab_inv @ self.pose, q_start)
        if q_l is None:
            return path + [self.pose]
        n = int(max(5, math.ceil(np.abs(q_l - q_start).max() / 0.07)))
        return path + [T_ab @ self.planner.ik.arm.fk(q_start + (q_l - q_start) * k / n) for k in range(1, n + 1)]
