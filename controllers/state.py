"""The robot state the controllers read: filled by a simulator bridge (or a real robot driver).

Conventions (all SI):

- base pose: position of the root link (``base``, coincident with ``trunk``) in the world [m],
  orientation quaternion ``(x, y, z, w)`` mapping base-frame vectors to the world;
- base twist in the **world frame**: linear velocity of the base origin [m/s] and angular
  velocity [rad/s] (what PyBullet reports). ``controllers.model`` converts to Pinocchio's
  local free-flyer velocity;
- joints in the controller's joint order, ``RobotModel.joint_names`` (Pinocchio's order:
  legs FL, FR, RL, RR, then ``joint1..6``, then ``jointGripper``) [rad], [rad/s];
- contact flags per foot in ``RobotModel.foot_frames`` order (FL, FR, RL, RR).

The arrays are preallocated once and written in place by the bridge every tick: no per-tick
allocation.
"""

from __future__ import annotations

import numpy as np

from .errors import NonFiniteState


class RobotState:
    """Mutable, preallocated snapshot of the robot at time ``t``."""

    __slots__ = ("base_ang_vel", "base_lin_vel", "base_pos", "base_quat", "contacts", "dq", "q", "t")

    def __init__(self, n_joints: int, n_feet: int = 4):
        self.t = 0.0
        """[s]"""
        self.base_pos = np.zeros(3)
        """[m], world"""
        self.base_quat = np.array([0.0, 0.0, 0.0, 1.0])
        """(x, y, z, w), base → world"""
        self.base_lin_vel = np.zeros(3)
        """[m/s], world frame"""
        self.base_ang_vel = np.zeros(3)
        """[rad/s], world frame"""
        self.q = np.zeros(n_joints)
        """[rad], controller joint order"""
        self.dq = np.zeros(n_joints)
        """[rad/s], controller joint order"""
        self.contacts = np.zeros(n_feet, dtype=bool)
        """foot touches something, per foot (FL, FR, RL, RR)"""

    def check_finite(self) -> None:
        """Raise ``NonFiniteState`` naming every field that holds NaN or inf."""
        total = (self.base_pos.sum() + self.base_quat.sum() + self.base_lin_vel.sum() + self.base_ang_vel.sum()
                 + self.q.sum() + self.dq.sum() + self.t)
        if np.isfinite(total):  # the fast path: one check of a sum (NaN/inf propagate)
            return
        bad = [
            name
            for name in ("base_pos", "base_quat", "base_lin_vel", "base_ang_vel", "q", "dq")
            if not np.isfinite(getattr(self, name)).all()
        ]
        raise NonFiniteState(bad or ["t"])

    def copy(self) -> RobotState:
        out = RobotState(len(self.q), len(self.contacts))
        out.t = self.t
        for name in ("base_pos", "base_quat", "base_lin_vel", "base_ang_vel", "q", "dq", "contacts"):
            getattr(out, name)[:] = getattr(self, name)
        return out
