"""Gripper: open to an angle, close with a bounded force, and tell whether something is held.

The Z1 gripper (``jointGripper``) is 0 when closed (tip pads touching) and negative when open;
the tip aperture is ≈ 0.1·sin|q| m. The controller does not put the gripper in the whole-body
torque QP (its jaw inertia is ~1e-4 kg·m²: an explicit PD at 100 Hz with held torques is
unstable, ROBOT-NOTES pitfall 7). It commands a position target with a force bound, which the
gripper's own servo (PyBullet's motor in simulation) tracks: closing presses with at most
``close_torque`` N·m (or the force bound of the close command, ``command(..., torque=)``), so
a grasped object is squeezed with a bounded force.

``holding``: the gripper was commanded closed, the jaw has stopped (|dq| below
``still_velocity`` for ``settle_time``) and is still open wider than ``min_aperture``: the
object between the jaws is what stops it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import ConfigError


@dataclass
class GripperConfig:
    open_angle: float = -0.7
    """[rad] target when open (≈ 64 mm tip aperture); must be in [-1.2, 0]"""
    close_torque: float = 2.0
    """[N·m] force bound when closing and the command names none: more squeezes a round
    object out of the jaws on the legged robot (they close in a V that pushes it toward the
    tips while the compliant arm gives way); much less drops a box (ROBOT-NOTES)."""
    open_torque: float = 4.0
    """[N·m]"""
    min_aperture: float = 0.004
    """[m] a closed gripper wider than this holds something"""
    still_velocity: float = 0.05
    """[rad/s]"""
    settle_time: float = 0.15
    """[s]"""

    def __post_init__(self):
        if not -1.2 <= self.open_angle <= 0.0:
            raise ConfigError(f"open_angle must be in [-1.2, 0] rad, got {self.open_angle}")
        if self.close_torque <= 0 or self.open_torque <= 0:
            raise ConfigError("gripper torques must be > 0 N·m")


def tip_aperture(q: float) -> float:
    """Tip aperture [m] of the Z1 gripper at ``jointGripper`` angle ``q`` [rad] (0 closed)."""
    return 0.1 * math.sin(abs(q))


class GripperController:
    def __init__(self, cfg: GripperConfig | None = None, dt: float = 0.01):
        self.cfg = cfg = cfg or GripperConfig()
        self.dt = dt
        self.closed = False
        self.open_angle = cfg.open_angle
        self._still = 0.0
        self.holding = False
        self.aperture = 0.0
        self.close_torque = cfg.close_torque

    def command(self, closed: bool, open_angle: float | None = None, torque: float | None = None) -> None:
        """Close (with at most ``torque`` N·m; None: ``cfg.close_torque``) or open (to
        ``open_angle`` [rad]; None: the last one)."""
        if torque is not None and not (math.isfinite(torque) and torque > 0):
            raise ConfigError(f"gripper torque must be a finite force bound > 0 N·m, got {torque}")
        self.close_torque = self.cfg.close_torque if torque is None else float(torque)
        if open_angle is not None:
            if not -1.2 <= open_angle <= 0.0:
                raise ConfigError(f"open_angle must be in [-1.2, 0] rad, got {open_angle}")
            self.open_angle = open_angle
        if closed != self.closed:
            self._still = 0.0
        self.closed = closed

    def update(self, q: float, dq: float) -> tuple[float, float]:
        """Measured jaw angle/velocity in, ``(target angle [rad], max torque [N·m])`` out."""
        self.aperture = tip_aperture(q)
        self._still = self._still + self.dt if abs(dq) < self.cfg.still_velocity else 0.0
        self.holding = self.closed and self._still >= self.cfg.settle_time and self.aperture > self.cfg.min_aperture
        if self.closed:
            return 0.0, self.close_torque
        return self.open_angle, self.cfg.open_torque
