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
