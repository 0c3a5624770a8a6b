"""Typed errors of the controllers package (one root: ``ControllerError``).

Every error carries the data a caller needs to decide and report: the bridge catches
``ControllerError``, applies a safe command (hold stance, decay to the last good torques) and
records the error. Nothing unsafe ever leaves ``WholeBodyController.step``.
"""

from __future__ import annotations

import numpy as np


class ControllerError(RuntimeError):
    """Root of every error raised by ``controllers``."""


class ConfigError(ControllerError, ValueError):
    """A configuration value is out of its valid range (the message lists the range)."""


class FrameNotFound(ControllerError, KeyError):
    """A frame name is not in the model; ``valid`` lists the frames that are."""

    def __init__(self, name: str, valid: list[str]):
        self.name = name
        self.valid = list(valid)
        super().__init__(f"frame {name!r} not in the model; valid frames: {self.valid}")

    def __str__(self) -> str:  # KeyError would repr() the message
        return self.args[0]


class NonFiniteState(ControllerError):
    """The robot state holds NaN or inf; ``fields`` names the offending state fields."""

    def __init__(self, fields: list[str]):
        self.fields = list(fields)
        super().__init__(f"non-finite robot state in {self.fields}")


class QPFailure(ControllerError):
    """The whole-body QP had no solution (or returned non-finite values).

    ``problem`` is a dict snapshot of what was asked: the active contacts, task targets,
    the robot configuration ``q`` and velocity ``qd`` (Pinocchio order).
    """

    def __init__(self, reason: str, problem: dict):
        self.reason = reason
        self.problem = problem
        super().__init__(f"whole-body QP failed: {reason} (active contacts: {problem.get('contacts')})")


class TorqueLimitExceeded(ControllerError):
    """A computed torque is beyond its joint's effort limit (by more than the tolerance).

    ``joints`` maps each offending joint to ``(torque, limit)`` [N·m]; ``tau`` is the whole
    rejected torque vector (controller joint order).
    """

    def __init__(self, joints: dict[str, tuple[float, float]], tau: np.ndarray):
        self.joints = dict(joints)
        self.tau = np.array(tau, copy=True)
        worst = ", ".join(f"{k}: {v[0]:.1f} > {v[1]:.1f}" for k, v in list(self.joints.items())[:4])
        super().__init__(f"torque beyond limits: {worst}")
