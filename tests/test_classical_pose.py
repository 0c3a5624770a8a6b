"""The classical policy's object pose comes from model fits of the degraded views: in a real
episode its estimate converges on the true pose, and what it commits to is what the
benchmark scores."""

from __future__ import annotations

import math

import numpy as np
import pytest

from devigrasp.bench.episode import get_task
from devigrasp.grasps import grasps_for
from devigrasp.policies.classical import ClassicalGraspPolicy, Phase
from devigrasp.policies.classical.geometry import equivalent_yaws
from devigrasp.policies.classical.target import box_model
from devigrasp.sim.objects import object_com
from perception import ObjectModel, pose_error


def _run(level: str, obj: str, seed: int, steps: int):
    task = get_task("flat", level, obj)
    obs = task.reset(seed, object_name=obj)
    assert isinstance(obs.object_model, ObjectModel) and obs.object_model.name == obj
    policy = ClassicalGraspPolicy("kalman")
    policy.reset(obs, grasps_for(task.object_spec), task.object_spec.size, com=object_com(task.object_spec))
    errors = []
    for _ in range(steps):
        a = policy.act(obs)
        if policy.pose_estimate is not None:
            errors.append(pose_error(policy.pose_estimate, obs.object_pose_world, policy.symmetry))
        obs = task.step(a).observation
    return policy, errors


def test_clean_views_put_the_estimate_within_millimetres_of_the_truth():
    # a box (yaw modulo 90°) at level none: 30 steps of the approach, both views fitted
    policy, errors = _run("none", "box_block_060", seed=3, steps=30)
    assert policy.symmetry == "90"
    assert len(errors) >= 20, "the estimate should be valid on most steps of the approach"
    late = np.array(errors[-10:])
    assert np.median(late[:, 0]) < 5.0, f"position error {late[:, 0]} mm"
    assert np.median(late[:, 1]) < 3.0, f"yaw error {late[:, 1]} deg"


def test_jittered_views_average_to_centimetres():
    # difficult: 4 cm jitter per view and step (one measurement is off by ~47 mm in the
    # median); the filter's average over the approach is within 25 mm, over four episodes
    late = []
    for seed in (1, 2, 3, 4):
        _, errors = _run("difficult", "mug_classic_090", seed=seed, steps=30)
        assert len(errors) >= 15
        late.append(np.median(np.array(errors[-10:])[:, 0]))
    assert np.median(late) < 25.0, late


@pytest.mark.parametrize("symmetry, n", [("none", 1), ("180", 2), ("90", 4), ("free", 2)])
def test_candidates_are_scored_at_every_equivalent_yaw(symmetry, n):
    yaws = equivalent_yaws(symmetry)
    assert len(yaws) == n and len({round(math.cos(y), 6) + 2 * round(math.sin(y), 6) for y in yaws}) == n


def test_an_object_known_only_by_its_size_is_fitted_as_its_box():
    model = box_model((0.12, 0.05, 0.04))
    assert model.symmetry == "180"
    np.testing.assert_allclose(model.size, [0.12, 0.05, 0.04], atol=1e-9)


def test_phase_steps_count_every_step_of_an_episode():
    from devigrasp.bench.episode import make_policy, run_task_episode

    task = get_task("flat", "none", "ball_050")
    out = run_task_episode(task, make_policy("thm"), 4, object_name="ball_050", max_steps=12)
    assert out.steps == 12
    assert sum(out.phase_steps.values()) == out.steps
    assert set(out.phase_steps) <= {p.value for p in Phase}
    assert out.phase_steps.get("approach", 0) > 0
    assert out.one_shot is False  # 12 steps: no success, so not a one-shot success


def test_a_moving_episode_records_how_deep_the_table_reached_into_the_robot():
    from devigrasp.bench.episode import make_policy, run_task_episode

    still = run_task_episode(get_task("flat", "none", "ball_050"), make_policy("oracle"), 4,
                             object_name="ball_050", max_steps=3)
    moving = run_task_episode(get_task("flat", "none", "ball_050", motion="dq1"), make_policy("oracle"), 4,
                              object_name="ball_050", max_steps=3)
    assert still.table_overlap_m is None
    assert moving.table_overlap_m == 0.0  # 3 steps into the walk the table is still 1.5 m off


def test_episode_results_refuse_phase_counts_beyond_the_episode():
    from devigrasp.bench.spec import EpisodeResult

    EpisodeResult(success=False, steps=5, failure_reason="timeout", phase_steps={"approach": 5})
    with pytest.raises(ValueError, match="more than"):
        EpisodeResult(success=False, steps=5, failure_reason="timeout", phase_steps={"approach": 4, "align": 2})
    with pytest.raises(ValueError, match="ints"):
        EpisodeResult(success=False, steps=5, failure_reason="timeout", phase_steps={"approach": -1})


