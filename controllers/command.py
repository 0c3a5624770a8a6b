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
    [rad/s] yaw rate of the trunk. ``gripper_closed`` closes with a bounded force,
    ``gripper_torque`` [N·m] (``None``: the gripper's ``GripperConfig.close_torque``);
    ``gripper_open_angle`` [rad] (≤ 0) is where it opens to.
    """

    ee_pos: np.ndarray | None = None
    ee_rpy: np.ndarray | None = None
    gripper_closed: bool = False
    v: float = 0.0
    omega: float = 0.0
    gripper_open_angle: float | None = None
    gripper_torque: float | None = None

    def __post_init__(self):
        if self.ee_pos is not None:
            self.ee_pos = np.asarray(self.ee_pos, float).reshape(3)
            self.ee_rpy = np.zeros(3) if self.ee_rpy is None else np.asarray(self.ee_rpy, float).reshape(3)
            if not (np.isfinite(self.ee_pos).all() and np.isfinite(self.ee_rpy).all()):
                raise ConfigError(f"non-finite end-effector goal {self.ee_pos}, {self.ee_rpy}")
        if not (np.isfinite(self.v) and np.isfinite(self.omega)):
            raise ConfigError(f"non-finite velocity command v={self.v}, omega={self.omega}")
        if self.gripper_torque is not None and not (np.isfinite(self.gripper_torque) and self.gripper_torque > 0):
            raise ConfigError(f"gripper_torque must be a finite force bound > 0 N·m, got {self.gripper_torque}")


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


# DESIGN §3 bounds of the 9-D high-level command u = [Δp(3), Δrpy(3), g, v, ω]
DP_MAX = 0.02
"""[m] per high-level step"""
DRPY_MAX = 0.06
"""[rad] per high-level step"""
GOAL_LOW = np.array([0.0, -0.7, -0.6])
"""[m] end-effector goal box in the arm-base frame"""
GOAL_HIGH = np.array([0.7, 0.7, 0.6])
V_MAX = 0.22
"""[m/s]"""
OMEGA_MAX = 0.6
"""[rad/s]"""
GRIPPER_TORQUE_MAX = 4.0
"""[N·m] the gripper's force bound at g = −1; a close command g < 0 squeezes with
``gripper_torque(g)`` = max(GRIPPER_TORQUE_MIN, 4·|g|)."""
GRIPPER_TORQUE_MIN = 0.5
"""[N·m] the force bound of the lightest close command."""


def gripper_torque(g: float) -> float | None:
    """Force bound [N·m] of the gripper command ``g`` (None when ``g`` ≥ 0 opens)."""
    if g >= 0:
        return None
    return max(GRIPPER_TORQUE_MIN, GRIPPER_TORQUE_MAX * min(1.0, -float(g)))


def close_command(torque: float) -> float:
    """The gripper command ``g`` < 0 that closes with the force bound ``torque`` [N·m]
    (the inverse of ``gripper_torque``, clipped to its range)."""
    if not (np.isfinite(torque) and torque > 0):
        raise ConfigError(f"close torque must be a finite force bound > 0 N·m, got {torque}")
    return -min(1.0, max(GRIPPER_TORQUE_MIN, float(torque)) / GRIPPER_TORQUE_MAX)
U_SCALE = np.array([DP_MAX] * 3 + [DRPY_MAX] * 3 + [1.0, V_MAX, OMEGA_MAX])
"""Multiply a normalized action in [-1, 1]^9 by this to get ``u`` in SI units."""


class CommandAccumulator:
    """Turns the 9-D high-level command into a ``Command`` (DESIGN §3).

    ``step(u)``: Δp and Δrpy are clipped (±0.02 m, ±0.06 rad per step) and accumulated into
    the end-effector goal in the arm-base frame, the goal clipped to x∈[0,0.7], y∈[-0.7,0.7],
    z∈[-0.6,0.6] m; g ≥ 0 opens, g < 0 closes with the force bound ``gripper_torque(g)``
    (4 N·m·|g|, at least 0.5 N·m); v clipped to ±0.22 m/s, ω to ±0.6 rad/s.
    ``step_normalized(a)`` takes the action normalized to [-1, 1] by those bounds.
    """

    def __init__(self, ee_pos, ee_rpy=(0.0, 0.0, 0.0)):
        self.reset(ee_pos, ee_rpy)

    def reset(self, ee_pos, ee_rpy=(0.0, 0.0, 0.0)) -> None:
        self.ee_pos = np.clip(np.asarray(ee_pos, float).reshape(3), GOAL_LOW, GOAL_HIGH)
        self.ee_rpy = np.asarray(ee_rpy, float).reshape(3).copy()

    def step(self, u) -> Command:
        u = np.asarray(u, float).reshape(9)
        if not np.isfinite(u).all():
            raise ConfigError(f"non-finite high-level command {u}")
        self.ee_pos = np.clip(self.ee_pos + np.clip(u[:3], -DP_MAX, DP_MAX), GOAL_LOW, GOAL_HIGH)
        self.ee_rpy = self.ee_rpy + np.clip(u[3:6], -DRPY_MAX, DRPY_MAX)
        return Command(ee_pos=self.ee_pos.copy(), ee_rpy=self.ee_rpy.copy(), gripper_closed=bool(u[6] < 0),
                       gripper_torque=gripper_torque(float(u[6])), v=float(np.clip(u[7], -V_MAX, V_MAX)),
                       omega=float(np.clip(u[8], -OMEGA_MAX, OMEGA_MAX)))

    def step_normalized(self, a) -> Command:
        return self.step(np.clip(np.asarray(a, float).reshape(9), -1.0, 1.0) * U_SCALE)
