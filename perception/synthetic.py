"""Analytic test scene: a static ball seen by two moving pinhole cameras (no simulator).

Used by :mod:`perception.evaluate`, :mod:`perception.bench`, the tests and the example. A
ball of radius ``radius`` [m] sits on a table; a "forward" camera approaches it on a swaying
trunk and a "wrist" camera closes in from above, both pointing near (not exactly at) it, so
the target drifts across the images and changes size. Frames are rendered by exact
ray-sphere intersection: mask = rays that hit, depth = the hit's camera z [m] (background
``background_depth``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _validate as _v
from .frame import DEFAULT_HEIGHT, DEFAULT_WIDTH, CameraFrame, default_intrinsics, look_at

__all__ = ["BallScene", "render_ball"]

#: Distance from the median visible-surface depth of a ball to its centre, as a fraction of
#: its radius, along the viewing ray (for a ball filling a small solid angle: the median of
#: sqrt(1 - s^2) over a uniform disc is sqrt(1/2), so ~0.71 r; measured at level "none").
BALL_SURFACE_OFFSET = 0.71


def _rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    Kinv = np.linalg.inv(K)
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    return (Kinv @ pix).T  # (H*W, 3), z = 1


_RAY_CACHE: dict[tuple, np.ndarray] = {}


def render_ball(
    centre,
    radius: float,
    K: np.ndarray,
    T_world_camera: np.ndarray,
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    *,
    view: str | int = "forward",
    time: float = 0.0,
    background_depth: float = 3.0,
) -> CameraFrame:
    """Exact mask and depth of a ball of ``radius`` [m] at world ``centre`` [m]."""
    c = _v.point3("centre", centre)
    radius = _v.real("radius", radius, lo=1e-9)
    key = (K.tobytes(), width, height)
    rays = _RAY_CACHE.get(key)
    if rays is None:
        rays = _rays(K, width, height)
        if len(_RAY_CACHE) < 16:
            _RAY_CACHE[key] = rays
    R = T_world_camera[:3, :3]
    cc = R.T @ (c - T_world_camera[:3, 3])
    a = np.einsum("ij,ij->i", rays, rays)
    b = rays @ cc
    disc = b * b - a * (cc @ cc - radius * radius)
    hit = disc >= 0.0
    s = np.full(a.shape, np.inf)
    s[hit] = (b[hit] - np.sqrt(disc[hit])) / a[hit]
    hit &= s > 0.0
    depth = np.where(hit, s, background_depth).astype(np.float32).reshape(height, width)
    return CameraFrame(hit.reshape(height, width), depth, K, T_world_camera, view=view, time=time)


@dataclass(frozen=True)
class BallScene:
    """One episode of the analytic scene, drawn from ``seed``.

    Attributes:
        seed: episode seed (target placement, camera paths).
        steps: high-level steps.
        dt: high-level period [s] (DESIGN §3: 0.16 s).
        radius: ball radius [m].
    """

    seed: int = 0
    steps: int = 100
    dt: float = 0.16
    radius: float = 0.04
    width: int = DEFAULT_WIDTH
    height: int = DEFAULT_HEIGHT

    def __post_init__(self) -> None:
        _v.integer("seed", self.seed, lo=0)
        _v.integer("steps", self.steps, lo=1)
        _v.real("dt", self.dt, lo=1e-6)
        _v.real("radius", self.radius, lo=1e-6)

    @property
    def K(self) -> np.ndarray:
        return default_intrinsics(self.width, self.height)

    def _draw(self):
        g = np.random.default_rng([self.seed, 0xBA11])
        target = np.array([1.5 + g.uniform(-0.1, 0.1), g.uniform(-0.1, 0.1), 0.45 + g.uniform(-0.1, 0.1)])
        lateral = g.uniform(-0.2, 0.2)
        phases = g.uniform(0, 2 * math.pi, size=6)
        aim = g.uniform(0.5, 1.0, size=2)
        return target, lateral, phases, aim

    @property
    def target(self) -> np.ndarray:
        """True ball centre in the world frame [m]."""
        return self._draw()[0]

    def poses(self, step: int) -> dict[str, np.ndarray]:
        """``T_world_camera`` of each camera at ``step``."""
        target, lateral, ph, aim = self._draw()
        t = step * self.dt
        prog = min(step / max(self.steps - 1, 1), 1.0)
        # Trunk approaches from 1.5 m to 0.55 m in front of the target, swaying with the gait.
        x = target[0] - 1.5 + 0.95 * prog
        y = lateral * (1.0 - prog) + 0.03 * math.sin(2 * math.pi * t / 0.8 + ph[0])
        z = 0.45 + 0.01 * math.sin(2 * math.pi * t / 0.4 + ph[1])
        eye_f = np.array([x + 0.3, y, z + 0.1])
        # Pointing error: the target wanders across the forward image (up to ~8 deg).
        err_f = 0.12 * aim[0] * np.array([0.0, math.sin(0.9 * t + ph[2]), 0.5 * math.sin(0.6 * t + ph[3])])
        T_f = look_at(eye_f, target + err_f * np.linalg.norm(target - eye_f))
        # Wrist camera: from 1.0 m to 0.3 m away, above and to the side, circling slowly.
        dist = 1.0 - 0.7 * prog
        ang = 0.5 * math.sin(0.5 * t + ph[4])
        direction = np.array([-math.cos(ang), math.sin(ang), 0.9])
        eye_w = target + dist * direction / np.linalg.norm(direction)
        err_w = 0.10 * aim[1] * np.array([math.sin(0.8 * t + ph[5]), math.cos(0.7 * t + ph[5]), 0.0])
        T_w = look_at(eye_w, target + err_w * dist)
        return {"forward": T_f, "wrist": T_w}

    def frames(self, step: int) -> list[CameraFrame]:
        """The clean forward and wrist frames at ``step``."""
        target = self.target
        K = self.K
        t = step * self.dt
        return [
            render_ball(target, self.radius, K, T, self.width, self.height, view=name, time=t)
            for name, T in self.poses(step).items()
        ]
