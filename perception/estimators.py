"""Target estimators: raw/hold, EMA, constant-velocity Kalman, THM + recovery (DESIGN §10).

Every estimator has ``reset()`` and ``update(observations, time) -> TargetEstimate``. Per
high-level step it receives one entry per view -- a :class:`~perception.frame.CameraFrame`
(described here with :func:`~perception.descriptor.describe_view`), an already described
:class:`~perception.descriptor.ViewObservation` (e.g. with a jittered point), or None for a
view that produced nothing -- and the capture time [s]. It tracks the target in the **world
frame** (the frames' ``T_world_camera``), where a table-top target is static, so a held
estimate stays right while the cameras move with the robot.

``age`` counts high-level steps (``update`` calls) since the estimate last absorbed a
measurement. ``oracle`` is not here: it needs the simulator's true pose.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np

from . import _validate as _v
from .descriptor import DEFAULT_CONFIG, DescriptorConfig, ViewObservation, describe_view
from .errors import InvalidInputError, InvalidTypeError
from .frame import CameraFrame
from .memory import TargetRecovery
from .pose import PoseMeasurement, symmetry_period

__all__ = [
    "ESTIMATORS",
    "CHI2_3DOF_95",
    "CHI2_3DOF_99",
    "EmaEstimator",
    "Estimator",
    "KalmanEstimator",
    "RawEstimator",
    "TargetEstimate",
    "ThmEstimator",
    "make_estimator",
    "pose_observation",
]

#: χ²₃ quantiles for Mahalanobis gating of a 3-D measurement.
CHI2_3DOF_95 = 7.81
CHI2_3DOF_99 = 11.34


@dataclass(slots=True, eq=False)
class TargetEstimate:
    """The target estimate after one high-level step.

    Attributes:
        position: world point [m] (float64, (3,)), or None before the first measurement.
        confidence: in [0, 1].
        valid: the estimate may be acted upon.
        age: high-level steps since a measurement was last absorbed (0 = this step).
        source: which hypothesis produced it (``"current"``, ``"hold"``, ``"filter"``,
            ``"coast"``, ``"recovery"``, ``"none"``).
        yaw: fused yaw [rad] of the object about the vertical, modulo its symmetry, when
            the estimator was fed :class:`~perception.pose.PoseMeasurement` objects (else None);
            yaw_std: its standard deviation [rad].
    """

    position: np.ndarray | None
    confidence: float
    valid: bool
    age: int
    source: str = ""
    yaw: float | None = None
    yaw_std: float = math.inf


_NO_ESTIMATE = TargetEstimate(position=None, confidence=0.0, valid=False, age=0, source="none")


class Estimator(ABC):
    """Base: turns frames into observations, checks time, counts steps.

    Subclasses implement :meth:`_update` over the list of per-view observations (None for a
    missing view) and :meth:`_reset`.

    Args:
        descriptor: constants for describing frames (see :class:`DescriptorConfig`).
    """

    name = "base"

    def __init__(self, *, descriptor: DescriptorConfig = DEFAULT_CONFIG) -> None:
        if not isinstance(descriptor, DescriptorConfig):
            raise InvalidTypeError(f"descriptor must be a DescriptorConfig, got {type(descriptor).__name__}")
        self.descriptor = descriptor
        self.reset()

    #: whether the caller knows the target to be moving (``set_moving``)
    moving = False

    def set_moving(self, moving: bool) -> None:
        """Say whether the target moves (e.g. a caller's fit of the recent estimates). An
        estimator built with settings for a moving target (``moving_*`` options) uses them
        while this is True; the others ignore it."""
        self.moving = bool(moving)

    def reset(self) -> None:
        """Forget everything (start of an episode)."""
        self.moving = False
        self._previous: dict = {}
        self._time: float | None = None
        self._step = -1
        self._yaw_in: list = []
        self._yaw = YawTrack()
        self._reset()

    #: how pose measurements' yaws are fused: "latest", "ema" or "filter" (see YawTrack)
    yaw_mode = "filter"

    @abstractmethod
    def _reset(self) -> None: ...

    @abstractmethod
    def _update(self, obs: list[ViewObservation], dt: float) -> TargetEstimate: ...

    def observe(self, item, time: float) -> ViewObservation | None:
        """Describe one entry (frame, observation or None)."""
        if item is None:
            return None
        if isinstance(item, PoseMeasurement):
            self._yaw_in.append(item)
            return pose_observation(item)
        if isinstance(item, ViewObservation):
            self._previous[item.view] = item if item.valid else self._previous.get(item.view)
            return item
        if isinstance(item, CameraFrame):
            prev = self._previous.get(item.view)
            o = describe_view(item, prev, config=self.descriptor)
            if o.valid:
                self._previous[item.view] = o
            return o
        raise InvalidTypeError(f"observations must be CameraFrame, ViewObservation or None, got {type(item).__name__}")

    def update(self, observations: Sequence | CameraFrame | ViewObservation | None, time: float) -> TargetEstimate:
        """Absorb one high-level step.

        Args:
            observations: a sequence with one entry per view (CameraFrame, ViewObservation or
                None), or a single entry.
            time: capture time [s]; must not decrease between calls (reset() first).

        Returns:
            A :class:`TargetEstimate` in the world frame.
        """
        time = _v.real("time", time)
        if self._time is not None and time < self._time:
            raise InvalidInputError(f"time must not decrease: got {time} after {self._time}; call reset() first")
        if observations is None or isinstance(observations, (CameraFrame, ViewObservation)):
            observations = [observations]
        elif isinstance(observations, (str, bytes)) or not isinstance(observations, Sequence):
            raise InvalidTypeError(
                f"observations must be a sequence of CameraFrame/ViewObservation/None, got {type(observations).__name__}"
            )
        self._yaw_in: list[PoseMeasurement] = []
        obs = [self.observe(item, time) for item in observations]
        dt = 0.0 if self._time is None else time - self._time
        self._time = time
        self._step += 1
        est = self._update(obs, dt)
        if self._yaw_in or self._yaw.started:
            self._yaw.update([m for m in self._yaw_in if m.valid], self.yaw_mode)
            if self._yaw.started and est.position is not None:
                est.yaw, est.yaw_std = self._yaw.value, self._yaw.std
        return est

    @staticmethod
    def _valid(obs: list[ViewObservation | None]) -> list[ViewObservation]:
        return [o for o in obs if o is not None and o.valid and o.point is not None]


def pose_observation(m: PoseMeasurement) -> ViewObservation:
    """A pose measurement as a view observation of its position: reliability from the fit
    (pixels used, RMS constraint violation, silhouette coverage), so every estimator fuses
    it like a back-projected point; its position covariance rides along as
    ``ViewObservation.covariance`` (the Kalman filter adds it to its R)."""
    if not m.valid or m.position is None:
        return ViewObservation.missing(m.view, m.time)
    cov = None if m.covariance is None else np.asarray(m.covariance)[:3, :3]
    return ViewObservation(view=m.view, time=m.time, tau=np.zeros(3), reliability=pose_reliability(m), valid=True,
                           point=np.asarray(m.position, float), n_mask=m.n_pixels, n_valid=m.n_pixels,
                           covariance=cov)


def pose_reliability(m: PoseMeasurement) -> float:
    """Reliability in [0, 1] of a valid pose measurement: its pixels (as the descriptor's area
    term), its fit (½ at ``POSE_RESIDUAL_SCALE``) and its silhouette coverage."""
    area = 1.0 - math.exp(-m.n_pixels / DEFAULT_CONFIG.area_scale)
    fit = 1.0 / (1.0 + (m.residual / POSE_RESIDUAL_SCALE) ** 2)
    return float(area * fit * (0.5 + 0.5 * min(1.0, max(0.0, m.coverage))))


POSE_RESIDUAL_SCALE = 0.005
"""[m] RMS constraint violation at which a pose measurement's fit term of reliability is ½."""


class YawTrack:
    """Fused yaw of a possibly symmetric object from pose measurements (period-aware).

    Angles are multiplied by ``2π / period`` so that a symmetric model's equivalent yaws
    coincide; each measurement weighs by its reliability over its yaw variance. Modes:
    ``"latest"`` (this step's measurements only, else held), ``"ema"`` (α = ``alpha``),
    ``"filter"`` (a static-target running mean: information adds up, with a small process
    noise ``q`` [rad²] per step so an object that turns is followed).
    """

    def __init__(self, alpha: float = 0.3, q: float = 1e-4, max_std: float = 1.0) -> None:
        self.alpha, self.q, self.max_std = alpha, q, max_std
        self.started = False
        self.value, self.std = 0.0, math.inf
        self._v = np.zeros(2)
        self._info = 0.0

    def update(self, measurements: list, mode: str) -> None:
        if not measurements:
            if self.started and mode == "filter":
                self._info = 1.0 / (1.0 / max(self._info, 1e-12) + self.q)
            return
        period = symmetry_period(measurements[0].symmetry)
        if not period:
            self.started, self.value, self.std = True, 0.0, 0.0
            return
        k = 2 * math.pi / period
        vec, info = np.zeros(2), 0.0
        for m in measurements:
            var = max(float(m.covariance[3, 3]) if m.covariance is not None else 0.1, 1e-4)
            w = pose_reliability(m) / var
            vec += w * np.array([math.cos(k * m.yaw), math.sin(k * m.yaw)])
            info += w
        if info <= 0:
            return
        z = vec / max(np.linalg.norm(vec), 1e-12)
        if not self.started or mode == "latest":
            self._v, self._info = z, info
        elif mode == "ema":
            self._v = self.alpha * z + (1 - self.alpha) * self._v
        else:
            prior = 1.0 / (1.0 / max(self._info, 1e-12) + self.q)
            self._v = (prior * self._v + info * z) / (prior + info)
            self._info = prior + info
        self.started = True
        self.value = math.atan2(self._v[1], self._v[0]) / k
        self.std = min(self.max_std, math.sqrt(1.0 / max(self._info, 1e-12)))


def _fuse(valid: list[ViewObservation], weighting: str) -> tuple[np.ndarray, float]:
    """Mean of the views' points (uniform or reliability-weighted) and the mean reliability."""
    if len(valid) == 1:
        return valid[0].point, valid[0].reliability
    if weighting == "reliability":
        w = np.array([max(o.reliability, 1e-6) for o in valid])
    else:
        w = np.ones(len(valid))
    p = (w[:, None] * np.array([o.point for o in valid])).sum(axis=0) / w.sum()
    return p, float(np.mean([o.reliability for o in valid]))


class _HoldBase(Estimator):
    def __init__(self, *, weighting: str = "uniform", max_age: int | None = None, **kw) -> None:
        if weighting not in ("uniform", "reliability"):
            raise InvalidInputError(f"weighting must be 'uniform' or 'reliability', got {weighting!r}")
        self.weighting = weighting
        self.max_age = None if max_age is None else _v.integer("max_age", max_age, lo=0)
        super().__init__(**kw)

    def _reset(self) -> None:
        self._x: np.ndarray | None = None
        self._conf = 0.0
        self._age = 0

    def _held(self) -> TargetEstimate:
        if self._x is None:
            return _NO_ESTIMATE
        self._age += 1
        valid = self.max_age is None or self._age <= self.max_age
        return TargetEstimate(self._x.copy(), self._conf, valid, self._age, "hold")


class RawEstimator(_HoldBase):
    """The current observation, else the last one held (VBC's raw baseline).

    The current measurement is the mean of the valid views' points (``weighting="uniform"``,
    or ``"reliability"``). Confidence is the views' mean reliability.

    Args:
        weighting: how to average views that are valid at the same step.
        max_age: steps a held value stays valid; None holds forever.
    """

    name = "raw"
    yaw_mode = "latest"

    def _update(self, obs, dt):
        valid = self._valid(obs)
        if not valid:
            return self._held()
        p, c = _fuse(valid, self.weighting)
        self._x, self._conf, self._age = np.array(p, dtype=float), c, 0
        return TargetEstimate(self._x.copy(), c, True, 0, "current")


class EmaEstimator(_HoldBase):
    """Exponential moving average ``x <- alpha z + (1 - alpha) x``, held when nothing arrives.

    The paper's VBC+EMA baseline; ``z`` is the same fused current measurement as ``raw``.

    Args:
        alpha: smoothing factor in (0, 1] (default 0.3).
        moving_alpha: the factor while ``set_moving(True)`` (None: ``alpha``).
        weighting, max_age: as for :class:`RawEstimator`.
    """

    name = "ema"
    yaw_mode = "ema"

    def __init__(self, *, alpha: float = 0.3, moving_alpha: float | None = None, **kw) -> None:
        self.alpha = _v.real("alpha", alpha, lo=1e-6, hi=1.0)
        self.moving_alpha = None if moving_alpha is None else _v.real("moving_alpha", moving_alpha, lo=1e-6, hi=1.0)
        super().__init__(**kw)

    def _update(self, obs, dt):
        valid = self._valid(obs)
        if not valid:
            return self._held()
        z, c = _fuse(valid, self.weighting)
        if self._x is None:
            self._x, self._conf = np.array(z, dtype=float), c
        else:
            a = self.moving_alpha if self.moving and self.moving_alpha is not None else self.alpha
            self._x = a * z + (1.0 - a) * self._x
            self._conf = a * c + (1.0 - a) * self._conf
        self._age = 0
        return TargetEstimate(self._x.copy(), self._conf, True, 0, "filter")


class KalmanEstimator(Estimator):
    """Constant-velocity Kalman filter on the world-frame target position (filterpy).

    State ``[p, v]`` (6); white-noise-acceleration process noise of spectral density
    ``accel_std**2``. The defaults suit a target that is static in the world frame (a
    table-top object, DESIGN §10) but can start moving slowly (lifted); raise
    ``accel_std`` / ``init_vel_std`` for a target that moves on its own. Each valid view is a sequential position update with
    ``R_i = r0**2 I / max(rho_i, rho_floor)``; before an update the residual's squared
    Mahalanobis distance is gated against ``gate`` (χ²₃, default 11.34 = 99 %).

    - No accepted measurement: predict only ("coast"); valid while coasting at most
      ``coast_limit`` steps, then the track is lost (valid False, position kept).
    - A lost (or never started) track is re-initialised at the next measurement, ungated.
    - ``reinit_after`` consecutive steps whose measurements were all rejected by the gate
      re-initialise at the most reliable rejected measurement (the target really moved, or
      the filter diverged).

    Args:
        r0: measurement std [m] of a fully reliable view.
        rho_floor: reliability floor ε in ``R0 / max(rho, ε)``.
        accel_std: process acceleration std [m/s²].
        moving_accel_std: the process acceleration std while ``set_moving(True)`` (None:
            ``accel_std``): a turning table accelerates its target.
        init_vel_std: initial velocity std [m/s]; the initial position covariance is the
            initialising measurement's ``R_i``.
        gate: χ²₃ threshold on the squared Mahalanobis distance (None disables gating).
        coast_limit: K, steps of prediction-only before the track is lost.
        reinit_after: consecutive all-rejected steps before re-initialising.
        confidence_scale: [m]; confidence = s² / (s² + mean positional variance).
    """

    name = "kalman"

    def __init__(
        self,
        *,
        r0: float = 0.03,
        rho_floor: float = 0.05,
        accel_std: float = 0.05,
        moving_accel_std: float | None = None,
        init_vel_std: float = 0.05,
        gate: float | None = CHI2_3DOF_99,
        coast_limit: int = 3,
        reinit_after: int = 3,
        confidence_scale: float = 0.05,
        **kw,
    ) -> None:
        self.r0 = _v.real("r0", r0, lo=1e-9)
        self.rho_floor = _v.real("rho_floor", rho_floor, lo=1e-9, hi=1.0)
        self.accel_std = _v.real("accel_std", accel_std, lo=0.0)
        self.moving_accel_std = None if moving_accel_std is None else _v.real(
            "moving_accel_std", moving_accel_std, lo=0.0)
        self.init_vel_std = _v.real("init_vel_std", init_vel_std, lo=0.0)
        self.gate = None if gate is None else _v.real("gate", gate, lo=0.0)
        self.coast_limit = _v.integer("coast_limit", coast_limit, lo=0)
        self.reinit_after = _v.integer("reinit_after", reinit_after, lo=1)
        self.confidence_scale = _v.real("confidence_scale", confidence_scale, lo=1e-9)
        self._R0 = np.eye(3) * self.r0**2
        self._H = np.hstack([np.eye(3), np.zeros((3, 3))])
        self._FQ_cache: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        super().__init__(**kw)

    def _reset(self) -> None:
        # imported here: filterpy pulls in scipy.stats (~1.5 s), which no other estimator needs
        from filterpy.kalman import KalmanFilter

        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.H = self._H.copy()
        self.kf = kf
        self._started = False
        self._lost = False
        self._coast = 0
        self._rejected_streak = 0
        self.rejected = 0  # total gate rejections this episode (diagnostics)

    def _FQ(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        accel = self.moving_accel_std if self.moving and self.moving_accel_std is not None else self.accel_std
        key = (round(dt, 9), accel)
        fq = self._FQ_cache.get(key)
        if fq is None:
            F = np.eye(6)
            F[:3, 3:] = np.eye(3) * dt
            q = accel**2
            I3 = np.eye(3)
            Q = np.block([[I3 * dt**3 / 3.0, I3 * dt**2 / 2.0], [I3 * dt**2 / 2.0, I3 * dt]]) * q
            fq = (F, Q)
            if len(self._FQ_cache) < 64:
                self._FQ_cache[key] = fq
        return fq

    def _init_at(self, o: ViewObservation) -> None:
        kf = self.kf
        kf.x = np.concatenate([o.point, np.zeros(3)]).reshape(6, 1)
        P = np.zeros((6, 6))
        P[:3, :3] = self._R(o)
        P[3:, 3:] = np.eye(3) * self.init_vel_std**2
        kf.P = P
        self._started, self._lost, self._coast, self._rejected_streak = True, False, 0, 0

    def _R(self, o: ViewObservation) -> np.ndarray:
        R = self._R0 / max(o.reliability, self.rho_floor)
        return R if o.covariance is None else R + o.covariance

    def mahalanobis2(self, z: np.ndarray, R: np.ndarray) -> float:
        """Squared Mahalanobis distance of measurement ``z`` from the current prediction."""
        kf = self.kf
        y = z - kf.x[:3, 0]
        S = kf.P[:3, :3] + R
        return float(y @ np.linalg.solve(S, y))

    def _estimate(self, source: str) -> TargetEstimate:
        kf = self.kf
        pos = kf.x[:3, 0].copy()
        var = float(np.trace(kf.P[:3, :3])) / 3.0
        s2 = self.confidence_scale**2
        valid = not self._lost
        conf = s2 / (s2 + var) if valid else 0.0
        if not np.isfinite(pos).all():  # cannot happen with finite inputs; never hand out NaN
            self._started, self._lost = False, True
            return _NO_ESTIMATE
        return TargetEstimate(pos, conf, valid, self._coast, source)

    def _update(self, obs, dt):
        valid = self._valid(obs)
        if not self._started or self._lost:
            if not valid:
                if not self._started:
                    return _NO_ESTIMATE
                self._coast += 1
                return self._estimate("lost")
            best = max(valid, key=lambda o: o.reliability)
            self._init_at(best)
            rest = [o for o in valid if o is not best]
            for o in rest:
                R = self._R(o)
                if self.gate is None or self.mahalanobis2(o.point, R) <= self.gate:
                    self.kf.update(o.point, R=R)
            return self._estimate("filter")

        kf = self.kf
        if dt > 0.0:
            kf.F, kf.Q = self._FQ(dt)
            kf.predict()
        accepted = 0
        rejected: list[ViewObservation] = []
        for o in valid:
            R = self._R(o)
            if self.gate is not None and self.mahalanobis2(o.point, R) > self.gate:
                rejected.append(o)
                continue
            kf.update(o.point, R=R)
            accepted += 1
        self.rejected += len(rejected)
        if accepted:
            self._coast = 0
            self._rejected_streak = 0
            return self._estimate("filter")
        if rejected:
            self._rejected_streak += 1
            if self._rejected_streak >= self.reinit_after:
                best = max(rejected, key=lambda o: o.reliability)
                self._init_at(best)
                return self._estimate("reinit")
        self._coast += 1
        if self._coast > self.coast_limit:
            self._lost = True
            return self._estimate("lost")
        return self._estimate("coast")


class ThmEstimator(Estimator):
    """Target Hold Memory + recovery over world points (the paper's estimator, B=8, K=3).

    Each view's observations feed its :class:`~perception.memory.TargetHoldMemory`; the
    current, memory and recovery hypotheses are mixed by the normalized gates of
    :class:`~perception.memory.TargetRecovery`; the output is the recovery hypothesis
    (persistent: it stays valid after the hold horizon unless ``max_age`` is set). ``age``
    counts steps since a current view was last valid; ``source`` says whether the current
    views, the memory (within K steps) or the recovery alone carried this step. The full
    :class:`~perception.memory.RecoveryOutput` of the last step is in ``self.last``.

    Args:
        views: view names in order (observations of other views raise).
        capacity, hold, inertia, max_age, velocity_gain: see :class:`~perception.memory.TargetRecovery`.
        moving_inertia: the recovery's inertia while ``set_moving(True)`` (None: ``inertia``):
            a long recursion averages a still target well and trails a moving one.
        moving_velocity_gain: the recovery's ``velocity_gain`` while ``set_moving(True)``
            (None: ``velocity_gain``): the recursion then mixes the new evidence with where
            the previous point has moved on to, not with where it was.
    """

    name = "thm"

    def __init__(
        self,
        *,
        views=("forward", "wrist"),
        capacity: int = 8,
        hold: int = 3,
        inertia: float = 3.0,
        max_age: int | None = None,
        velocity_gain: float = 0.0,
        moving_inertia: float | None = None,
        moving_velocity_gain: float | None = None,
        **kw,
    ) -> None:
        self.recovery = TargetRecovery(views, capacity=capacity, hold=hold, inertia=inertia, max_age=max_age,
                                       velocity_gain=velocity_gain)
        self.inertia = self.recovery.inertia
        self.velocity_gain = self.recovery.velocity_gain
        self.moving_inertia = None if moving_inertia is None else _v.real("moving_inertia", moving_inertia, lo=0.0)
        self.moving_velocity_gain = (None if moving_velocity_gain is None
                                     else _v.real("moving_velocity_gain", moving_velocity_gain, lo=0.0))
        self.last = None
        super().__init__(**kw)

    def _reset(self) -> None:
        self.recovery.reset()
        self.last = None
        self._since_current = 0

    def _update(self, obs, dt):
        moving = self.moving and self.moving_inertia is not None
        self.recovery.inertia = self.moving_inertia if moving else self.inertia
        gain = self.moving_velocity_gain if self.moving and self.moving_velocity_gain is not None else self.velocity_gain
        if gain != self.recovery.velocity_gain:
            self.recovery.velocity_gain = gain
            if gain == 0.0:
                self.recovery.velocity[:] = 0.0  # a target seen still again: no velocity left over
        out = self.recovery.update([o for o in obs if o is not None], self._step)
        self.last = out
        rec = out.recovery
        if rec.point is None:
            return _NO_ESTIMATE
        if out.current.valid:
            source = "current"
            self._since_current = 0
        else:
            self._since_current += 1
            source = "memory" if out.memory.valid else "recovery"
        return TargetEstimate(rec.point.copy(), float(rec.confidence), bool(rec.valid), self._since_current, source)


#: Registry of estimator names -> classes (``oracle`` lives with the simulator).
ESTIMATORS: Mapping[str, Callable[..., Estimator]] = {
    "raw": RawEstimator,
    "ema": EmaEstimator,
    "kalman": KalmanEstimator,
    "thm": ThmEstimator,
}


#: Estimators whose backend is not installed: name -> how to install it (a backend's module
#: registers itself in ESTIMATORS when it imports, else here).
MISSING_BACKENDS: dict[str, str] = {}


def make_estimator(name: str, **options) -> Estimator:
    """Build the estimator registered as ``name`` with keyword ``options``.

    Raises:
        InvalidInputError: unknown name (the message lists :data:`ESTIMATORS`).
        TypeError: an option the estimator does not take (Python names it).
    """
    if not isinstance(name, str):
        raise InvalidTypeError(f"estimator name must be a string, got {name!r}")
    try:
        cls = ESTIMATORS[name.lower()]
    except KeyError:
        if name.lower() in MISSING_BACKENDS:
            raise InvalidInputError(f"estimator {name!r} needs a backend that is not installed: "
                                    f"{MISSING_BACKENDS[name.lower()]}") from None
        raise InvalidInputError(
            f"unknown estimator {name!r}; choose one of {sorted(ESTIMATORS)} ('oracle' is provided by the simulator)"
        ) from None
    return cls(**options)
