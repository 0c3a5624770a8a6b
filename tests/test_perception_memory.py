"""Target Hold Memory holds for at most K steps, then the recovery descriptor takes over."""

from __future__ import annotations

import numpy as np
import pytest

from perception import InvalidInputError, TargetHoldMemory, TargetRecovery, ViewObservation


def obs(view="forward", tau=(0.5, 0.5, 0.3), point=(1.0, 0.0, 0.5), rho=0.8, t=0.0):
    return ViewObservation(view=view, time=t, tau=np.array(tau, float), reliability=rho, valid=True,
                           point=np.array(point, float))  # fmt: skip


def test_hold_at_most_K_steps():
    mem = TargetHoldMemory(capacity=8, hold=3)
    h = mem.update(obs(), 0)
    assert h.valid and h.age == 0 and h.freshness == 1.0
    for k in (1, 2, 3):
        h = mem.update(None, k)
        assert h.valid and h.age == k
        assert h.freshness == pytest.approx(1 - k / 4)
        held, age = mem.held(k)
        assert held is not None and age == k
        np.testing.assert_allclose(h.point, [1.0, 0.0, 0.5])
    h = mem.update(None, 4)
    assert not h.valid and h.point is None and h.confidence == 0.0
    assert mem.held(4) == (None, -1)
    # invalid observations are not stored
    mem.update(ViewObservation.missing("forward"), 5)
    assert not mem.update(None, 5).valid


def test_capacity_and_weighting():
    mem = TargetHoldMemory(capacity=3, hold=3)
    for k in range(6):
        mem.update(obs(point=(float(k), 0, 0), rho=1.0), k)
    assert len(mem) == 3 and [s for s, _ in mem.entries] == [3, 4, 5]
    h = mem.hypothesis(5)
    # weights rho * (1 - age / 4): ages 2, 1, 0 -> 0.5, 0.75, 1.0
    w = np.array([0.5, 0.75, 1.0])
    assert h.point[0] == pytest.approx((w * [3, 4, 5]).sum() / w.sum())
    assert h.confidence == pytest.approx((w**2).sum() / w.sum())
    with pytest.raises(InvalidInputError, match="decrease"):
        mem.update(None, 4)


def test_recovery_hands_over_after_K_and_persists():
    rec = TargetRecovery(("forward", "wrist"), hold=3)
    for k in range(5):
        out = rec.update([obs("forward"), obs("wrist", point=(1.0, 0.02, 0.5))], k)
    assert out.current.valid and out.memory.valid and out.recovery.valid
    assert sum(out.gates) == pytest.approx(1.0)
    np.testing.assert_allclose(out.recovery.point, [1.0, 0.01, 0.5], atol=1e-9)
    conf = []
    for k in range(5, 15):
        out = rec.update([None, None], k)
        assert not out.current.valid and out.gates[0] == 0.0  # current gate is zero
        age = k - 4
        assert out.memory.valid == (age <= 3)  # THM: at most K steps
        assert out.recovery.valid  # recovery persists past K
        np.testing.assert_allclose(out.recovery.point, [1.0, 0.01, 0.5], atol=1e-9)
        conf.append(out.recovery.confidence)
    assert out.gates == (0.0, 0.0, 1.0)
    assert all(b < a for a, b in zip(conf[3:], conf[4:]))  # confidence fades once memory is gone
    # fresh evidence elsewhere pulls the recovery there quickly after a long gap
    for k in range(15, 18):
        out = rec.update([obs("forward", point=(1.2, 0.0, 0.5))], k)
    assert out.recovery.point[0] > 1.15


def test_recovery_max_age_and_unknown_view():
    rec = TargetRecovery(("forward",), max_age=2)
    rec.update([obs()], 0)
    assert rec.update([], 5).recovery.valid is False
    with pytest.raises(InvalidInputError, match="unknown views"):
        rec.update([obs("rear")], 6)


def test_recovery_gates_follow_reliability():
    rec = TargetRecovery(("forward", "wrist"))
    out = rec.update([obs("forward", point=(1, 0, 0), rho=0.9), obs("wrist", point=(0, 0, 0), rho=0.1)], 0)
    # current summary weighted by reliability: (0.9 * 1 + 0.1 * 0) / (1.0 + eps)
    assert out.current.point[0] == pytest.approx(0.9, abs=1e-5)
    assert out.current.confidence == pytest.approx(0.82, abs=1e-5)


def _track(gain: float, speed: float, steps: int = 150, seed: int = 0, drop: float = 0.35):
    """Median horizontal error [m] of a 30-inertia recovery on a target moving at ``speed``
    [m/s] (6.25 Hz steps), seen by two views with 4 cm jitter and 35 % dropped views."""
    rng = np.random.default_rng(seed)
    rec = TargetRecovery(("forward", "wrist"), inertia=30.0, velocity_gain=gain)
    errors = []
    for k in range(steps):
        truth = np.array([1.5, speed * 0.16 * k, 0.7])
        views = [ViewObservation(view=v, time=0.16 * k, tau=np.array([0.5, 0.5, 1.0]), reliability=0.8,
                                 valid=True, point=truth + np.clip(rng.standard_normal(3) * 0.04, -0.07, 0.07))
                 for v in ("forward", "wrist") if rng.random() >= drop]
        out = rec.update(views, k)
        if k >= 30:
            errors.append(np.linalg.norm((out.recovery.point - truth)[:2]))
    return float(np.median(errors))


def test_a_recovery_with_velocity_follows_a_moving_target_and_still_holds_a_still_one():
    moving = [(_track(0.0, 0.1, seed=s), _track(0.05, 0.1, seed=s)) for s in range(3)]
    assert all(plain > 0.15 and tracked < 0.03 for plain, tracked in moving), moving  # lag 0.2 m → cm
    still = [(_track(0.0, 0.0, seed=s), _track(0.05, 0.0, seed=s)) for s in range(3)]
    assert all(tracked < plain + 0.004 for plain, tracked in still), still


def test_a_held_recovery_moves_on_at_its_velocity_and_a_plain_one_stays():
    for gain in (0.0, 0.05):
        rec = TargetRecovery(("forward",), inertia=1.0, velocity_gain=gain)
        for k in range(80):
            p = np.array([1.0, 0.01 * k, 0.5])
            rec.update([ViewObservation(view="forward", time=k, tau=np.zeros(3), reliability=1.0, valid=True,
                                        point=p)], k)
        # past the hold horizon (K = 3) the memory has nothing: the recovery alone carries on
        last = rec.update([], 85).recovery.point
        later = rec.update([], 90).recovery.point
        if gain:
            np.testing.assert_allclose(later - last, [0.0, 0.05, 0.0], atol=2e-3)
        else:
            np.testing.assert_array_equal(later, last)
