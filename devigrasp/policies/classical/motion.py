"""How the target moves: a straight-line fit to the recent object positions, and where it will be.

A table-top target either stands still or rides a moving table (DQ-Bench ``dq1``/``dq2``). The
policy leads a moving one: it walks toward where the target will be when the base gets there
(intercept), and its hand's goal leads the object by the time the command takes to act. A
target counts as moving only when the fit's velocity is clearly above what the estimate's own
scatter would give, so a still target is handled exactly as before.
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import yaw_of


class TargetMotion:
    """``update(t, T_world_object)`` each step; ``velocity`` [m/s] and ``yaw_rate`` [rad/s]
    when ``moving``; ``predict(T, dt)`` the pose ``dt`` seconds on."""

    def __init__(self, window: int = 16, min_speed: float = 0.03, min_samples: int = 12):
        self.window = window
        """steps of history the fit uses (2.6 s at 6.25 Hz): long enough that a jittered
        measurement's line has a standard error of ~1 cm/s"""
        self.min_speed = min_speed
        """[m/s] slower than this is still (a jittered estimate's drift stays below it)"""
        self.min_samples = min_samples
        self.reset()

    def reset(self) -> None:
        self._t: list[float] = []
        self._xy: list[np.ndarray] = []
        self._yaw: list[float] = []
        self.velocity = np.zeros(3)
        self.yaw_rate = 0.0
        self.moving = False
        self.moving_seen = False
        self._heading = None

    def update(self, t: float, T_world_object: np.ndarray, heading=None) -> None:
        """heading: the viewer's forward direction in the world (2,), optional: then only the
        motion across it counts as evidence (a far view's range error shrinks as the robot
        walks in, which looks like the target coming toward it)."""
        self._heading = None if heading is None else np.asarray(heading[:2], float) / max(
            1e-9, float(np.linalg.norm(heading[:2])))
        self._t.append(float(t))
        self._xy.append(np.asarray(T_world_object[:2, 3], float).copy())
        yaw = yaw_of(T_world_object)
        if self._yaw:  # unwrap against the last
            yaw = self._yaw[-1] + (yaw - self._yaw[-1] + math.pi) % (2 * math.pi) - math.pi
        self._yaw.append(yaw)
        del self._t[:-self.window], self._xy[:-self.window], self._yaw[:-self.window]
        self._fit()

    def _fit(self) -> None:
        n = len(self._t)
        if n < self.min_samples:
            self.velocity, self.yaw_rate, self.moving = np.zeros(3), 0.0, False
            return
        t = np.asarray(self._t) - self._t[-1]
        A = np.stack([t, np.ones(n)], axis=1)
        coef, *_ = np.linalg.lstsq(A, np.asarray(self._xy), rcond=None)
        v = coef[0]
        resid = np.asarray(self._xy) - A @ coef
        # the velocity's standard error from the residual scatter (a still, jittered estimate
        # fits a slope of about this size)
        sigma = float(np.sqrt(np.sum(resid ** 2) / max(1, 2 * (n - 2))))
        v_err = sigma / max(1e-9, float(np.sqrt(np.sum((t - t.mean()) ** 2))))
        speed = float(np.linalg.norm(v))
        if self.moving_seen:
            # once clearly moving, a table keeps moving: only slowing to a crawl ends it (the
            # base turning after it brings the motion round onto the heading)
            moving = speed > 0.5 * self.min_speed
        else:
            across = speed
            if self._heading is not None:
                across = abs(float(v[0] * -self._heading[1] + v[1] * self._heading[0]))
            # 4 standard errors: a still target passes for moving on 1 step in 3000
            moving = across > self.min_speed and across > 4.0 * v_err
        self.moving = self.moving_seen = moving
        self.velocity = np.array([v[0], v[1], 0.0]) if self.moving else np.zeros(3)
        w = np.linalg.lstsq(A, np.asarray(self._yaw), rcond=None)[0][0]
        self.yaw_rate = float(w) if self.moving else 0.0

    def predict(self, T_world_object: np.ndarray, dt: float, turn: bool = True) -> np.ndarray:
        """The object pose ``dt`` [s] after ``T_world_object`` at the fitted velocity (and
        turn rate with ``turn``); the pose itself when the target is still."""
        if not self.moving or dt == 0.0:
            return T_world_object
        T = T_world_object.copy()
        T[:3, 3] += self.velocity * dt
        if turn and self.yaw_rate:
            a = self.yaw_rate * dt
            c, s = math.cos(a), math.sin(a)
            T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ T[:3, :3]
        return T
