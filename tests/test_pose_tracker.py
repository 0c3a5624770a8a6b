"""``devigrasp.bench.pose.PoseErrorTracker``: the per-step pose-error bookkeeping of an episode,
on hand-made poses and a stand-in policy (the attributes an estimator policy may expose)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from devigrasp.bench.pose import POSE_FIELDS, PoseErrorTracker


def pose(x=0.0, y=0.0, z=0.8, yaw_deg=0.0) -> np.ndarray:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = (x, y, z)
    return T


def policy(estimate=None, committed=None, commits=0, symmetry="none"):
    return SimpleNamespace(pose_estimate=estimate, committed_pose=committed, commits=commits, symmetry=symmetry)


def run(steps):
    """steps: (policy state after act, true pose of the observation it acted on)."""
    tracker = PoseErrorTracker()
    for p, truth in steps:
        tracker.observe(p, truth)
    out = tracker.result()
    assert tuple(out) == POSE_FIELDS
    return out


def test_approach_mean_and_committed_error_of_a_180_symmetric_box():
    truth = pose(0.5, 0.0, yaw_deg=10.0)
    committed = pose(0.503, 0.004, yaw_deg=10.0 + 179.0)  # 5 mm off; 179° is 1° off modulo a half turn
    out = run([
        (policy(), truth),                                              # not seen yet: no estimate
        (policy(estimate=pose(0.52, 0.0, yaw_deg=40.0)), truth),          # 20 mm
        (policy(estimate=pose(0.5, 0.04)), truth),                         # 40 mm
        (policy(estimate=committed, committed=committed, commits=1, symmetry="180"), truth),
        (policy(estimate=pose(0.9), committed=pose(0.9), commits=1, symmetry="180"), truth),  # after: ignored
        (policy(estimate=pose(0.9), committed=pose(0.9), commits=2, symmetry="180"), truth),  # a retry
    ])
    assert out["pose_err_approach_mm"] == pytest.approx(30.0)   # (20 + 40) / 2, the commit step left out
    assert out["pose_err_mm"] == pytest.approx(5.0)
    assert out["yaw_err_deg"] == pytest.approx(1.0)
    assert out["commits"] == 2


def test_the_truth_of_the_commit_step_counts():
    # the object moves; the committed pose is compared with the truth of the step it was committed at
    est = pose(0.5)
    out = run([(policy(estimate=est), pose(0.49)),
               (policy(estimate=est, committed=est, commits=1), pose(0.5, yaw_deg=-30.0)),
               (policy(estimate=est, committed=est, commits=1), pose(0.7))])
    assert out["pose_err_approach_mm"] == pytest.approx(10.0)
    assert out["pose_err_mm"] == pytest.approx(0.0, abs=1e-9) and out["yaw_err_deg"] == pytest.approx(30.0)


def test_symmetries():
    truth = pose(yaw_deg=0.0)
    for symmetry, yaw, expected in (("none", 179.0, 179.0), ("none", 181.0, 179.0), ("90", 89.0, 1.0),
                                    ("180", 90.0, 90.0), ("free", 123.0, 0.0)):
        est = pose(yaw_deg=yaw)
        out = run([(policy(estimate=est, committed=est, commits=1, symmetry=symmetry), truth)])
        assert out["yaw_err_deg"] == pytest.approx(expected), symmetry
        assert out["pose_err_mm"] == pytest.approx(0.0, abs=1e-9)
        assert out["pose_err_approach_mm"] is None            # committed at once: no approach step


def test_no_commit_gives_no_committed_error():
    out = run([(policy(estimate=pose(0.51)), pose(0.5)), (policy(estimate=pose(0.53)), pose(0.5))])
    assert out["pose_err_mm"] is None and out["yaw_err_deg"] is None
    assert out["pose_err_approach_mm"] == pytest.approx(20.0) and out["commits"] == 0


def test_policies_without_an_estimate_record_nothing():
    learned = SimpleNamespace()  # exposes none of the attributes
    assert run([(learned, pose())] * 3) == dict.fromkeys(POSE_FIELDS)
    # the oracle reads the truth: no estimate, so its commit is no estimator's pose error
    oracle = policy(estimate=None, committed=pose(0.5), commits=1)
    assert run([(policy(), pose(0.5)), (oracle, pose(0.5))]) == {**dict.fromkeys(POSE_FIELDS), "commits": 1}


def test_missing_or_bad_values_are_skipped():
    bad = np.full((4, 4), np.nan)
    # a commit without a committed pose, and a NaN estimate: nothing measured but the count
    out = run([(policy(estimate=bad), pose()), (policy(estimate=pose(0.01), commits=1), pose())])
    assert out == {**dict.fromkeys(POSE_FIELDS), "commits": 1}
    # no symmetry attribute: "none"
    p = SimpleNamespace(pose_estimate=pose(yaw_deg=170.0), committed_pose=pose(yaw_deg=170.0), commits=1)
    assert run([(p, pose(yaw_deg=-10.0))])["yaw_err_deg"] == pytest.approx(180.0)


# ------------------------------------------------------------------------------ one-shot (OSSR)
def _trace(distances):
    from devigrasp.bench.pose import OneShotTracker

    t = OneShotTracker()
    for d in distances:
        t.observe([d, 0.0, 0.5], [0.0, 0.0, 0.5])
    return t


def test_a_hand_that_never_leaves_after_reaching_is_one_shot():
    t = _trace([1.5, 1.0, 0.6, 0.29, 0.1, 0.05, 0.4, 0.49, 0.2])  # came near, stayed within 0.5 m
    assert t.reached and not t.backed_off
    assert t.one_shot(True) and not t.one_shot(False)


def test_backing_off_past_half_a_metre_after_reaching_is_not_one_shot():
    t = _trace([1.5, 0.3, 0.2, 0.51, 0.1])  # 0.3 counts as reached; 0.51 is a back-off
    assert t.backed_off and not t.one_shot(True)


def test_far_before_ever_reaching_does_not_count():
    t = _trace([2.0, 0.8, 0.6, 0.9, 0.31, 0.6])  # never within 0.3 m
    assert not t.reached and not t.backed_off and t.one_shot(True)


def test_ossr_counts_one_shot_successes_among_all_episodes():
    from devigrasp.bench.metrics import aggregate

    recs = [{"success": True, "steps": 90, "one_shot": True, "as_l1": 0.1},
            {"success": True, "steps": 120, "one_shot": False, "as_l1": 0.1},
            {"success": False, "steps": 150, "one_shot": False, "as_l1": 0.1},
            {"success": False, "steps": 0, "error": True, "as_l1": None}]
    assert aggregate(recs)["OSSR"] == 25.0
    assert aggregate([{"success": True, "steps": 90, "as_l1": 0.1}])["OSSR"] is None  # an old record


def test_a_failed_episode_cannot_be_recorded_one_shot():
    from devigrasp.bench.spec import EpisodeResult

    with pytest.raises(ValueError, match="one-shot"):
        EpisodeResult(success=False, steps=10, failure_reason="timeout", one_shot=True)
