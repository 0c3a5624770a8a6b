"""Pose error of an estimator policy's object pose, per episode (DESIGN §6).

The benchmark measures the error of the object pose a policy *commits to* at the start of
its final advance (position [mm]; yaw [deg] modulo the object's symmetry about its
vertical), and the mean position error of its estimate over the approach before that.
``PoseErrorTracker`` does the bookkeeping of one episode, step by step, from what a policy
may expose (all optional, read with ``getattr``):

- ``pose_estimate``: the world 4×4 object pose it currently believes, or ``None`` (before it
  has seen the target; always ``None`` for the oracle, which reads the truth);
- ``committed_pose``: the world 4×4 object pose at the start of its latest final advance, or
  ``None``;
- ``commits``: how many final advances it has started;
- ``symmetry``: ``"none"``, ``"180"``, ``"90"`` or ``"free"`` (``perception.pose.SYMMETRIES``).

A policy that never reports a ``pose_estimate`` is no estimator (learned policies, the
oracle): it records no pose error, whatever else it exposes. The episode's values
(``POSE_FIELDS``) are stored as top-level keys of its ``episodes.jsonl`` record, ``null``
where not measured; records written before they existed lack them, which reads the same.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

POSE_FIELDS = ("pose_err_mm", "yaw_err_deg", "pose_err_approach_mm", "commits")
"""Per-episode pose-error keys of an episode record (each may be ``None``):

- ``pose_err_mm``, ``yaw_err_deg``: error of ``committed_pose`` against the true object pose
  at the step ``commits`` first reached 1 (the first final advance);
- ``pose_err_approach_mm``: mean position error of ``pose_estimate`` over the steps before
  that (those where the policy had an estimate);
- ``commits``: final advances started in the episode (``None``: the policy does not count them).
"""


def _pose(value) -> np.ndarray | None:
    if value is None:
        return None
    T = np.asarray(value, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return None
    return T


class PoseErrorTracker:
    """Pose errors of one episode. Call ``observe(policy, T_true)`` after each
    ``policy.act(obs)`` with ``T_true = obs.object_pose_world`` (the truth of the observation
    the policy acted on); ``result()`` gives the ``POSE_FIELDS`` dict."""

    def __init__(self) -> None:
        self._approach: list[float] = []
        self._estimated = False  # the policy reported a pose estimate at some step
        self._commit: tuple[float, float] | None = None
        self._committed = False  # commits has reached 1
        self._commits: int | None = None

    def observe(self, policy: Any, T_true) -> None:
        from perception.pose import pose_error  # noqa: PLC0415 - perception loads on first use

        est = _pose(getattr(policy, "pose_estimate", None))
        commits = getattr(policy, "commits", None)
        if commits is not None:
            self._commits = int(commits)
        if est is not None:
            self._estimated = True
        truth = np.asarray(T_true, dtype=float)
        if self._committed:
            return
        if commits is not None and int(commits) >= 1:
            self._committed = True
            committed = _pose(getattr(policy, "committed_pose", None))
            if committed is not None and self._estimated:
                mm, deg = pose_error(committed, truth, getattr(policy, "symmetry", None) or "none")
                if math.isfinite(mm) and math.isfinite(deg):
                    self._commit = (mm, deg)
            return
        if est is not None:
            mm, _ = pose_error(est, truth, "free")
            if math.isfinite(mm):
                self._approach.append(mm)

    def result(self) -> dict[str, float | int | None]:
        mm, deg = self._commit if self._commit is not None else (None, None)
        return {
            "pose_err_mm": mm,
            "yaw_err_deg": deg,
            "pose_err_approach_mm": float(np.mean(self._approach)) if self._approach else None,
            "commits": self._commits,
        }


class OneShotTracker:
    """Whether an episode stays one-shot (DQ-Net's OSSR, DESIGN §6): once the end-effector has
    come within ``near`` [m] of the object, going farther than ``far`` [m] from it again
    makes the episode not one-shot."""

    def __init__(self, near: float = 0.3, far: float = 0.5) -> None:
        if not 0 < near < far:
            raise ValueError(f"need 0 < near < far, got near={near}, far={far}")
        self.near, self.far = near, far
        self.reached = False
        self.backed_off = False

    def observe(self, ee_world, object_world) -> None:
        """One step's end-effector and object positions (world, [m])."""
        d = float(np.linalg.norm(np.asarray(ee_world, float)[:3] - np.asarray(object_world, float)[:3]))
        if d <= self.near:
            self.reached = True
        elif self.reached and d > self.far:
            self.backed_off = True

    def one_shot(self, success: bool) -> bool:
        """A success without backing off."""
        return bool(success) and not self.backed_off
