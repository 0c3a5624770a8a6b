"""Target Hold Memory (THM) and the persistent recovery descriptor (paper, "Visual Student").

Per view, :class:`TargetHoldMemory` keeps the last ``capacity`` (B = 8) *valid* observations.
When the current observation is missing it retrieves the most recent valid one whose age
does not exceed the hold horizon ``hold`` (K = 3 high-level steps); past K it reports nothing
-- the short-term fallback is bounded by K. It also maintains the memory descriptor: the
average of the buffered observations inside the horizon, weighted by ``rho * freshness``,
with freshness ``f(a) = 1 - a / (K + 1)`` for an observation of age ``a`` steps.

:class:`TargetRecovery` fuses the views into the three hypotheses of the paper:

- current:  ``tau_cur = sum_v rho_v tau_v / (sum_v rho_v + eps)`` over valid views;
  confidence ``c_cur = sum_v rho_v^2 / (sum_v rho_v + eps)`` (the reliability-weighted
  mean reliability); invalid when no view is valid (its gate is then 0).
- memory:   the per-view memory descriptors weighted by their confidence ``c_v``
  (= the per-view weighted mean of ``rho * f``); age = the freshest view's age.
- recovery: ``tau_rec_t = l_cur tau_cur + l_mem tau_mem + l_rec tau_rec_{t-1}`` with the
  normalized gates ``l_i = g_i / sum_j g_j`` and

      g_cur = c_cur                        (current reliability; 0 if no valid view)
      g_mem = c_mem * f(a_mem)             (memory validity and freshness; 0 past K)
      g_rec = inertia * c_rec * phi(a_rec) (previous recovery, its freshness
                                            phi(a) = 1 / (1 + a / K), a = steps since
                                            current or memory evidence last arrived)

  When every gate is 0 the previous recovery is kept unchanged (it persists past K). The
  recovery confidence is the same gated mix of the hypotheses' confidences, times
  ``phi(a_rec)`` -- it fades while no evidence arrives but the hypothesis stays available.
  ``inertia`` > 0 sets how strongly the recursion smooths (1 = plain gated average).

A moving target (``velocity_gain`` > 0): the recovery's world point also carries a velocity
[m/step], an alpha-beta tracker on the recursion. The previous recovery enters the mix
where that velocity has carried it, each step's correction of the point feeds the velocity
by ``velocity_gain``, and a recovery held without evidence moves on at it. A long recursion
then follows a target that moves instead of lagging behind it; with the default 0 it is the
paper's recursion unchanged.

Every hypothesis carries its descriptor ``tau`` and, where the views supplied them, a world
point (the same gates apply), so the 3-D ``thm`` estimator and a learned policy share it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from . import _validate as _v
from .descriptor import ViewObservation
from .errors import InvalidInputError, InvalidTypeError

__all__ = ["Hypothesis", "RecoveryOutput", "TargetHoldMemory", "TargetRecovery", "freshness"]

EPS = 1e-6


def freshness(age: int, hold: int) -> float:
    """``1 - age / (hold + 1)`` for 0 <= age <= hold, else 0."""
    if age < 0 or age > hold:
        return 0.0
    return 1.0 - age / (hold + 1.0)


@dataclass(slots=True, eq=False)
class Hypothesis:
    """A target hypothesis: descriptor, optional world point, confidence, validity and age.

    Attributes:
        tau: descriptor (3,) -- zeros when the hypothesis has never been valid.
        point: world point [m] (3,) or None.
        confidence: in [0, 1].
        valid: usable now.
        age: high-level steps since its newest evidence (0 = this step).
        freshness: freshness factor used by the gates, in [0, 1].
    """

    tau: np.ndarray
    point: np.ndarray | None
    confidence: float
    valid: bool
    age: int
    freshness: float = 0.0


_NONE3 = np.zeros(3)


def _empty(age: int = 0) -> Hypothesis:
    return Hypothesis(tau=_NONE3.copy(), point=None, confidence=0.0, valid=False, age=age)


class TargetHoldMemory:
    """Per-view buffer of recent valid observations with a bounded hold horizon.

    Args:
        capacity: B, observations kept (>= 1; paper: 8).
        hold: K, the largest age [high-level steps] at which a held observation is used
            (>= 0; paper: 3). Entries older than K stay in the buffer (for inspection) but
            are never used.
    """

    def __init__(self, capacity: int = 8, hold: int = 3) -> None:
        self.capacity = _v.integer("capacity", capacity, lo=1)
        self.hold = _v.integer("hold", hold, lo=0)
        self._buf: deque[tuple] = deque(maxlen=self.capacity)  # (step, obs, rho, tau, point)
        self._step: int | None = None

    def reset(self) -> None:
        self._buf.clear()
        self._step = None

    def __len__(self) -> int:
        return len(self._buf)

    def update(self, obs: ViewObservation | None, step: int) -> Hypothesis:
        """Store ``obs`` if valid, then return this view's memory hypothesis at ``step``.

        Args:
            obs: this step's observation of the view, or None when the view gave nothing.
            step: high-level step index; must not decrease between calls.

        Returns:
            The memory :class:`Hypothesis`: valid while the newest stored observation is at
            most ``hold`` steps old; ``tau``/``point`` are the rho * freshness weighted means
            over the stored observations inside the horizon.
        """
        if type(step) is not int:
            step = _v.integer("step", step)
        if self._step is not None and step < self._step:
            raise InvalidInputError(f"step must not decrease: got {step} after {self._step}; call reset() first")
        if obs is not None:
            if not isinstance(obs, ViewObservation):
                raise InvalidTypeError(f"obs must be a ViewObservation or None, got {type(obs).__name__}")
            if obs.valid:
                if self._buf and self._buf[-1][0] == step:
                    self._buf.pop()  # one observation per view per step: the latest wins
                pt = None if obs.point is None else obs.point.tolist()
                self._buf.append((step, obs, obs.reliability, obs.tau.tolist(), pt))
        self._step = step
        return self.hypothesis(step)

    @property
    def entries(self) -> list[tuple[int, ViewObservation]]:
        """``(step, observation)`` pairs, oldest first."""
        return [(e[0], e[1]) for e in self._buf]

    def held(self, step: int) -> tuple[ViewObservation | None, int]:
        """The most recent stored observation no older than ``hold``, and its age (or None, -1)."""
        if self._buf:
            e = self._buf[-1]
            age = step - e[0]
            if 0 <= age <= self.hold:
                return e[1], age
        return None, -1

    def hypothesis(self, step: int) -> Hypothesis:
        """The memory hypothesis at ``step`` without storing anything."""
        if not self._buf:
            return _empty()
        newest_age = step - self._buf[-1][0]
        if newest_age > self.hold:
            return _empty(newest_age)
        k1 = 1.0 / (self.hold + 1.0)
        wsum = w2sum = pw = 0.0
        t0 = t1 = t2 = p0 = p1 = p2 = 0.0
        for s, _, rel, tau, pt in self._buf:
            a = step - s
            if a > self.hold:
                continue
            w = rel * (1.0 - a * k1)
            if w <= 0.0:
                w = EPS
            wsum += w
            w2sum += w * w
            t0 += w * tau[0]
            t1 += w * tau[1]
            t2 += w * tau[2]
            if pt is not None:
                p0 += w * pt[0]
                p1 += w * pt[1]
                p2 += w * pt[2]
                pw += w
        inv = 1.0 / wsum
        return Hypothesis(
            tau=np.array((t0 * inv, t1 * inv, t2 * inv)),
            point=np.array((p0 / pw, p1 / pw, p2 / pw)) if pw > 0 else None,
            confidence=min(w2sum * inv, 1.0),
            valid=True,
            age=newest_age,
            freshness=1.0 - newest_age * k1,
        )


@dataclass(frozen=True, eq=False)
class RecoveryOutput:
    """The three hypotheses at one step and the gates that mixed them.

    Attributes:
        current, memory, recovery: :class:`Hypothesis` each.
        gates: ``(l_cur, l_mem, l_rec)``, summing to 1 (or all 0 before any evidence).
    """

    current: Hypothesis
    memory: Hypothesis
    recovery: Hypothesis
    gates: tuple[float, float, float]


class TargetRecovery:
    """THM per view plus the current/memory/recovery hypotheses (see the module docstring).

    Args:
        views: the view names/ids, in a fixed order (default forward and wrist).
        capacity: B per view (paper: 8).
        hold: K [steps] (paper: 3).
        inertia: weight multiplier of the previous recovery in its gate (> 0).
        max_age: steps without evidence after which the recovery turns invalid; None (the
            paper's persistent descriptor) keeps it valid forever once initialised.
        velocity_gain: gain (>= 0) of the recovery point's velocity on each step's correction;
            0 (the paper) keeps no velocity.
        min_speed: [m/step] below it the velocity is not applied (0.004: 2.5 cm/s at 6.25 Hz).
    """

    def __init__(
        self,
        views=("forward", "wrist"),
        *,
        capacity: int = 8,
        hold: int = 3,
        inertia: float = 3.0,
        max_age: int | None = None,
        velocity_gain: float = 0.0,
        min_speed: float = 0.004,
    ) -> None:
        self.views = tuple(views)
        if not self.views:
            raise InvalidInputError("views must name at least one view")
        self.hold = _v.integer("hold", hold, lo=0)
        self.inertia = _v.real("inertia", inertia, lo=0.0)
        self.max_age = None if max_age is None else _v.integer("max_age", max_age, lo=0)
        self.velocity_gain = _v.real("velocity_gain", velocity_gain, lo=0.0)
        self.min_speed = _v.real("min_speed", min_speed, lo=0.0)
        self.memories = {v: TargetHoldMemory(capacity, self.hold) for v in self.views}
        self.reset()

    def reset(self) -> None:
        for m in self.memories.values():
            m.reset()
        self._rec_tau: np.ndarray | None = None
        self._rec_point: np.ndarray | None = None
        self._rec_conf = 0.0
        self._rec_step = 0  # step of the last current/memory evidence
        self.velocity = np.zeros(3)
        """[m/step] of the recovery's world point (stays 0 without ``velocity_gain``)"""

    def _phi(self, age: int) -> float:
        return 1.0 / (1.0 + age / max(self.hold, 1))

    def update(self, observations, step: int) -> RecoveryOutput:
        """Advance one high-level step.

        Args:
            observations: mapping view -> :class:`ViewObservation` (or None), or a sequence
                of observations (each carries its ``view``); views not given count as missing.
            step: high-level step index (non-decreasing).
        """
        if isinstance(observations, dict):
            by_view = observations
        else:
            by_view = {}
            for o in observations:
                if o is None:
                    continue
                if not isinstance(o, ViewObservation):
                    raise InvalidTypeError(f"observations must be ViewObservation or None, got {type(o).__name__}")
                by_view[o.view] = o
        unknown = [v for v in by_view if v not in self.memories]
        if unknown:
            raise InvalidInputError(f"unknown views {unknown}; this recovery tracks {list(self.views)}")

        # Current hypothesis: reliability-weighted summary of the valid views.
        rs = 0.0
        r2 = 0.0
        tau_c = np.zeros(3)
        pt_c = np.zeros(3)
        pw = 0.0
        mems = []
        for v in self.views:
            o = by_view.get(v)
            if o is not None and o.valid:
                r = o.reliability
                rs += r
                r2 += r * r
                tau_c += r * o.tau
                if o.point is not None:
                    pt_c += r * o.point
                    pw += r
            mems.append(self.memories[v].update(o, step))
        if rs > 0.0:
            cur = Hypothesis(
                tau=tau_c / (rs + EPS), point=pt_c / pw if pw > 0 else None,
                confidence=min(r2 / (rs + EPS), 1.0), valid=True, age=0, freshness=1.0,
            )  # fmt: skip
        elif any(by_view.get(v) is not None and by_view[v].valid for v in self.views):
            # valid views with rho == 0: usable but with no weight of their own
            vs = [by_view[v] for v in self.views if by_view.get(v) is not None and by_view[v].valid]
            pts = [o.point for o in vs if o.point is not None]
            cur = Hypothesis(
                tau=np.mean([o.tau for o in vs], axis=0), point=np.mean(pts, axis=0) if pts else None,
                confidence=0.0, valid=True, age=0, freshness=1.0,
            )  # fmt: skip
        else:
            cur = _empty()

        # Memory hypothesis: the views' memory descriptors weighted by their confidence.
        ms = 0.0
        m2 = 0.0
        tau_m = np.zeros(3)
        pt_m = np.zeros(3)
        mpw = 0.0
        age_m = None
        for h in mems:
            if not h.valid:
                continue
            w = max(h.confidence, EPS)
            ms += w
            m2 += w * w
            tau_m += w * h.tau
            if h.point is not None:
                pt_m += w * h.point
                mpw += w
            age_m = h.age if age_m is None else min(age_m, h.age)
        if ms > 0.0:
            mem = Hypothesis(
                tau=tau_m / ms, point=pt_m / mpw if mpw > 0 else None, confidence=min(m2 / ms, 1.0),
                valid=True, age=age_m, freshness=freshness(age_m, self.hold),
            )  # fmt: skip
        else:
            mem = _empty(min((h.age for h in mems), default=0))

        # Recovery: gated recursion over current, memory and the previous recovery.
        g_cur = cur.confidence if cur.valid else 0.0
        g_mem = mem.confidence * mem.freshness if mem.valid else 0.0
        if cur.valid and g_cur == 0.0 and g_mem == 0.0:
            g_cur = EPS  # a valid but zero-reliability view still beats nothing
        initialised = self._rec_tau is not None
        fresh_evidence = g_cur > 0.0 or g_mem > 0.0
        if initialised and fresh_evidence:
            # previous recovery, faded by the steps since its last evidence (0 when steady)
            g_rec = self.inertia * self._rec_conf * self._phi(max(step - self._rec_step - 1, 0))
        elif initialised:
            g_rec = 1.0
        else:
            g_rec = 0.0
        total = g_cur + g_mem + g_rec
        if total <= 0.0:
            gates = (0.0, 0.0, 0.0)
            rec = _empty()
            return RecoveryOutput(cur, mem, rec, gates)
        l_cur, l_mem, l_rec = g_cur / total, g_mem / total, g_rec / total
        if fresh_evidence:
            tau = l_cur * cur.tau + l_mem * mem.tau
            conf = l_cur * cur.confidence + l_mem * mem.confidence
            if l_rec > 0.0:
                tau = tau + l_rec * self._rec_tau
                conf += l_rec * self._rec_conf
            self._rec_tau = tau
            self._rec_conf = min(conf, 1.0)
            steps = step - self._rec_step
            ahead = None
            if self._rec_point is not None and self.velocity_gain > 0.0:
                ahead = self._rec_point + self.moving_velocity * steps  # where the target has moved on to
            point = self._mix_points(cur, mem, l_cur, l_mem, l_rec, previous=ahead)
            if ahead is not None and point is not None and steps > 0:
                self.velocity = self.velocity + self.velocity_gain * (point - ahead) / steps
            self._rec_point = point
            self._rec_step = step
        age = step - self._rec_step
        valid = self.max_age is None or age <= self.max_age
        point = None if self._rec_point is None else self._rec_point + self.moving_velocity * age
        rec = Hypothesis(
            tau=self._rec_tau.copy(),
            point=point,
            confidence=self._rec_conf * self._phi(age),
            valid=valid,
            age=age,
            freshness=self._phi(age),
        )
        return RecoveryOutput(cur, mem, rec, (l_cur, l_mem, l_rec))

    @property
    def moving_velocity(self) -> np.ndarray:
        """``velocity`` where it is above ``min_speed`` [m/step], else zero: a still target's
        velocity estimate wanders with the noise, and would carry the recovery off."""
        if float(np.linalg.norm(self.velocity)) > self.min_speed:
            return self.velocity
        return np.zeros(3)

    def _mix_points(self, cur: Hypothesis, mem: Hypothesis, l_cur: float, l_mem: float, l_rec: float,
                    previous: np.ndarray | None = None):
        """Apply the gates to the world points, renormalising over the terms that have one
        (``previous``: the previous recovery's point, by default where it was)."""
        acc = np.zeros(3)
        w = 0.0
        prev = self._rec_point if previous is None else previous
        for lam, p in ((l_cur, cur.point), (l_mem, mem.point), (l_rec, prev)):
            if lam > 0.0 and p is not None:
                acc += lam * p
                w += lam
        if w <= 0.0:
            return prev
        return acc / w