def test_the_episode_perf_suite_times_every_phase_group_of_a_whole_episode():
    from devigrasp.cli.perf import PHASE_GROUPS, episode_benchmarks

    out = episode_benchmarks(episodes=(("ball_050", 4),))
    assert out["bench.episode.count"] == 1 and out["bench.episode.successes"] in (0, 1)
    assert out["bench.episode_step_ms"] > 0
    for group in PHASE_GROUPS if out["bench.episode.successes"] else ("approach", "grasp"):
        parts = [out[f"bench.episode.{group}.{k}_ms"] for k in ("physics", "control", "cameras", "policy")]
        # each part is inside every step it was timed in, so its median is at most the step's
        assert all(0 <= p <= out[f"bench.episode.{group}.step_ms"] for p in parts)


def test_the_reach_check_is_made_from_the_base_s_actual_pose_on_the_terrain():
    """On a landing the base stands pitched and higher than on flat ground: the candidates'
    reach is solved in the arm-base frame the observation gives, not the flat stance's."""
    from dataclasses import replace

    from controllers.model import rpy_to_matrix

    task = get_task("flat", "none", "box_cracker_180")
    obs = task.reset(2, object_name="box_cracker_180")
    policy = ClassicalGraspPolicy("oracle")
    policy.reset(obs, grasps_for(task.object_spec), task.object_spec.size, com=object_com(task.object_spec))
    T_obj = obs.object_pose_world
    T_near = T_obj @ np.linalg.inv(np.array([[1, 0, 0, 0.45], [0, 1, 0, 0], [0, 0, 1, -0.35], [0, 0, 0, 1.0]]))
    T_near[:3, :3] = np.eye(3)  # an arm base 0.45 m behind the object and 0.35 m above its base
    pitched = T_near.copy()
    pitched[:3, :3] = rpy_to_matrix(0.0, -0.2, 0.0)  # nose up, as on the ramp's landing
    pitched[2, 3] += 0.05
    for T_ab in (T_near, pitched):
        plan = policy.planner.plan(replace(obs, arm_base_world=T_ab), T_obj)
        assert plan is not None
        _, T_grasp_world, _, _, _, _, q = plan
        T_goal = np.linalg.inv(T_ab) @ T_grasp_world  # the grasp in that arm base's frame
        assert np.linalg.norm(policy.ik.error(q, T_goal)[:3]) < 0.01
    flat_q = policy.planner.plan(replace(obs, arm_base_world=T_near), T_obj)[6]
    assert np.abs(flat_q - q).max() > 0.05  # the pitched base needs other joint angles


@pytest.mark.parametrize("terrain", ["slope", "stairs"])
def test_the_approach_up_a_ramp_or_stairs_walks_at_the_commands_top_speed(terrain):
    """Up the slope and the stairs to the landing's table the oracle reaches its standoff in
    no more steps than its walk takes at 90 % of the command's top speed (0.22 m/s), plus 8
    for the proportional stop: no slow gait left on, no back-and-forth at the landing."""
    from controllers.command import V_MAX

    task = get_task(terrain, "none", "box_cube_050")
    obs = task.reset(5, object_name="box_cube_050")
    policy = ClassicalGraspPolicy("oracle")
    policy.reset(obs, grasps_for(task.object_spec), task.object_spec.size, com=object_com(task.object_spec))
    start = obs.arm_base_world[:2, 3].copy()
    for step in range(100):
        obs = task.step(policy.act(obs)).observation
        if policy.phase != Phase.APPROACH:
            break
    assert policy.phase == Phase.ALIGN, policy.log
    walked = float(np.linalg.norm(obs.arm_base_world[:2, 3] - start))
    assert walked > 1.4, f"the {terrain}'s table stands on the landing, beyond its edge: {walked:.2f} m"
    assert step + 1 <= walked / (0.9 * V_MAX * 0.16) + 8, (step + 1, walked)


def _blind(obs):
    """``obs`` with the target's mask empty in every view: a target not seen yet."""
    from dataclasses import replace

    return replace(obs, views={k: replace(f, mask=np.zeros_like(f.mask)) for k, f in obs.views.items()})


def test_a_target_never_seen_is_searched_for_at_the_approach_s_speed_or_backed_off_from():
    """Never seen, the target first stands still for a few steps (a mask dropped at the start
    comes back); then, with nothing table-high near in the forward view (beyond a ramp), the
    base walks ahead at the command's top speed, the approach's own, and with a high table
    close in front it backs off to bring the object into view."""
    from dataclasses import replace

    from controllers.command import V_MAX
    from devigrasp.task.grasp_task import ACTION_SCALE

    def walk(task, seed):
        obs = _blind(task.reset(seed, object_name="box_cube_050"))
        policy = ClassicalGraspPolicy("thm")
        policy.reset(obs, grasps_for(task.object_spec), task.object_spec.size, com=object_com(task.object_spec))
        v = [float(policy.act(obs)[7] * ACTION_SCALE[7]) for _ in range(8)]
        assert policy.phase == Phase.WAIT and policy.object_world is None
        return v

    assert walk(get_task("slope", "none", "box_cube_050"), 5) == [0.0] * 5 + [pytest.approx(V_MAX)] * 3
    task = get_task("flat", "none", "box_cube_050")
    flat = task.world.config
    try:
        task.world.config = replace(flat, table_distance=1.1, table_base_height=0.6, table_raise=0.0)
        v = walk(task, 5)
    finally:
        task.world.config = flat
    assert v[:5] == [0.0] * 5 and all(x < 0 for x in v[5:])
