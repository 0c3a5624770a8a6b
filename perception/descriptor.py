"""Per-view target descriptor and deterministic reliability (paper, "Visual Student").

For each view the paper extracts ``tau = [u / W, v / H, d_bar]`` -- the mask centre in
normalized image coordinates and the normalized mean target depth -- and a reliability
``rho = R(I)`` built from mask area, valid-depth ratio, centre displacement and depth
variation. The paper leaves R open; here it is the product of four terms, each in [0, 1]:

- area          ``r_a = 1 - exp(-n_valid / area_scale)``: a handful of pixels is a weak cue;
                saturates once the target covers a few tens of pixels (``area_scale`` = 16).
- valid depth   ``r_d = n_valid / n_mask``: the fraction of target pixels with usable depth.
- displacement  ``r_c = exp(-(delta / displacement_scale)^2)`` with ``delta`` the distance
                between this centre and the previous valid centre of the same view, in
                normalized image units (1 = image width / height); a sudden jump (occlusion
                cutting the silhouette, a wrong segment) lowers trust. 1 without a previous.
- depth spread  ``r_s = 1 / (1 + (cv / depth_cv_scale)^2)`` with ``cv = std / mean`` of the
                valid target depths; noisy or mixed-surface depth lowers trust.

``rho = r_a * r_d * r_c * r_s`` is deterministic, in [0, 1], and 0 for an invalid view. A view
is *valid* when it has at least ``min_pixels`` valid-depth target pixels and a finite 3-D
point. ``tau`` and the point are zeros/None for an invalid view (never NaN).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from . import _validate as _v
from .errors import InvalidInputError, InvalidTypeError
from .frame import CameraFrame, mask_stats, point_from_stats

__all__ = ["DescriptorConfig", "ReliabilityTerms", "ViewObservation", "describe_view"]


@dataclass(frozen=True)
class DescriptorConfig:
    """Constants of the descriptor and reliability (see the module docstring).

    Attributes:
        near, far: depth normalization range [m]: ``d_bar = clip((mean - near) / (far - near), 0, 1)``.
        area_scale: pixels at which the area term reaches 1 - 1/e.
        displacement_scale: centre jump (normalized image units) at which r_c = 1/e.
        depth_cv_scale: depth coefficient of variation at which r_s = 1/2.
        min_pixels: fewest valid-depth target pixels for a valid view.
        surface_offset: [m] added along the ray when back-projecting (visible surface ->
            object centre); see :func:`~perception.frame.backproject`.
    """

    near: float = 0.05
    far: float = 3.0
    area_scale: float = 16.0
    displacement_scale: float = 0.15
    depth_cv_scale: float = 0.2
    min_pixels: int = 3
    surface_offset: float = 0.0

    def __post_init__(self) -> None:
        near = _v.real("near", self.near, lo=0.0)
        far = _v.real("far", self.far)
        if not far > near:
            raise InvalidInputError(f"far must exceed near, got near={near}, far={far}")
        _v.real("area_scale", self.area_scale, lo=1e-9)
        _v.real("displacement_scale", self.displacement_scale, lo=1e-9)
        _v.real("depth_cv_scale", self.depth_cv_scale, lo=1e-9)
        _v.integer("min_pixels", self.min_pixels, lo=1)
        _v.real("surface_offset", self.surface_offset)


DEFAULT_CONFIG = DescriptorConfig()


class ReliabilityTerms(NamedTuple):
    """The four reliability factors, each in [0, 1]; ``rho`` is their product."""

    area: float = 0.0
    valid_depth: float = 0.0
    displacement: float = 0.0
    depth_variation: float = 0.0


_ZERO_TERMS = ReliabilityTerms()


@dataclass(slots=True, eq=False)
class ViewObservation:
    """What one view says about the target at one step (treat as read-only).

    Attributes:
        view: camera name or id.
        time: capture time [s].
        tau: descriptor ``[u / W, v / H, d_bar]`` (float64, shape (3,); zeros when invalid).
        reliability: rho in [0, 1] (0 when invalid).
        valid: enough valid-depth target pixels and a finite point.
        point: 3-D target point in the world frame [m], or None when invalid. Callers may
            replace it (e.g. with a jittered point) with :meth:`with_point`.
        terms: the reliability factors.
        n_mask, n_valid: target pixels, and those with valid depth.
        centre: (u, v) [px] of the valid-depth target pixels, or None.
        depth_mean, depth_std: over the valid target depths [m] (0 when invalid).
        displacement: centre jump from the previous valid centre [normalized image units].
        covariance: (3, 3) [m²] of ``point`` when the observation comes from a pose fit
            (:func:`~perception.estimators.pose_observation`), else None.
    """

    view: str | int
    time: float
    tau: np.ndarray
    reliability: float
    valid: bool
    point: np.ndarray | None = None
    terms: ReliabilityTerms = _ZERO_TERMS
    n_mask: int = 0
    n_valid: int = 0
    centre: tuple[float, float] | None = None
    depth_mean: float = 0.0
    depth_std: float = 0.0
    displacement: float = 0.0
    covariance: np.ndarray | None = None

    def with_point(self, point) -> "ViewObservation":
        """A copy with another world point (None makes the observation invalid)."""
        import dataclasses

        if point is None:
            return dataclasses.replace(self, point=None, valid=False, reliability=0.0)
        return dataclasses.replace(self, point=_v.point3("point", point))

    @staticmethod
    def missing(view: str | int, time: float = 0.0) -> "ViewObservation":
        """The observation of a view that produced no frame this step."""
        return ViewObservation(view=view, time=float(time), tau=np.zeros(3), reliability=0.0, valid=False)


def describe_view(
    frame: CameraFrame,
    previous: ViewObservation | None = None,
    *,
    config: DescriptorConfig = DEFAULT_CONFIG,
) -> ViewObservation:
    """Descriptor, reliability, validity and world point of one frame.

    Args:
        frame: the (possibly degraded) observation.
        previous: this view's previous observation, for the displacement term; ignored when
            None or invalid.
        config: descriptor constants.

    Returns:
        A :class:`ViewObservation`; per view per step at 96x54 this costs ~10 µs.
    """
    if not isinstance(frame, CameraFrame):
        raise InvalidTypeError(f"frame must be a CameraFrame, got {type(frame).__name__}")
    if previous is not None and not isinstance(previous, ViewObservation):
        raise InvalidTypeError(f"previous must be a ViewObservation or None, got {type(previous).__name__}")
    st = mask_stats(frame)
    if st.n_valid < config.min_pixels:
        return ViewObservation(
            view=frame.view, time=frame.time, tau=np.zeros(3), reliability=0.0, valid=False,
            n_mask=st.n_mask, n_valid=st.n_valid,
        )  # fmt: skip
    point = point_from_stats(frame, st, config.surface_offset)
    if point is None:
        return ViewObservation(
            view=frame.view, time=frame.time, tau=np.zeros(3), reliability=0.0, valid=False,
            n_mask=st.n_mask, n_valid=st.n_valid,
        )  # fmt: skip
    H, W = frame.mask.shape
    cu, cv = st.u / W, st.v / H
    d_bar = min(max((st.depth_mean - config.near) / (config.far - config.near), 0.0), 1.0)
    r_area = 1.0 - math.exp(-st.n_valid / config.area_scale)
    r_valid = st.n_valid / st.n_mask
    delta = 0.0
    if previous is not None and previous.valid:
        delta = math.hypot(cu - float(previous.tau[0]), cv - float(previous.tau[1]))
    r_disp = math.exp(-((delta / config.displacement_scale) ** 2))
    cvar = st.depth_std / st.depth_mean if st.depth_mean > 0 else 0.0
    r_spread = 1.0 / (1.0 + (cvar / config.depth_cv_scale) ** 2)
    rho = r_area * r_valid * r_disp * r_spread
    return ViewObservation(
        view=frame.view,
        time=frame.time,
        tau=np.array([cu, cv, d_bar]),
        reliability=min(max(rho, 0.0), 1.0),
        valid=True,
        point=point,
        terms=ReliabilityTerms(r_area, r_valid, r_disp, r_spread),
        n_mask=st.n_mask,
        n_valid=st.n_valid,
        centre=(st.u, st.v),
        depth_mean=st.depth_mean,
        depth_std=st.depth_std,
        displacement=delta,
    )
