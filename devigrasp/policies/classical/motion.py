"""How the target moves: a straight-line fit to the recent object positions, and where it will be.

A table-top target either stands still or rides a moving table (DQ-Bench ``dq1``/``dq2``). The
policy leads a moving one: it walks toward where the target will be when the base gets there
(intercept), and its hand's goal leads the object by the time the command takes to act. A
target counts as moving only when the fit's velocity is clearly above what the estimate's own
scatter would give, so a still target is handled exactly as before. A table that turns carries
its target on an arc: where the target's yaw turns steadily, or its positions fit an arc
clearly better than a line, the velocity turns along it (a rigid body's constant twist), and
the prediction follows the arc.
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import yaw_of


class TargetMotion:
    """``update(t, T_world_object)`` each step; ``velocity`` [m/s] (now, on an arc turning at
    ``turn_rate`` with ``turning``) and ``yaw_rate`` [rad/s] (the target's yaw) when
    ``moving``; ``predict(T, dt)`` the pose ``dt`` seconds on."""

    def __init__(self, window: int = 16, min_speed: float = 0.03, min_samples: int = 12,
                 min_turn: float = 0.05, max_yaw_scatter: float = 0.03, max_turn_rate: float = 0.6):
        self.window = window
        """steps of history the fit uses (2.6 s at 6.25 Hz): long enough that a jittered
        measurement's line has a standard error of ~1 cm/s"""
        self.min_speed = min_speed
        """[m/s] slower than this is still (a jittered estimate's drift stays below it)"""
        self.min_samples = min_samples
        self.min_turn = min_turn
        """[rad] an arc must turn this much over the window to count (below, a line fits as
        well)"""
        self.max_yaw_scatter = max_yaw_scatter
        """[rad] rms scatter of the yaw about its line below which the yaw rate is the turn"""
        self.max_turn_rate = max_turn_rate
        """[rad/s] the fastest turn the arc fit looks for (DQ-Bench tables turn at up to 0.3)"""
        self.reset()

    def reset(self) -> None:
        self._t: list[float] = []
        self._xy: list[np.ndarray] = []
        self._yaw: list[float] = []
        self.velocity = np.zeros(3)
        self.yaw_rate = 0.0
        self.moving = False
        self.moving_seen = False
        self.turning = False
        self.turn_rate = 0.0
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
        self.turning, self.turn_rate = False, 0.0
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
        if self.moving:
            self._fit_arc(t, np.asarray(self._xy), float(np.sum(resid ** 2)), float(w))

    def _fit_arc(self, t: np.ndarray, xy: np.ndarray, ss_line: float, w_yaw: float) -> None:
        """A constant twist, p(t) = p_now + M(t; ω) v_now (the velocity turning at ω, t ≤ 0).
        ω is the target's yaw rate where its yaw turns steadily (the arc is kept where it fits
        the positions better than the line); otherwise (a rolling ball's yaw, a symmetric
        object's, a noisy estimate's) it is searched for on the positions alone, and the arc is
        kept where it explains them better than the line beyond chance (an F test on the one
        extra parameter: F > 12, p ≈ 0.2 %)."""
        n = len(t)
        span = float(-t[0])
        yaw = np.asarray(self._yaw)
        yaw_scatter = float(np.sqrt(np.mean((yaw - w_yaw * t - np.mean(yaw - w_yaw * t)) ** 2)))
        if yaw_scatter <= self.max_yaw_scatter and abs(w_yaw) * span >= self.min_turn:
            ss, sol = _arc_fits(np.array([w_yaw]), t, xy)
            if ss[0] < ss_line:
                self._set_arc(w_yaw, sol[0])
            return
        dof = 2 * n - 5
        grid = np.linspace(-self.max_turn_rate, self.max_turn_rate, 24)  # no 0: the line's
        ss, _ = _arc_fits(grid, t, xy)
        k = int(np.argmin(ss))
        fine = grid[k] + np.linspace(-1.0, 1.0, 20) * (grid[1] - grid[0])
        ss, sol = _arc_fits(fine, t, xy)
        k = int(np.argmin(ss))
        if abs(fine[k]) * span >= self.min_turn and (ss_line - ss[k]) * dof > 12.0 * max(ss[k], 1e-12):
            self._set_arc(float(fine[k]), sol[k])

    def _set_arc(self, w: float, sol: np.ndarray) -> None:
        self.velocity = np.array([sol[2], sol[3], 0.0])
        self.turn_rate = w
        self.turning = True

    def predict(self, T_world_object: np.ndarray, dt: float, turn: bool = True) -> np.ndarray:
        """The object pose ``dt`` [s] after ``T_world_object`` at the fitted velocity (and
        turn rate with ``turn``); the pose itself when the target is still."""
        if not self.moving or dt == 0.0:
            return T_world_object
        T = T_world_object.copy()
        if self.turning:  # on the arc
            T[:2, 3] += _arc_matrices(self.turn_rate, np.array([dt]))[0] @ self.velocity[:2]
        else:
            T[:3, 3] += self.velocity * dt
        if turn and self.yaw_rate:
            a = self.yaw_rate * dt
            c, s = math.cos(a), math.sin(a)
            T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ T[:3, :3]
        return T


def _arc_matrices(w, t: np.ndarray) -> np.ndarray:
    """(..., len(t), 2, 2) for a turn rate w [rad/s] (a scalar, or (K,) rates: (K, len(t), 2, 2)):
    the displacement over time t of a point whose velocity v turns at w is M(t) v,
    M(t) = ∫₀ᵗ R(wτ) dτ."""
    w = np.asarray(w, float)[..., None]
    a = w * np.asarray(t, float)
    s, c1 = np.sin(a) / w, (1.0 - np.cos(a)) / w
    return np.stack([np.stack([s, -c1], -1), np.stack([c1, s], -1)], -2)


def _arc_fits(ws: np.ndarray, t: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each turn rate in ``ws`` (K,), the least-squares (p_now, v_now) of
    p(t) = p_now + M(t) v_now to the positions ``xy`` (n, 2) at times ``t`` (n,): the residual
    sums of squares (K,) and the solutions (K, 4), by batched normal equations."""
    K, n = len(ws), len(t)
    A = np.zeros((K, 2 * n, 4))
    A[:, 0::2, 0] = A[:, 1::2, 1] = 1.0
    M = _arc_matrices(ws, t)  # (K, n, 2, 2)
    A[:, 0::2, 2:] = M[:, :, 0, :]
    A[:, 1::2, 2:] = M[:, :, 1, :]
    b = xy.reshape(-1)
    AtA = np.einsum("kij,kil->kjl", A, A) + 1e-12 * np.eye(4)
    sol = np.linalg.solve(AtA, np.einsum("kij,i->kj", A, b)[..., None])[..., 0]
    r = np.einsum("kij,kj->ki", A, sol) - b
    return np.einsum("ki,ki->k", r, r), sol
