"""Where the target is: the object pose the classical policy acts on, from the degraded views.

Each step, each view's mask and depth give a pose measurement (``perception.estimate_pose``:
the model's silhouette fitted to the mask, the clean depth where there is any, on the table top
seen around the object, ``perception.estimate_support``), started from the current estimate.
The views show the target displaced by the task's localisation jitter (DESIGN §5), so each
view's measurement carries it; the estimator fuses the measurements' positions and yaws (modulo the model's symmetry) over time. The
object rests on the table: the estimate's height is the median table top of the last
``support_window`` readings.
"""

from __future__ import annotations

import math

import numpy as np

from controllers.model import rpy_to_matrix
from perception import point_visibility
from perception.pose import ObjectModel, estimate_pose, estimate_support

from ...task.grasp_task import StepObservation
from .config import ClassicalConfig, Phase


class TargetTracker:
    """``estimate(obs, phase, log)`` → world 4×4 object pose, or None when the target is lost.

    estimator: a ``perception`` estimator (``update(measurements, t)``), reset by the caller.
    """

    def __init__(self, estimator, cfg: ClassicalConfig):
        self.estimator = estimator
        self.cfg = cfg

    def reset(self, model: ObjectModel) -> None:
        self.model = model
        self.symmetry = model.symmetry
        self.last_estimate = None
        self.measured = None
        """this step's views' mean measured position (3,), None without a valid one"""
        self._scatter: list = []
        self._n_measured = 0
        self._support: list = []
        self._occluded_logged = False
        self._visible_misses = 0

    def estimate(self, obs: StepObservation, phase: Phase, log: list):
        """Fuse this step's pose measurements; the pose, or None when the estimate is lost
        (too old, unless the hand hides it: ``hidden_by_the_hand``)."""
        prior = None
        est = self.last_estimate
        if est is not None and est.valid and est.position is not None:
            prior = (float(est.position[0]), float(est.position[1]), float(est.yaw or 0.0))
        measurements = []
        for name, frame in obs.views.items():
            reading = estimate_support(frame)
            if reading is not None:
                self._support.append(reading.height)
            # the view's own table reading: the view shows the target at its jittered height
            # and the table under it, so a reading of another view or step would tilt the fit
            support = reading.height if reading is not None else (self.support_z() if self._support else None)
            if support is None:
                measurements.append(None)
                continue
            measurements.append(estimate_pose(frame, self.model, support, prior))
        valid = [m.position for m in measurements if m is not None and m.valid]
        self.measured = np.mean(valid, axis=0) if valid else None
        if hasattr(self.estimator, "set_ego"):  # a learned fusion reads the base's motion (odometry)
            self.estimator.set_ego(obs.arm_base_world)
        est = self.estimator.update(measurements, obs.time)
        self.last_estimate = est
        if not est.valid or est.position is None:
            return None
        for m in measurements:
            if m is not None and m.valid:
                self._scatter = (self._scatter + [float(np.linalg.norm(m.position[:2] - est.position[:2]))])[-20:]
                self._n_measured += 1
        if est.age <= self.cfg.max_estimate_age:
            self._occluded_logged, self._visible_misses = False, 0
        elif not self.hidden_by_the_hand(obs, est, phase, log):
            return None
        origin = np.asarray(est.position, float).copy()
        # the object rests on the table: its base is the table top seen around it
        origin[2] = self.support_z()
        T = np.eye(4)
        T[:3, :3] = rpy_to_matrix(0.0, 0.0, float(est.yaw or 0.0))
        T[:3, 3] = origin
        return T

    def hidden_by_the_hand(self, obs: StepObservation, est, phase: Phase, log: list) -> bool:
        """In the final reach, a stale estimate that no camera could see (``occluded_max_age``):
        lost once a view had a clear line of sight to it and no target in it twice running
        (once may be the estimate's error placing the point beside the object)."""
        if phase not in (Phase.PREGRASP, Phase.GRASP) or est.age > self.cfg.occluded_max_age:
            return False
        p = np.asarray(est.position, float)
        seen = any(point_visibility(f, p, margin=self.cfg.occlusion_margin) == "visible"
                   for f in obs.views.values())
        self._visible_misses = self._visible_misses + 1 if seen else 0
        if self._visible_misses >= 2:
            return False
        if not self._occluded_logged:
            self._occluded_logged = True
            log.append(f"{obs.step}: target hidden by the hand in {phase.value}: hold its estimate")
        return True

    def support_z(self) -> float:
        """The object's base height: median of the last ``support_window`` table-top readings."""
        return float(np.median(self._support[-self.cfg.support_window:]))

    def uncertainty(self) -> float:
        """[m] horizontal uncertainty of the fused object position: the scatter (RMS) of the
        last 20 measurements about the estimate over the square root of how many were fused
        (capped at 20, what a static average keeps); 1 m before any measurement."""
        if not self._scatter:
            return 1.0
        rms = math.sqrt(float(np.mean(np.square(self._scatter))))
        return rms / math.sqrt(min(self._n_measured, 20))


def box_model(size) -> ObjectModel:
    """A box of the object's bounding size: the model of an object known only by its size."""
    x, y, z = (0.5 * float(size[0]), 0.5 * float(size[1]), float(size[2]))
    V = np.array([[sx * x, sy * y, h] for h in (0.0, z) for sx in (-1, 1) for sy in (-1, 1)])
    return ObjectModel.from_pieces([V], name="bounding box")
