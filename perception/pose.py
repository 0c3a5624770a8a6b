"""Pose of a known rigid object resting on a plane, from segmented depth (DESIGN §10).

A robot that knows *which* object it looks at (its mesh) can do better than the centre of
the visible surface: :func:`estimate_pose` fits the model's silhouette to the target masks
of one or several calibrated views, uses the depth where it agrees with the model, and lets
a support plane (the table top seen around the object) fix the height, roll and pitch. What
is left to fit is ``(x, y, yaw)`` of an upright object.
The fit itself (pixel rays as hinge constraints on the placed model, solved by least
squares) is in ``pose_fit``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from . import _validate as _v
from .errors import InvalidInputError, InvalidTypeError
from .frame import CameraFrame
from .object_model import SYMMETRIES, ObjectModel, PoseError, pose_error, symmetry_period
from .pose_fit import (
    _GOOD_FIT,
    _GOOD_PRIOR_FIT,
    _coverage,
    _depth_centre,
    _depth_is_clean,
    _Fit,
    _start_centre,
    _view_constraints,
    _wrap,
)
from .support import _MIN_PIXELS, SupportPlane, estimate_support

__all__ = [
    "SYMMETRIES",
    "ObjectModel",
    "PoseError",
    "PoseMeasurement",
    "SupportPlane",
    "estimate_pose",
    "estimate_support",
    "pose_error",
    "symmetry_period",
]

# ----------------------------------------------------------------------------- measurement


@dataclass(frozen=True, eq=False)
class PoseMeasurement:
    """One pose measurement of a known object (treat as read-only).

    Attributes:
        position: world position [m] of the object frame's origin (its base), (3,) float64.
        yaw: [rad] about the world vertical, in [-period/2, period/2) of the model's
            symmetry (0 for a model free about the vertical).
        covariance: (4, 4) over (x, y, z, yaw) [m², rad²].
        residual: RMS of the fit's constraint violations [m] (0: every ray agrees).
        coverage: fraction of the model's expected silhouette that the masks show, in [0, 1].
        valid: the fit converged on enough pixels; False measurements carry no pose.
        n_pixels: target pixels used.
        view: the view name (or ``"fused"`` for several frames), time: capture time [s].
        symmetry: the model's symmetry.
        reason: why the measurement is invalid ("" when valid).
    """

    position: np.ndarray | None
    yaw: float
    covariance: np.ndarray | None
    residual: float
    coverage: float
    valid: bool
    n_pixels: int = 0
    view: str | int = ""
    time: float = 0.0
    symmetry: str = "none"
    reason: str = ""

    def pose(self) -> np.ndarray:
        """4×4 world pose of the object frame (upright, at ``position``, turned by ``yaw``)."""
        if not self.valid:
            raise PoseError(f"an invalid measurement has no pose ({self.reason})")
        T = np.eye(4)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:3, 3] = self.position
        return T

    def with_position(self, position) -> "PoseMeasurement":
        """A copy at another position (e.g. with the localisation jitter of DESIGN §5)."""
        import dataclasses

        if position is None:
            return dataclasses.replace(self, position=None, valid=False, reason="position removed")
        return dataclasses.replace(self, position=_v.point3("position", position))

    @staticmethod
    def invalid(reason: str, view="", time: float = 0.0, symmetry: str = "none", n_pixels: int = 0):
        return PoseMeasurement(None, 0.0, None, float("inf"), 0.0, False, n_pixels, view, time, symmetry, reason)


def estimate_pose(frames, model: ObjectModel, support: SupportPlane | float | None = None,
                  prior=None, *, use_depth: str = "auto") -> PoseMeasurement:
    """Pose of ``model``, resting upright on ``support``, from one or several views.

    Args:
        frames: a :class:`~perception.frame.CameraFrame` or a sequence of them (calibrated
            views of the same instant; their masks are the target's pixels).
        model: the object's :class:`ObjectModel`.
        support: the plane it rests on (:class:`SupportPlane` or its height [m]); None: read
            from the frames (:func:`estimate_support`).
        prior: a previous pose to start from: a :class:`PoseMeasurement`, a 4×4 pose or
            ``(x, y, yaw)``; None: a search over yaws from the masks' centre.
        use_depth: ``"auto"`` (a view's target depth joins the fit when it is clean),
            ``"always"`` or ``"never"``.

    Returns:
        A :class:`PoseMeasurement`; ``valid`` is False (with ``reason``) when no frame has
        at least 4 target pixels, no support plane is known, or the fit fails. It never
        raises on what a camera sees; it raises a :class:`~perception.errors.PerceptionError`
        on bad arguments.
    """
    frames = [frames] if isinstance(frames, CameraFrame) else frames
    if isinstance(frames, (str, bytes)) or not isinstance(frames, Sequence):
        raise InvalidTypeError(f"frames must be a CameraFrame or a sequence of them, got {type(frames).__name__}")
    frames = list(frames)
    for f in frames:
        if not isinstance(f, CameraFrame):
            raise InvalidTypeError(f"frames must be CameraFrames, got {type(f).__name__}")
    if not isinstance(model, ObjectModel):
        raise InvalidTypeError(f"model must be an ObjectModel, got {type(model).__name__}")
    if use_depth not in ("auto", "always", "never"):
        raise InvalidInputError(f"use_depth must be 'auto', 'always' or 'never', got {use_depth!r}")
    view = frames[0].view if len(frames) == 1 else "fused"
    time = max((f.time for f in frames), default=0.0)
    sym = model.symmetry
    period = model.period
    seen = [f for f in frames if np.count_nonzero(f.mask) >= _MIN_PIXELS]
    n_pix = int(sum(np.count_nonzero(f.mask) for f in seen))
    if not seen:
        return PoseMeasurement.invalid(f"no view has {_MIN_PIXELS} target pixels", view, time, sym, n_pix)
    if support is None:
        support = estimate_support(seen)
        if support is None:
            return PoseMeasurement.invalid("no support plane seen around the target", view, time, sym, n_pix)
    elif not isinstance(support, SupportPlane):
        support = SupportPlane(_v.real("support", support))
    z0 = support.height

    x_prior = None
    if prior is not None:
        if isinstance(prior, PoseMeasurement):
            x_prior = None if not prior.valid else (prior.position[0], prior.position[1], prior.yaw)
        else:
            try:
                pa = np.asarray(prior, float)
            except (TypeError, ValueError):
                raise InvalidTypeError(
                    f"prior must be a PoseMeasurement, a 4x4 pose or (x, y, yaw) of reals, got {prior!r}") from None
            if pa.shape == (4, 4):
                x_prior = (pa[0, 3], pa[1, 3], math.atan2(pa[1, 0], pa[0, 0]))
            elif pa.shape == (3,):
                x_prior = tuple(pa)
            else:
                raise InvalidInputError(f"prior must be a PoseMeasurement, a 4x4 pose or (x, y, yaw), got shape {pa.shape}")
            if not np.isfinite(x_prior).all():
                raise InvalidInputError("prior must be finite")
    clean = {id(f): (use_depth == "always") or (use_depth == "auto" and _depth_is_clean(f)) for f in seen}

    def build(c):
        parts, offset = [], 0
        for f in seen:
            p = _view_constraints(f, model, z0, c, offset, clean[id(f)])
            if p is None:
                continue
            offset += p.n_rays
            parts.append(p)
        fit = _Fit(parts, model, period == 0.0) if parts else None
        return fit if fit is not None and fit.starts.size >= _MIN_PIXELS else None

    def fit_from(c, yaws):
        """Solve from each of ``yaws`` at centre ``c`` (a start's cost says little: an
        elongated footprint's flip scores well until a few steps are taken); (x, rms, fit)."""
        fit = build(c)
        if fit is None:
            return None
        cand = [np.array([c[0], c[1], y]) for y in yaws]
        screened = []
        for x0 in cand:
            sub = fit.pruned(x0)
            # many starts: a few steps each, then the two best to the end
            x, cost = sub.solve(x0, iters=3 if len(cand) > 2 else 10)
            screened.append((cost, x, sub, x0))
        screened.sort(key=lambda e: e[0])
        best = None
        for cost, x, sub, x0 in screened[:2]:
            if len(cand) > 2:
                x, cost = sub.solve(x)
            if best is None or cost < best[1]:
                best = (x, cost, sub, x0)
        x, cost, fit, x0 = best
        if np.hypot(*(x[:2] - x0[:2])) > 0.025:
            # the fit left the neighbourhood its samples were kept for: once more around it
            fit2 = build(x[:2])
            if fit2 is not None:
                fit = fit2.pruned(x)
                x, cost = fit.solve(x)
        return x, math.sqrt(cost / max(1, fit.n_terms)), fit

    full = period or 2 * math.pi
    n_yaw = {"none": 8, "180": 4, "90": 2, "free": 1}[sym]
    grid = [i * full / n_yaw for i in range(n_yaw)]
    depth_c = _depth_centre(seen, model, z0)
    any_clean = any(clean.values())

    def plausible(r) -> bool:
        """A fit agrees with the target's depth: within the model's reach of the clean depth's
        centre, or within 40 % of the median range of noisy depth (a level ray's crossing
        with the support plane can put a far view's fit metres away along the ray)."""
        if r is None or depth_c is None:
            return r is not None
        far = float(np.hypot(*(r[0][:2] - depth_c)))
        if any_clean:
            return far < model.radius + 0.03
        cam = seen[0].T_world_camera[:3, 3]
        rng = float(np.hypot(*(depth_c - cam[:2])))
        return far < max(0.1, 0.4 * rng)

    result = None
    if x_prior is not None:
        result = fit_from(np.array(x_prior[:2], float), [x_prior[2]])
        if result is not None and result[1] > _GOOD_PRIOR_FIT and sym in ("none", "180"):
            # the end-for-end flip of an elongated footprint is the usual wrong minimum
            flip = fit_from(np.array(x_prior[:2], float), [x_prior[2] + 0.5 * full])
            if flip is not None and flip[1] < result[1]:
                result = flip
        if result is not None and not plausible(result):
            result = None
    if result is None or result[1] > (_GOOD_FIT if x_prior is None else 2 * _GOOD_PRIOR_FIT):
        # no prior, or it led nowhere good: start from where the masks' depth and rays put it
        centres = (depth_c, _start_centre(seen, model, z0)) if any_clean else (_start_centre(seen, model, z0), depth_c)
        for c in centres:
            if c is None:
                continue
            r = fit_from(c, grid)
            if r is None or not plausible(r):
                continue
            if result is None or r[1] < result[1]:
                result = r
            if result[1] <= _GOOD_FIT:
                break
    if result is None:
        return PoseMeasurement.invalid("too few target rays cross the object's height", view, time, sym, n_pix)
    x, residual, fit = result
    if not np.isfinite(x).all():
        return PoseMeasurement.invalid("the fit diverged", view, time, sym, n_pix)
    info = fit.information(x)
    cov = np.zeros((4, 4))
    try:
        dims = 2 if period == 0.0 else 3
        cov3 = np.linalg.inv(info[:dims, :dims] + np.eye(dims) * 1e-2)
    except np.linalg.LinAlgError:
        cov3 = np.eye(3) * 1.0
    cov[:2, :2] = cov3[:2, :2]
    if period != 0.0:
        cov[3, 3] = cov3[2, 2]
        cov[:2, 3] = cov[3, :2] = cov3[:2, 2]
    else:
        cov[3, 3] = 0.0
    cov[2, 2] = support.spread ** 2 + 1e-6
    yaw = _wrap(float(x[2]), period)
    position = np.array([x[0], x[1], z0])
    T = np.eye(4)
    T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    T[:3, 3] = position
    coverage = _coverage(seen, model, T)
    return PoseMeasurement(position, yaw, cov, residual, coverage, True, n_pix, view, time, sym)
