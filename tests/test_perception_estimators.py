"""Estimators: registry, hand-checked raw/EMA, Kalman coasting/gating/re-initialisation,
world-frame holding while cameras move, and the evaluation targets."""

from __future__ import annotations

import numpy as np
import pytest

from perception import (
    ESTIMATORS,
    DescriptorConfig,
    InvalidInputError,
    KalmanEstimator,
    ViewObservation,
    make_estimator,
)
from perception.evaluate import EvalConfig, evaluate
from perception.synthetic import BALL_SURFACE_OFFSET, BallScene


def obs(point, view="forward", rho=0.8):
    return ViewObservation(view=view, time=0.0, tau=np.array([0.5, 0.5, 0.3]), reliability=rho, valid=True,
                           point=np.asarray(point, float))  # fmt: skip


def test_registry():
    assert {"raw", "ema", "kalman", "thm"} <= set(ESTIMATORS)
    with pytest.raises(InvalidInputError, match="kalman"):
        make_estimator("oracle")
    with pytest.raises(TypeError, match="bogus"):
        make_estimator("ema", bogus=1)
    est = make_estimator("raw")
    r = est.update([None, None], 0.0)
    assert r.position is None and not r.valid


def test_raw_holds_and_ema_matches_hand_values():
    raw = make_estimator("raw")
    assert np.allclose(raw.update([obs([1, 0, 0]), obs([3, 0, 0], "wrist")], 0.0).position, [2, 0, 0])
    r = raw.update([None], 0.16)
    assert r.valid and r.age == 1 and np.allclose(r.position, [2, 0, 0])
    ema = make_estimator("ema", alpha=0.5)
    ema.update([obs([0, 0, 0])], 0.0)
    ema.update([obs([1, 0, 0])], 0.16)
    r = ema.update([obs([1, 0, 0])], 0.32)
    assert r.position[0] == pytest.approx(0.75)
    r = ema.update([], 0.48)
    assert r.position[0] == pytest.approx(0.75) and r.age == 1
    with pytest.raises(InvalidInputError, match="decrease"):
        ema.update([], 0.1)
    ema.reset()
    assert ema.update([], 0.0).position is None


def test_kalman_coasts_at_most_K_then_reinitialises():
    kf = make_estimator("kalman", coast_limit=3)
    p = np.array([1.0, 0.2, 0.5])
    for k in range(10):
        r = kf.update([obs(p)], 0.16 * k)
    assert r.valid and np.linalg.norm(r.position - p) < 1e-3
    for j in range(1, 6):
        r = kf.update([None, None], 0.16 * (9 + j))
        assert r.age == j and r.valid == (j <= 3)
        assert np.linalg.norm(r.position - p) < 0.01  # prediction of a static target
    new = p + [0.5, 0, 0]
    r = kf.update([obs(new)], 0.16 * 15)  # lost track: re-initialised ungated
    assert r.valid and r.age == 0 and np.allclose(r.position, new)


def test_kalman_gates_outliers_and_reinitialises_after_repeated_rejections():
    kf = KalmanEstimator(reinit_after=3)
    p = np.array([1.0, 0.0, 0.5])
    rng = np.random.default_rng(0)
    for k in range(20):
        kf.update([obs(p + rng.normal(0, 0.01, 3))], 0.16 * k)
    before = kf.kf.x[:3, 0].copy()
    r = kf.update([obs(p + [0.8, 0, 0])], 0.16 * 20)  # one wild outlier: gated
    assert kf.rejected == 1 and r.source == "coast"
    assert np.linalg.norm(r.position - before) < 0.005
    assert kf.mahalanobis2(p + [0.8, 0, 0], kf._R(obs(p))) > 11.34
    # the target really moved: on the 3rd consecutive all-rejected step (counting the
    # outlier's) the filter re-initialises at the measurement
    moved = p + [0.6, 0, 0]
    srcs = [kf.update([obs(moved)], 0.16 * (21 + j)).source for j in range(2)]
    assert srcs == ["coast", "reinit"] and kf.rejected == 3
    r = kf.update([obs(moved)], 0.16 * 24)
    assert r.valid and np.linalg.norm(r.position - moved) < 0.01


def test_kalman_noise_scales_with_reliability():
    kf = KalmanEstimator(r0=0.03, rho_floor=0.05)
    np.testing.assert_allclose(kf._R(obs([0, 0, 0], rho=0.5)), np.eye(3) * 0.03**2 / 0.5)
    np.testing.assert_allclose(kf._R(obs([0, 0, 0], rho=0.0)), np.eye(3) * 0.03**2 / 0.05)
    # a reliable view pulls the fused estimate towards itself
    kf.update([obs([0, 0, 0], rho=1.0), obs([0.05, 0, 0], "wrist", rho=0.1)], 0.0)
    assert kf.kf.x[0, 0] < 0.01


