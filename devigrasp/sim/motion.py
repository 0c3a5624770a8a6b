"""Moving tables (DQ-Bench): the table, with the object on it, moves sideways and may turn.

As in DQ-Net's ``compute_table_command_level_01/02``: the table moves along its own y axis
at ``vy`` (``dq1``: ±U[0, 0.15] m/s, ``dq2``: ±U[0.15, 0.30] m/s) and in half the episodes
also turns at ``ω`` = U[−0.3, 0.3] rad/s, so that its centre runs on a circle. ``static`` is
the still table. The table is moving when the episode starts, and the object with it: a ball
on a table that speeds up would roll off its place, whatever the friction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MOTIONS = ("static", "dq1", "dq2")
"""Motion levels: the table's speed range [m/s] per level is ``SPEED_RANGE``."""
SPEED_RANGE = {"dq1": (0.0, 0.15), "dq2": (0.15, 0.30)}
TURN_RATE_MAX = 0.3
"""[rad/s] bound of the turn rate in the episodes that turn."""


class MotionError(ValueError):
    """An unknown motion level."""


def check_motion(name: str) -> str:
    if name not in MOTIONS:
        raise MotionError(f"unknown motion {name!r}; valid motions: {', '.join(MOTIONS)}")
    return name


@dataclass(frozen=True)
class TableMotion:
    """One episode's table motion: sideways speed ``vy`` [m/s] in the table frame and turn
    rate ``omega`` [rad/s], both constant (``ramp_s`` > 0 ramps them up from rest)."""

    vy: float = 0.0
    omega: float = 0.0
    ramp_s: float = 0.0

    @property
    def moving(self) -> bool:
        return self.vy != 0.0 or self.omega != 0.0

    @classmethod
    def draw(cls, motion: str, rng: np.random.Generator) -> TableMotion:
        """The motion of an episode, from its own generator (``static``: draws nothing)."""
        check_motion(motion)
        if motion == "static":
            return cls()
        lo, hi = SPEED_RANGE[motion]
        speed = float(rng.uniform(lo, hi))
        sign = 1.0 if rng.random() < 0.5 else -1.0
        turns = bool(rng.random() < 0.5)
        omega = float(rng.uniform(-TURN_RATE_MAX, TURN_RATE_MAX))
        return cls(vy=sign * speed, omega=omega if turns else 0.0)

    def rates(self, t: float) -> tuple[float, float]:
        """(sideways speed, turn rate) at time ``t`` [s] after the start."""
        s = min(1.0, max(0.0, t / self.ramp_s)) if self.ramp_s > 0 else 1.0
        return self.vy * s, self.omega * s


class TablePath:
    """The table's planar pose (x, y, yaw) over time, advanced one control tick at a time."""

    def __init__(self, motion: TableMotion, x: float, y: float, yaw: float = 0.0):
        self.motion = motion
        self.x, self.y, self.yaw = float(x), float(y), float(yaw)
        self.t = 0.0

    def velocity(self) -> tuple[np.ndarray, float]:
        """World linear velocity (3,) [m/s] and yaw rate [rad/s] now."""
        v, w = self.motion.rates(self.t)
        return np.array([-math.sin(self.yaw) * v, math.cos(self.yaw) * v, 0.0]), w

    def point_velocity(self, point) -> np.ndarray:
        """World velocity (3,) [m/s] of the table's surface at a world point."""
        lin, w = self.velocity()
        rx, ry = float(point[0]) - self.x, float(point[1]) - self.y
        return lin + np.array([-w * ry, w * rx, 0.0])

    def _arc(self, v: float, w: float, dt: float) -> tuple[float, float, float]:
        """The pose after ``dt`` at constant (v, w): exactly on the arc."""
        mid = self.yaw + 0.5 * w * dt
        chord = v * dt * np.sinc(0.5 * w * dt / math.pi)  # numpy's sinc is sin(πx)/(πx)
        return self.x - chord * math.sin(mid), self.y + chord * math.cos(mid), self.yaw + w * dt

    def advance(self, dt: float) -> tuple[tuple[float, float, float], np.ndarray, float]:
        """Move on by ``dt``; returns the pose half-way through the tick (where a body held
        still during the tick's substeps strays least from the true path) and the velocity
        there."""
        v, w = self.motion.rates(self.t + 0.5 * dt)
        mid = self._arc(v, w, 0.5 * dt)
        lin = np.array([-math.sin(mid[2]) * v, math.cos(mid[2]) * v, 0.0])
        self.x, self.y, self.yaw = self._arc(v, w, dt)
        self.t += dt
        return mid, lin, w
