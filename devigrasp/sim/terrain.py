"""Terrains between the robot's start and the table: ``flat``, ``rough``, ``slope``, ``stairs``.

The robot starts near the world origin facing +x; the terrain feature begins at
``TerrainConfig.start_x`` and, for ``slope`` and ``stairs``, ends on a level *landing* that
holds the table. Each terrain exposes its exact height map, ``Terrain.height(x, y)``, built
from its definition (not from ray casts), for foothold planning; a test checks it against
PyBullet's ``rayTestBatch`` to 1 mm.

Defaults (no gentler than the benchmark's definition):

- ``rough``: a height field of uniform noise in ±0.04 m on a 0.1 m grid over the whole
  walking area, drawn from the episode seed.
- ``slope``: a 15° ramp rising 0.30 m, then a level landing.
- ``stairs``: three risers of 0.10 m with 0.30 m treads, then the landing at 0.30 m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pybullet as pb

TERRAINS = ("flat", "rough", "slope", "stairs")


class TerrainError(ValueError):
    """An unknown terrain name or an invalid terrain parameter."""


@dataclass(frozen=True)
class TerrainConfig:
    """Terrain parameters; every length in metres, angles in degrees."""

    kind: str = "flat"
    start_x: float = 0.6
    """Where the slope or the first riser begins (the robot's front feet start at ~0.35)."""
    rough_amplitude: float = 0.04
    """``rough``: heights are uniform in ±amplitude [m]."""
    rough_cell: float = 0.1
    """``rough``: height-field grid spacing [m]."""
    rough_extent: tuple[float, float, float, float] = (-1.5, 4.5, -1.5, 1.5)
    """``rough``: (x_min, x_max, y_min, y_max) covered by the height field [m]."""
    slope_deg: float = 15.0
    landing_height: float = 0.30
    """``slope``: rise of the ramp [m]. (``stairs``: ``steps × step_rise``.)"""
    steps: int = 3
    step_rise: float = 0.10
    step_tread: float = 0.30
    width: float = 3.0
    """Lateral size of ramp, stairs and landing [m]."""
    landing_length: float = 3.0
    """Length of the landing beyond the last riser / top of the ramp [m]."""

    def __post_init__(self):
        if self.kind not in TERRAINS:
            raise TerrainError(f"unknown terrain {self.kind!r}; valid terrains: {', '.join(TERRAINS)}")
        positive = {
            "rough_cell": self.rough_cell,
            "slope_deg": self.slope_deg,
            "landing_height": self.landing_height,
            "step_rise": self.step_rise,
            "step_tread": self.step_tread,
            "width": self.width,
            "landing_length": self.landing_length,
        }
        for name, value in positive.items():
            if not (value > 0 and math.isfinite(value)):
                raise TerrainError(f"terrain parameter {name} must be positive and finite, got {value}")
        if not 0 <= self.rough_amplitude < 0.5:
            raise TerrainError(f"rough_amplitude must be in [0, 0.5) m, got {self.rough_amplitude}")
        if self.slope_deg >= 45:
            raise TerrainError(f"slope_deg must be below 45°, got {self.slope_deg}")
        if self.steps < 1:
            raise TerrainError(f"steps must be >= 1, got {self.steps}")

    @property
    def feature_end_x(self) -> float:
        """x where the landing begins (``start_x`` on flat and rough ground)."""
        if self.kind == "slope":
            return self.start_x + self.landing_height / math.tan(math.radians(self.slope_deg))
        if self.kind == "stairs":
            return self.start_x + (self.steps - 1) * self.step_tread
        return self.start_x

    @property
    def top_height(self) -> float:
        """Height of the level ground that holds the table [m]."""
        if self.kind == "slope":
            return self.landing_height
        if self.kind == "stairs":
            return self.steps * self.step_rise
        return 0.0


class Terrain:
    """A built terrain in one PyBullet client, with its exact height map."""

    def __init__(self, config: TerrainConfig, client: int, rng: np.random.Generator | None = None):
        self.config = config
        self.client = client
        self.body_ids: list[int] = []
        self._grid: np.ndarray | None = None  # rough: heights[i, j], i along x
        if config.kind == "rough":
            if rng is None:
                raise TerrainError("a rough terrain needs a seeded generator (rng) for its heights")
            self._build_rough(rng)
        elif config.kind == "slope":
            self._build_slope()
        elif config.kind == "stairs":
            self._build_stairs()

    # -- construction -------------------------------------------------------------------
    def _static_box(self, center, half, color=(0.55, 0.55, 0.5, 1.0)) -> int:
        c = self.client
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=color, physicsClientId=c)
        body = pb.createMultiBody(0, col, vis, basePosition=center, physicsClientId=c)
        pb.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=c)
        self.body_ids.append(body)
        return body

    def _landing(self) -> None:
        cfg = self.config
        h = cfg.top_height
        x0 = cfg.feature_end_x
        self._static_box(
            (x0 + cfg.landing_length / 2, 0.0, h / 2), (cfg.landing_length / 2, cfg.width / 2, h / 2)
        )

    def _build_stairs(self) -> None:
        cfg = self.config
        for k in range(cfg.steps - 1):
            top = (k + 1) * cfg.step_rise
            x0 = cfg.start_x + k * cfg.step_tread
            self._static_box(
                (x0 + cfg.step_tread / 2, 0.0, top / 2), (cfg.step_tread / 2, cfg.width / 2, top / 2),
                color=(0.6, 0.55, 0.45, 1.0),
            )
        self._landing()

    def _build_slope(self) -> None:
        cfg = self.config
        x0, x1, h, w = cfg.start_x, cfg.feature_end_x, cfg.landing_height, cfg.width / 2
        verts = [[x0, -w, 0], [x0, w, 0], [x1, -w, 0], [x1, w, 0], [x1, -w, h], [x1, w, h]]
        c = self.client
        indices = [0, 2, 4, 1, 5, 3, 0, 4, 5, 0, 5, 1, 2, 3, 5, 2, 5, 4, 0, 1, 3, 0, 3, 2]
        # A static triangle mesh has no collision margin: the ramp surface is exact.
        col = pb.createCollisionShape(pb.GEOM_MESH, vertices=verts, indices=indices,
                                      flags=pb.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=c)
        vis = pb.createVisualShape(
            pb.GEOM_MESH, vertices=verts, indices=indices, rgbaColor=(0.6, 0.55, 0.45, 1.0), physicsClientId=c
        )
        body = pb.createMultiBody(0, col, vis, physicsClientId=c)
        pb.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=c)
        self.body_ids.append(body)
        self._landing()

    def _build_rough(self, rng: np.random.Generator) -> None:
        cfg = self.config
        x_min, x_max, y_min, y_max = cfg.rough_extent
        n_rows = int(round((x_max - x_min) / cfg.rough_cell)) + 1
        n_cols = int(round((y_max - y_min) / cfg.rough_cell)) + 1
        grid = rng.uniform(-cfg.rough_amplitude, cfg.rough_amplitude, size=(n_rows, n_cols))
        self._grid = grid
        self._origin = (x_min, y_min)
        c = self.client
        # PyBullet indexes data[i + j * n_rows] (i along x) and centres the z-range on the
        # body origin: place the body at the middle of the heights.
        col = pb.createCollisionShape(
            pb.GEOM_HEIGHTFIELD,
            meshScale=[cfg.rough_cell, cfg.rough_cell, 1.0],
            heightfieldData=grid.ravel(order="F").tolist(),
            numHeightfieldRows=n_rows,
            numHeightfieldColumns=n_cols,
            physicsClientId=c,
        )
        z_mid = 0.5 * (grid.min() + grid.max())
        center = ((x_min + x_max) / 2, (y_min + y_max) / 2, z_mid)
        body = pb.createMultiBody(0, col, basePosition=center, physicsClientId=c)
        pb.changeVisualShape(body, -1, rgbaColor=(0.5, 0.52, 0.45, 1.0), physicsClientId=c)
        pb.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=c)
        self.body_ids.append(body)

    def remove(self) -> None:
        for body in self.body_ids:
            pb.removeBody(body, physicsClientId=self.client)
        self.body_ids.clear()

    # -- height map -----------------------------------------------------------------------
    def height(self, x, y) -> np.ndarray:
        """Terrain height [m] at world (x, y); vectorised over numpy arrays.

        Outside the built area the ground plane (z = 0) holds, except ``rough``, whose grid is
        clamped at its border.
        """
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        cfg = self.config
        kind = cfg.kind
        if kind == "flat":
            return np.zeros(np.broadcast(x, y).shape)
        inside_y = np.abs(y) <= cfg.width / 2
        if kind == "slope":
            t = np.clip((x - cfg.start_x) / (cfg.feature_end_x - cfg.start_x), 0.0, 1.0)
            h = t * cfg.landing_height
            h = np.where(x > cfg.feature_end_x + cfg.landing_length, 0.0, h)
            return np.where(inside_y, h, 0.0)
        if kind == "stairs":
            k = np.floor((x - cfg.start_x) / cfg.step_tread) + 1
            k = np.clip(k, 0, cfg.steps)
            h = k * cfg.step_rise
            h = np.where(x > cfg.feature_end_x + cfg.landing_length, 0.0, h)
            return np.where(inside_y, h, 0.0)
        return self._rough_height(x, y)

    def _rough_height(self, x, y) -> np.ndarray:
        grid = self._grid
        cell = self.config.rough_cell
        n_rows, n_cols = grid.shape
        fx = np.clip((x - self._origin[0]) / cell, 0.0, n_rows - 1 - 1e-9)
        fy = np.clip((y - self._origin[1]) / cell, 0.0, n_cols - 1 - 1e-9)
        i = np.floor(fx).astype(int)
        j = np.floor(fy).astype(int)
        u = fx - i
        v = fy - j
        h00 = grid[i, j]
        h10 = grid[i + 1, j]
        h01 = grid[i, j + 1]
        h11 = grid[i + 1, j + 1]
        # Bullet splits each cell along the (i+1, j)–(i, j+1) diagonal.
        lower = u + v <= 1.0
        h_lower = h00 + u * (h10 - h00) + v * (h01 - h00)
        h_upper = h11 + (1 - u) * (h01 - h11) + (1 - v) * (h10 - h11)
        return np.where(lower, h_lower, h_upper)

    def height_map(self, x_range, y_range, resolution: float = 0.05):
        """Sampled height grid: returns ``(xs, ys, H)`` with ``H[i, j] = height(xs[i], ys[j])``."""
        xs = np.arange(x_range[0], x_range[1] + 1e-9, resolution)
        ys = np.arange(y_range[0], y_range[1] + 1e-9, resolution)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        return xs, ys, self.height(X, Y)

    def normal(self, x: float, y: float, eps: float = 0.01) -> np.ndarray:
        """Unit surface normal from the height map's central-difference gradient."""
        hx = (self.height(x + eps, y) - self.height(x - eps, y)) / (2 * eps)
        hy = (self.height(x, y + eps) - self.height(x, y - eps)) / (2 * eps)
        n = np.array([-float(hx), -float(hy), 1.0])
        return n / np.linalg.norm(n)


def terrain_config(kind: str, **overrides) -> TerrainConfig:
    """A validated ``TerrainConfig`` of ``kind`` with parameters overridden by name."""
    base = TerrainConfig(kind=kind)
    valid = set(TerrainConfig.__dataclass_fields__)
    unknown = sorted(set(overrides) - valid)
    if unknown:
        raise TerrainError(f"unknown terrain parameters {unknown}; valid: {sorted(valid - {'kind'})}")
    return replace(base, **overrides)