@pytest.mark.parametrize("name", ["raw", "ema", "kalman", "thm"])
def test_world_frame_hold_while_cameras_move(name):
    # Scenario: both cameras keep moving during a 3-step dropout of both views; a world-
    # frame estimate must stay on the ball (within 5 mm) throughout.
    scene = BallScene(seed=2)
    desc = DescriptorConfig(surface_offset=BALL_SURFACE_OFFSET * scene.radius)
    est = make_estimator(name, descriptor=desc)
    for k in range(40):
        frames = scene.frames(k) if not 30 <= k < 33 else [None, None]
        r = est.update(frames, k * scene.dt)
        if k >= 5:
            assert r.valid, k
            assert np.linalg.norm(r.position - scene.target) < 0.005, (k, r)
        if 30 <= k < 33:
            assert r.age == k - 29


def test_thm_stays_valid_through_long_dropouts_and_reports_age():
    thm = make_estimator("thm")
    thm.update([obs([1, 0, 0])], 0.0)
    for k in range(1, 10):
        r = thm.update([None, None], 0.16 * k)
        assert r.valid and r.age == k
        assert r.source == ("memory" if k <= 3 else "recovery")
    assert thm.last.recovery.valid and not thm.last.memory.valid


def test_evaluation_meets_targets():
    # Offline evaluation (few episodes for speed): at "difficult" thm and kalman cut raw's
    # RMSE by >= 30 %; at "hard" they stay valid >= 99 % of steps.
    res = evaluate(EvalConfig(episodes=4, steps=100, levels=["difficult", "hard"]))
    rows = {(r["estimator"], r["level"]): r for r in res["rows"]}
    for name in ("thm", "kalman"):
        assert rows[(name, "difficult")]["rmse_m"] <= 0.7 * rows[("raw", "difficult")]["rmse_m"]
        assert rows[(name, "hard")]["valid_frac"] >= 0.99
    for r in res["rows"]:
        assert np.isfinite(r["rmse_m"]) and 0 <= r["valid_frac"] <= 1


@pytest.mark.parametrize("name, still, moving", [
    ("ema", {"alpha": 0.3}, {"moving_alpha": 0.6}),
    ("kalman", {"accel_std": 0.002}, {"moving_accel_std": 0.3}),
    ("thm", {"inertia": 30.0}, {"moving_inertia": 3.0}),
])
def test_told_the_target_moves_an_estimator_with_moving_settings_trails_it_less(name, still, moving):
    """A target at 0.1 m/s (6.25 Hz steps) seen without noise: the estimator with its
    moving-target settings, once told (``set_moving``), trails it less than without; not told,
    it is the same estimator."""
    def lag(told: bool, **options) -> float:
        est = make_estimator(name, **options)
        for k in range(60):
            est.set_moving(told)
            p = np.array([1.5, 0.016 * k, 0.7])
            r = est.update([obs(p), obs(p, "wrist")], 0.16 * k)
        return float(np.linalg.norm(r.position - p))

    plain, agile = lag(True, **still), lag(True, **still, **moving)
    assert agile < 0.5 * plain, (plain, agile)
    assert lag(False, **still, **moving) == pytest.approx(lag(False, **still), abs=1e-12)
    est = make_estimator(name, **still, **moving)
    est.set_moving(True)
    est.reset()
    assert est.moving is False


def test_thm_velocity_while_moving_removes_the_lag_the_inertia_leaves():
    """THM's recursion with the moving inertia alone trails a 0.1 m/s target by a few steps'
    travel; with ``moving_velocity_gain`` it mixes the evidence with where the previous point
    has moved on to, and the lag falls below a third (what is left is the hold memory's own
    trail). Not told the target moves, the gain does
    nothing; told it stopped, no velocity is left over."""
    def run(told: bool, steps: int = 60, **options):
        est = make_estimator("thm", inertia=30.0, moving_inertia=3.0, **options)
        for k in range(steps):
            est.set_moving(told)
            p = np.array([1.5, 0.016 * k, 0.7])
            r = est.update([obs(p), obs(p, "wrist")], 0.16 * k)
        return est, float(np.linalg.norm(r.position - p))

    _, inertia_only = run(True)
    est, with_velocity = run(True, moving_velocity_gain=0.3)
    assert inertia_only > 0.02, inertia_only  # ~3 steps of 1.6 cm
    assert with_velocity < 0.3 * inertia_only, (inertia_only, with_velocity)
    assert float(np.linalg.norm(est.recovery.velocity)) == pytest.approx(0.016, rel=0.05)
    assert run(False, moving_velocity_gain=0.3)[1] == pytest.approx(run(False)[1], abs=1e-12)
    est.set_moving(False)
    est.update([obs([1.5, 1.0, 0.7])], 0.16 * 60)
    assert not est.recovery.velocity.any()
    with pytest.raises(InvalidInputError, match="moving_velocity_gain"):
        make_estimator("thm", moving_velocity_gain=-1.0)
