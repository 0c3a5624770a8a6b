"""Damped-least-squares (DLS) arm IK on Pinocchio: VBC's and the paper's arm controller.

``ArmKinematics`` is an arm-only Pinocchio model of the Z1 (every other joint of the URDF locked),
rooted at the arm base ``link00``: poses are in the ``link00`` frame. ``DLSArmIK`` iterates

    e  = log6(T_ee⁻¹ T_goal)                          (local 6-D error)
    Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e                         (J: local frame Jacobian)
    q ← clip(q + α Δq, limits)

with the damping ``λ`` (default 0.05, VBC). It serves standalone on a fixed-base Z1 and, inside
``WholeBodyController(arm="dls")``, as the simple alternative arm controller: its joint targets
are tracked by the whole-body QP's arm joint task instead of an end-effector task.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .errors import ConfigError, FrameNotFound


class ArmKinematics:
    """Arm-only Pinocchio model (6 joints), poses in the arm-base (``link00``) frame."""

    def __init__(self, urdf_path: str | Path, arm_joints=tuple(f"joint{i}" for i in range(1, 7)),
                 base_frame: str = "link00", ee_frame: str = "grasp_point"):
        import pinocchio as pin

        self.pin = pin
        full = pin.buildModelFromUrdf(str(urdf_path))
        lock = [j for j in range(1, full.njoints) if full.names[j] not in arm_joints]
        self.model = pin.buildReducedModel(full, lock, pin.neutral(full))
        self.data = self.model.createData()
        names = [f.name for f in self.model.frames]
        for f in (base_frame, ee_frame):
            if f not in names:
                raise FrameNotFound(f, names)
        if tuple(self.model.names[1:]) != tuple(arm_joints):
            raise ConfigError(f"arm joints {tuple(self.model.names[1:])} differ from {tuple(arm_joints)}")
        self.base_id = self.model.getFrameId(base_frame)
        self.ee_id = self.model.getFrameId(ee_frame)
        self.lower = self.model.lowerPositionLimit.copy()
        self.upper = self.model.upperPositionLimit.copy()
        pin.framesForwardKinematics(self.model, self.data, pin.neutral(self.model))
        self.T_world_base = self.data.oMf[self.base_id].copy()  # fixed: the arm base does not move

    def fk(self, q) -> np.ndarray:
        """4×4 pose of the end-effector in the arm-base frame."""
        self.pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        return self._ee_in_base().homogeneous

    def _ee_in_base(self):
        """The end-effector's SE3 in the arm-base frame from the frame placements last computed."""
        return self.T_world_base.actInv(self.data.oMf[self.ee_id])

    def jacobian(self, q) -> np.ndarray:
        """6×6 local (end-effector frame) Jacobian ``[v; ω]``."""
        pin = self.pin
        q = np.asarray(q, float)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        return pin.getFrameJacobian(self.model, self.data, self.ee_id, pin.LOCAL)

    def jacobian_aligned(self, q) -> np.ndarray:
        """6×6 Jacobian of the end-effector origin velocity and angular velocity in arm-base axes."""
        J = self.jacobian(q)
        R = self.fk(q)[:3, :3]
        return np.vstack([R @ J[:3], R @ J[3:]])


class DLSArmIK:
    """Damped-least-squares IK (``lam`` = λ, default 0.05; ``step`` = α; ``max_dq`` per iteration
    [rad])."""

    def __init__(self, arm: ArmKinematics, lam: float = 0.05, step: float = 1.0, max_dq: float = 0.2):
        if not 0 < step <= 1:
            raise ConfigError(f"DLS step α must be in (0, 1], got {step}")
        self.arm, self.lam, self.step_size, self.max_dq = arm, lam, step, max_dq

    @property
    def lam(self) -> float:
        """The damping λ."""
        return self._lam

    @lam.setter
    def lam(self, lam: float) -> None:
        if lam < 0:
            raise ConfigError(f"DLS damping λ must be >= 0, got {lam}")
        self._lam = lam
        self._damping = lam**2 * np.eye(6)

    def error(self, q, T_goal) -> np.ndarray:
        """Local 6-D error ``log6(T_ee⁻¹ T_goal)`` ([m], [rad])."""
        arm = self.arm
        arm.pin.framesForwardKinematics(arm.model, arm.data, np.asarray(q, float))
        return arm.pin.log6(arm._ee_in_base().actInv(arm.pin.SE3(np.asarray(T_goal, float)))).vector

    def iterate(self, q, T_goal) -> tuple[np.ndarray, np.ndarray]:
        """One DLS step from ``q`` toward ``T_goal`` (arm-base frame). Returns (new q, error)."""
        return self._iterate(np.asarray(q, float), self.arm.pin.SE3(np.asarray(T_goal, float)))

    def _iterate(self, q: np.ndarray, G) -> tuple[np.ndarray, np.ndarray]:
        arm, pin = self.arm, self.arm.pin
        # one kinematics pass serves the pose and the Jacobian (the same placements as ``fk``)
        pin.computeJointJacobians(arm.model, arm.data, q)
        pin.updateFramePlacements(arm.model, arm.data)
        e = pin.log6(arm._ee_in_base().actInv(G)).vector
        J = pin.getFrameJacobian(arm.model, arm.data, arm.ee_id, pin.LOCAL)
        dq = J.T @ np.linalg.solve(J @ J.T + self._damping, e)
        n = np.abs(dq).max()
        if n > self.max_dq:
            dq *= self.max_dq / n
        return np.clip(q + self.step_size * dq, arm.lower, arm.upper), e

    def solve(self, T_goal, q0, iters: int = 100, tol: float = 1e-4) -> tuple[np.ndarray, list[float]]:
        """Iterate up to ``iters`` times; returns (q, history of ‖e‖)."""
        q = np.asarray(q0, float).copy()
        G = self.arm.pin.SE3(np.asarray(T_goal, float))
        hist = []
        for _ in range(iters):
            q, e = self._iterate(q, G)
            hist.append(math.sqrt(float(e @ e)))  # ‖e‖, as np.linalg.norm computes it
            if hist[-1] < tol:
                break
        return q, hist
