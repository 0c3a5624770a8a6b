"""What goes into and comes out of a controller (DESIGN §3)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError


@dataclass
class Command:
    """A controller command.

    ``ee_pos`` [m] and ``ee_rpy`` [rad] (``Rz(y) Ry(p) Rx(r)``) place the grasp frame in the
    **arm-base frame** (origin at the Z1 mount ``link00``, z up, x the trunk heading; see
    ``controllers.model``). ``None`` keeps the arm at home. ``v`` [m/s] forward and ``omega``
    [rad/s] yaw rate of the trunk. ``gripper_closed`` closes with a bounded force;
    ``gripper_open_angle`` [rad] (≤ 0) is where it opens to.
    """

    ee_pos: np.ndarray | None = None
    ee_rpy: np.ndarray | None = None
    gripper_closed: bool = False
    v: float = 0.0
    omega: float = 0.0
    gripper_open_angle: float | None = None

    def __post_init__(self):
        if self.ee_pos is not None:
            self.ee_pos = np.asarray(self.ee_pos, float).reshape(3)
            self.ee_rpy = np.zeros(3) if self.ee_rpy is None else np.asarray(self.ee_rpy, float).reshape(3)
            if not (np.isfinite(self.ee_pos).all() and np.isfinite(self.ee_rpy).all()):
                raise ConfigError(f"non-finite end-effector goal {self.ee_pos}, {self.ee_rpy}")
        if not (np.isfinite(self.v) and np.isfinite(self.omega)):
            raise ConfigError(f"non-finite velocity command v={self.v}, omega={self.omega}")


@dataclass
class Actuation:
    """What a controller tick returns: joint torques plus the gripper's servo command.

    ``tau`` [N·m] per joint in the controller order (``RobotModel.joint_names``); the gripper's
    entry is 0: the gripper is driven by its own servo to ``gripper_target`` [rad] with at most
    ``gripper_max_torque`` [N·m].
    """

    tau: np.ndarray
    gripper_target: float = 0.0
    gripper_max_torque: float = 0.0
    safe: bool = False
    """True when this is a fallback command (the controller failed this tick)."""
    error: str | None = None
    timing: dict = field(default_factory=dict)
