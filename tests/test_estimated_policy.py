"""The teacher on a classical estimator's object pose (``devigrasp.policies.estimated``):
what it passes to the teacher, when it holds the estimate, who drives before a first estimate,
and the bench's names for it."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from devigrasp.bench.checkpoints import default_checkpoint
from devigrasp.bench.runner import BenchConfig
from devigrasp.bench.spec import BenchConfigError, check_policy, is_learned
from devigrasp.policies.estimated import EstimatedPosePolicy


class Inner:
    """A stand-in teacher: records what it was shown; ``engaged`` is set by the test."""

    def __init__(self):
        self.seen, self.log, self.engaged, self.hold_open = [], [], False, False

    def reset(self, obs, grasps, object_size, com=None):
        self.seen = []

    def act(self, obs):
        self.seen.append((obs.object_pose_world.copy(), obs.table_height))
        self.shown = obs
        return np.full(9, 0.5)


class Estimator:
    """A stand-in for the classical policy: its estimate is whatever the test puts there."""

    def __init__(self):
        self.object_world, self.log = None, []
        self.cfg = SimpleNamespace(replan_distance=0.03)

    def reset(self, *a, **k):
        pass

    def act(self, obs):
        return np.full(9, -0.25)


def _pose(x, z=0.4):
    T = np.eye(4)
    T[:3, 3] = [x, 0.0, z]
    return T


@pytest.fixture
def policy():
    p = EstimatedPosePolicy(Inner(), "thm")
    p.estimator = Estimator()
    p.reset(SimpleNamespace(), None, (0.1, 0.1, 0.1))
    return p


def _obs():
    return SimpleNamespace(object_pose_world=_pose(9.0, 9.0), table_height=9.0, table_front_x=1.2, step=0)


def test_the_classical_policy_drives_until_a_first_estimate(policy):
    a = policy.act(_obs())
    assert np.all(a == -0.25) and policy.inner.seen == [] and policy.classical_steps == 1
    assert "1 steps before a first estimate" in policy.log[-1]


def test_the_teacher_sees_the_estimate_not_the_true_pose(policy):
    policy.estimator.object_world = _pose(0.8, 0.42)
    obs = _obs()
    a = policy.act(obs)
    T, table = policy.inner.seen[-1]
    assert np.all(a == 0.5) and np.allclose(T, _pose(0.8, 0.42)) and table == pytest.approx(0.42)
    assert obs.object_pose_world[0, 3] == 9.0  # the caller's observation is not changed
    assert np.isnan(policy.inner.shown.table_front_x)  # the privileged table face is withheld


def test_the_estimate_is_held_while_the_teacher_is_engaged(policy):
    est = policy.estimator
    est.object_world = _pose(0.80)
    policy.act(_obs())
    est.object_world = _pose(0.81)            # free: followed
    policy.act(_obs())
    assert policy.inner.seen[-1][0][0, 3] == pytest.approx(0.81)
    policy.inner.engaged = True
    est.object_world = _pose(0.83)            # 2 cm: held
    policy.act(_obs())
    assert policy.inner.seen[-1][0][0, 3] == pytest.approx(0.81)
    est.object_world = _pose(0.85)            # 4 cm > replan_distance: followed
    policy.act(_obs())
    assert policy.inner.seen[-1][0][0, 3] == pytest.approx(0.85)
    policy.inner.engaged = False
    est.object_world = _pose(0.86)
    policy.act(_obs())
    assert policy.inner.seen[-1][0][0, 3] == pytest.approx(0.86)


@pytest.mark.parametrize("free_arm, expected", [
    ("inner", ["inner", "inner", "inner", "inner"]),
    ("estimator", ["estimator", "estimator", "inner", "estimator"]),
    ("approach", ["estimator", "estimator", "inner", "inner"]),
])
def test_free_arm_says_who_moves_the_hand_while_the_gate_is_shut(policy, free_arm, expected):
    # StudentConfig.free_arm: the first six values (the hand's goal) from the estimator's command
    # while the inner policy is not engaged; base and gripper (the last three) stay the inner's
    policy.inner.free_arm = free_arm
    policy.estimator.object_world = _pose(0.8)
    who = []
    for engaged in (False, False, True, False):   # the gate opens at the third step, shuts again
        policy.inner.engaged = engaged
        u = policy.act(_obs())
        assert np.all(u[6:] == 0.5)
        who.append("inner" if np.all(u[:6] == 0.5) else "estimator" if np.all(u[:6] == -0.25) else "mixed")
    assert who == expected
    policy.reset(SimpleNamespace(), None, (0.1, 0.1, 0.1))   # a new episode: not engaged yet
    policy.inner.engaged = False
    assert np.all(policy.act(_obs())[:6] == (0.5 if free_arm == "inner" else -0.25))


def test_the_wrapper_opens_the_jaws_rule_and_rejects_unknown_estimators():
    assert EstimatedPosePolicy(Inner(), "kalman").inner.hold_open
    with pytest.raises(ValueError, match="valid: raw, ema, kalman, thm"):
        EstimatedPosePolicy(Inner(), "oracle")


def test_bench_names_and_default_checkpoint():
    assert is_learned("teacher-thm") and is_learned("teacher-raw")
    assert not is_learned("teacher-oracle") and not is_learned("teacher-vision")
    with pytest.raises(BenchConfigError, match="teacher-<estimator>"):
        check_policy("teacher-vision")
    assert default_checkpoint("teacher-thm") == default_checkpoint("teacher")
    if default_checkpoint("teacher") is not None:
        cfg = BenchConfig(policies="teacher-thm", levels="difficult", episode_fn="bench_fakes:fake_episode")
        assert cfg.checkpoints == {"teacher-thm": str(default_checkpoint("teacher").resolve())}


def test_the_bench_s_names_agree_with_the_policies_estimators():
    """``bench.spec`` holds the estimator names without importing the simulator; they must be
    the classical policy's and the estimated-pose wrapper's own, so a new estimator is added to
    both or the bench names a policy it cannot build."""
    from devigrasp.bench import spec
    from devigrasp.policies import estimated
    from devigrasp.policies.classical import CLASSICAL_ESTIMATORS

    assert spec.CLASSICAL_POLICIES == CLASSICAL_ESTIMATORS
    assert spec.ESTIMATED_TEACHER_ESTIMATORS == estimated.ESTIMATED_TEACHER_ESTIMATORS
