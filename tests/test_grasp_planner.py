"""The grasp planner's search: it solves the IK from the best score down and stops at the first
candidate that reaches; that must be the candidate a scan of every candidate would pick."""

from types import SimpleNamespace
import zlib

import numpy as np
import pytest

from devigrasp.grasps import grasps_for
from devigrasp.policies.classical.config import ClassicalConfig
from devigrasp.policies.classical.geometry import equivalent_yaws, pose
from devigrasp.policies.classical.planning import GraspPlanner
from devigrasp.sim.objects import resolve_object
from devigrasp.task.grasp_task import object_model


def _planner(name: str, uncertainty, reachable: float):
    """A planner on a shipped grasp set whose IK reaches a pseudo-random share of the goals
    (decided by the goal pose alone, as the real IK's answer is)."""
    spec = resolve_object(name)
    planner = GraspPlanner(ClassicalConfig(), ik=None, uncertainty=uncertainty)
    planner.reset(grasps_for(spec), np.asarray(spec.size, float), None, spec.category, object_model(spec).symmetry)
    calls = []

    def reach(T_goal, q0):
        calls.append(1)
        h = zlib.crc32(np.round(np.asarray(T_goal), 9).tobytes()) / 2**32
        return None if h > reachable else np.full(6, h)

    planner.reach = reach
    return planner, calls


def _obs():
    return SimpleNamespace(arm_base_world=pose((0.0, 0.0, 0.55), (0.0, 0.0, 0.1)),
                           ee_pose_arm_base=pose((0.3, 0.0, 0.2), (0.0, 1.2, 0.0)),
                           ee_goal=np.array([0.3, 0.0, 0.2, 0.0, 1.2, 0.0]))


@pytest.mark.parametrize("name, uncertainty", [("box_tea_120", lambda: 0.01), ("mug_classic_090", None),
                                               ("bottle_water_250", lambda: 0.004)])
@pytest.mark.parametrize("reachable", [0.15, 0.6])
def test_the_plan_is_the_best_scored_candidate_that_reaches(name, uncertainty, reachable):
    planner, calls = _planner(name, uncertainty, reachable)
    obs, T_obj = _obs(), pose((0.55, 0.05, 0.75), (0.0, 0.0, 0.4))
    planner.excluded = {(3, 0.0), (5, 0.0)}
    plan = planner.plan(obs, T_obj)
    n_search = len(calls)
    # the scan: every candidate on its own (``only``), the best score, the first of equal ones
    yaws = [0.0] if uncertainty is None else equivalent_yaws(planner.symmetry)
    each = [planner.plan(obs, T_obj, only=(i, y)) for y in yaws for i in range(len(planner.grasps.widths))
            if (i, y) not in planner.excluded]
    reached = [p for p in each if p is not None]
    assert reached, "the pseudo-random IK should reach some candidate"
    best = max(reached, key=lambda p: p[0])  # max keeps the first of equal scores
    assert plan is not None
    assert plan[4:6] == best[4:6] and plan[0] == best[0]
    np.testing.assert_array_equal(plan[1], best[1])
    np.testing.assert_array_equal(plan[2], best[2])
    assert n_search < len(calls) - n_search  # the search solved fewer than the scan


def test_no_plan_when_nothing_reaches():
    planner, _ = _planner("box_tea_120", lambda: 0.01, reachable=-1.0)
    assert planner.plan(_obs(), pose((0.55, 0.05, 0.75), (0.0, 0.0, 0.4))) is None
