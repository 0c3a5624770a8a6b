"""The table's front face, seen in the forward depth image: how close the base may walk."""

from __future__ import annotations

import numpy as np

from ...task.grasp_task import StepObservation
from .config import ClassicalConfig
from .geometry import pixels_to_world


class TableFace:
    """``update(obs, frame, object_world)`` while approaching; ``distance(obs)`` [m] ahead."""

    def __init__(self, cfg: ClassicalConfig):
        self.cfg = cfg
        self.point = None
        """World point on the table's face nearest the arm base so far, or None (not seen)."""

    def reset(self) -> None:
        self.point = None

    def update(self, obs: StepObservation, frame, object_world: np.ndarray) -> None:
        """Track the table's front face from the forward depth image (not the target mask).

        Points just below the object's base height (``edge_band``: 1–10 cm under it, so the
        terrain's steps and ramps, lower than any table top, are left out), in a corridor
        ±0.35 m wide ahead of the arm base and nearer than the object, are the table's face
        below its top edge; the 5th percentile of their distance along the heading is kept in
        the world frame (the face leaves the view as the robot closes in; the table is static).
        """
        d = frame.depth[::2, ::2]
        m = frame.mask[::2, ::2]
        v, u = np.nonzero((d > 0.05) & (d < 2.5) & ~m)
        if u.size < 5:
            return
        pw = pixels_to_world(frame, 2 * u, 2 * v, d[v, u].astype(float))
        base_z = object_world[2, 3]
        band = (pw[2] < base_z - self.cfg.edge_band[0]) & (pw[2] > base_z - self.cfg.edge_band[1])
        if band.sum() < 5:
            return
        T_ab = obs.arm_base_world
        rel = np.linalg.inv(T_ab)[:3, :3] @ (pw[:, band] - T_ab[:3, 3:4])
        obj_x = (np.linalg.inv(T_ab) @ object_world)[0, 3]
        keep = (np.abs(rel[1]) < 0.35) & (rel[0] > 0.05) & (rel[0] < obj_x)
        if keep.sum() < 5:
            return
        face = float(np.percentile(rel[0, keep], 5))
        point = T_ab[:3, 3] + T_ab[:3, 0] * face
        if self.point is None or _ahead(obs, point) < _ahead(obs, self.point):
            self.point = point

    def distance(self, obs: StepObservation) -> float | None:
        """Distance [m] from the arm base to the table's face along the heading, if seen."""
        if self.point is None:
            return None
        return _ahead(obs, self.point)


def _ahead(obs: StepObservation, point) -> float:
    T = obs.arm_base_world
    return float(np.dot(np.asarray(point) - T[:3, 3], T[:3, 0]))
