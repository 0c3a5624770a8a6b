"""The grasp task, the classical policy and the Gymnasium env."""

from __future__ import annotations

import numpy as np
import pytest

from devigrasp.task.grasp_task import ACTION_SCALE, GraspTask, TaskConfig, TaskError, denormalize_action, normalize_action


def _drive_to_pregrasp(task, pol, obs, max_steps: int = 80):
    """Step ``task`` under ``pol`` until it enters PREGRASP; the observation there."""
    from devigrasp.policies import Phase

    for _ in range(max_steps):
        obs = task.step(pol.act(obs)).observation
        if pol.phase == Phase.PREGRASP:
            return obs
    raise AssertionError(f"no pre-grasp in {max_steps} steps: {pol.log}")


@pytest.fixture(scope="module")
def task():
    t = GraspTask(TaskConfig(level="difficult", object="box_cube_050"))
    yield t
    t.close()


def test_action_normalization_round_trip_and_bounds():
    u = np.array([0.01, -0.03, 0.0, 0.05, -0.1, 0.0, 0.5, 0.3, -0.3])
    a = normalize_action(u)
    assert np.all(np.abs(a) <= 1)
    np.testing.assert_allclose(denormalize_action(a), np.clip(u, -ACTION_SCALE, ACTION_SCALE))


def test_goal_integrates_the_command_and_stays_in_the_box(task):
    obs = task.reset(0)
    g0 = obs.ee_goal.copy()
    a = np.zeros(9)
    a[0] = 1.0  # +0.02 m along x per step
    a[6] = 0.5
    for _ in range(3):
        res = task.step(a)
    np.testing.assert_allclose(res.observation.ee_goal[0], g0[0] + 0.06, atol=1e-9)
    a[:] = 0
    a[2] = 1.0
    for _ in range(40):
        res = task.step(a)
    assert res.observation.ee_goal[2] == pytest.approx(0.6)  # clipped to the arm-base box


def test_bad_actions_and_levels_are_rejected(task):
    task.reset(1)
    with pytest.raises(TaskError, match="9 finite"):
        task.step(np.zeros(8))
    with pytest.raises(TaskError, match="9 finite"):
        task.step(np.full(9, np.nan))
    with pytest.raises(TaskError, match="none, easy, medium, difficult, hard"):
        TaskConfig(level="extreme")


def test_short_seeded_episode_is_bit_for_bit_reproducible(task):
    from devigrasp.policies import ClassicalGraspPolicy
    from devigrasp.grasps import grasps_for

    def roll(seed):
        obs = task.reset(seed)
        pol = ClassicalGraspPolicy("thm")
        pol.reset(obs, grasps_for(task.object_spec), task.object_spec.size)
        acts, masks = [], []
        for _ in range(6):
            a = pol.act(obs)
            acts.append(a)
            obs = task.step(a).observation
            masks.append(obs.views["forward"].mask.copy())
        return np.array(acts), np.array(masks), obs.base_pose_world.copy()

    a1, m1, b1 = roll(3)
    a2, m2, b2 = roll(3)
    assert np.array_equal(a1, a2) and np.array_equal(m1, m2) and np.array_equal(b1, b2)
    a3, _, _ = roll(4)
    assert not np.array_equal(a1, a3)


def test_lost_target_makes_the_policy_stop(task):
    """After a few steps with the target in view, every view goes blank: within the estimate's
    age limit the policy stops the base, and the hand only holds its ready pose (turned to look
    where the target was last seen) instead of walking on toward a stale goal."""
    from devigrasp.grasps import grasps_for
    from devigrasp.policies import ClassicalGraspPolicy, Phase

    obs = task.reset(5)
    pol = ClassicalGraspPolicy("thm")
    pol.reset(obs, grasps_for(task.object_spec), task.object_spec.size)
    for _ in range(4):
        a = pol.act(obs)
        obs = task.step(a).observation
    assert pol.phase == Phase.APPROACH and abs(a[7]) > 0.1, "it should be walking toward the target"
    for view in obs.views.values():
        view.mask[:] = False
    actions = []
    for _ in range(pol.cfg.max_estimate_age + 3):
        blank = obs
        a = pol.act(blank)
        actions.append(a)
    last = actions[-1]
    assert pol.phase == Phase.WAIT
    assert last[7] == 0 and last[8] == 0, "the base must stop"
    from devigrasp.task.grasp_task import denormalize_action

    u = denormalize_action(last)
    ready = np.asarray(pol.cfg.ready_position)
    before = np.linalg.norm(obs.ee_goal[:3] - ready)
    after = np.linalg.norm(obs.ee_goal[:3] + u[:3] - ready)
    assert after <= before + 1e-9, "the hand may only go to (or stay at) its ready position"
    assert last[6] >= 0, "the gripper stays open"


def test_target_lost_over_the_object_holds_then_backs_off_to_look(task):
    """Lost in the pre-grasp (no mask in either view, with a clear line of sight to the
    estimate: a real loss): the hand first stands still, then goes back to the pose that looks
    at the last estimate (never toward the grasp), the base never moves and the gripper stays
    open; the plan restarts at the pre-grasp."""
    from devigrasp.grasps import grasps_for
    from devigrasp.policies import ClassicalGraspPolicy, Phase
    from devigrasp.task.grasp_task import denormalize_action

    obs = task.reset(5)
    pol = ClassicalGraspPolicy("thm")
    pol.reset(obs, grasps_for(task.object_spec), task.object_spec.size)
    obs = _drive_to_pregrasp(task, pol, obs)
    index, T_aim, stage = pol.grasp_aim  # what a pointer-head learner is labelled with
    assert index == pol._plan[4] and T_aim is pol._plan[2] and stage == "pregrasp"
    for view in obs.views.values():
        view.mask[:] = False
    n_age, n_hold = pol.cfg.max_estimate_age, pol.cfg.lost_hold_steps
    moves = []
    for _ in range(n_age + n_hold + 4):
        a = pol.act(obs)
        assert a[7] == 0 and a[8] == 0 and a[6] >= 0
        moves.append((pol.phase, denormalize_action(a)[:3]))
    lost = [u for ph, u in moves if ph == Phase.WAIT]
    assert len(lost) >= n_hold + 2
    assert all(np.allclose(u, 0) for u in lost[:n_hold]), "first it stops"
    look = pol._ready_pose(obs)
    T_look = np.linalg.inv(obs.arm_base_world) @ look
    u = lost[-1]
    assert np.linalg.norm(u) > 0, "then it moves"
    assert np.linalg.norm(obs.ee_goal[:3] + u - T_look[:3, 3]) < np.linalg.norm(obs.ee_goal[:3] - T_look[:3, 3])
    assert pol._resume == Phase.PREGRASP and any("back off to look" in m for m in pol.log)


def test_target_hidden_by_the_hand_is_held_then_counts_as_lost(task):
    """In the pre-grasp the jaws fill both views (no mask, every depth 5 cm from the camera):
    the target is hidden, not gone, so the hand keeps on with the held estimate past
    ``max_estimate_age``, up to ``occluded_max_age``; then the usual stop and wait."""
    from devigrasp.grasps import grasps_for
    from devigrasp.policies import ClassicalGraspPolicy, Phase

    obs = task.reset(5)
    pol = ClassicalGraspPolicy("thm")
    pol.reset(obs, grasps_for(task.object_spec), task.object_spec.size)
    obs = _drive_to_pregrasp(task, pol, obs)
    age0 = pol.last_estimate.age
    for view in obs.views.values():
        view.mask[:] = False
        view.depth[:] = 0.05
    n_age, n_hidden = pol.cfg.max_estimate_age, pol.cfg.occluded_max_age
    assert n_hidden > n_age + 4
    phases = []
    for _ in range(n_hidden + 3):
        a = pol.act(obs)
        phases.append(pol.phase)
    held = n_hidden - age0 - 1
    assert Phase.WAIT not in phases[:held], "hidden by the hand: held, not lost"
    assert phases[held] in (Phase.PREGRASP, Phase.GRASP) and pol.object_world is not None
    assert phases[-1] == Phase.WAIT and a[7] == 0 and a[8] == 0
    assert any("hidden by the hand" in m for m in pol.log)


def test_a_hand_that_stops_short_of_the_grasp_is_blocked_and_failed_candidates_come_back(task):
    """GRASP with the goal on the grasp (within 2 mm, as the base's creep leaves it) and the
    hand 3 cm above it, coming no nearer: blocked after 4 steps (before the 6-step goal dwell),
    retreat without that candidate. And in ALIGN, when only failed candidates reach after a
    re-approach, they are tried again rather than re-approaching to the timeout."""
    from dataclasses import replace

    from devigrasp.grasps import grasps_for
    from devigrasp.policies import ClassicalGraspPolicy, Phase
    from controllers.model import matrix_to_rpy

    obs = task.reset(2)
    pol = ClassicalGraspPolicy("oracle")
    pol.reset(obs, grasps_for(task.object_spec), task.object_spec.size)
    obs = _drive_to_pregrasp(task, pol, obs)
    plan = pol._plan
    T = np.linalg.inv(obs.arm_base_world) @ plan[1]
    goal = np.concatenate([T[:3, 3] + [0.0015, 0.0, 0.0], matrix_to_rpy(T[:3, :3])])
    above = T.copy()
    above[2, 3] += 0.03
    stuck = replace(obs, ee_goal=goal, ee_pose_arm_base=above)
    pol.phase, pol._gap_hist = Phase.GRASP, []
    for k in range(4):
        assert pol.phase == Phase.GRASP, (k, pol.log[-1])
        pol.act(stuck)
    assert pol.phase == Phase.RETREAT and "blocked short of the grasp" in pol.log[-1]
    assert (plan[4], plan[5]) in pol.planner.excluded

    n = len(pol.grasps.widths)
    pol.planner.excluded = {(i, y) for i in range(n) for y in (0.0, np.pi)}
    pol._unreachable, pol.phase, pol._counter = 1, Phase.ALIGN, pol.cfg.max_align_steps
    pol.act(obs)
    assert pol.phase == Phase.PREGRASP and "only failed candidates reach" in pol.log[-2], pol.log[-3:]
    assert not pol.planner.excluded


def test_the_retreat_carries_on_without_the_target_and_align_then_waits(task):
    """A retreat backs off to a fixed pose: losing the target there does not stop it; the
    ALIGN after it waits for the target as usual."""
    from devigrasp.grasps import grasps_for
    from devigrasp.policies import ClassicalGraspPolicy, Phase

    obs = task.reset(5)
    pol = ClassicalGraspPolicy("thm")
    pol.reset(obs, grasps_for(task.object_spec), task.object_spec.size)
    obs = _drive_to_pregrasp(task, pol, obs)
    pol._fail_candidate(obs, "test")
    for view in obs.views.values():
        view.mask[:] = False
    phases = []
    for _ in range(pol.cfg.max_estimate_age + 16):
        pol.act(obs)
        phases.append(pol.phase)
    n_retreat = phases.index(Phase.ALIGN) if Phase.ALIGN in phases else phases.index(Phase.WAIT)
    assert n_retreat > pol.cfg.max_estimate_age, "the retreat ran past the estimate's age limit"
    assert set(phases[:n_retreat]) == {Phase.RETREAT}
    assert phases[-1] == Phase.WAIT and pol._resume == Phase.ALIGN


def test_oracle_adopts_a_reachable_candidate_only_in_the_pregrasp(task):
    """DAgger's hook for a pointer-head learner: the oracle switches its pre-grasp to the
    learner's candidate when that one is reachable, and refuses outside the pre-grasp, for
    an excluded candidate, and for an estimator-driven policy."""
    from devigrasp.grasps import grasps_for
    from devigrasp.policies import ClassicalGraspPolicy, Phase

    obs = task.reset(2)
    grasps = grasps_for(task.object_spec)
    pol = ClassicalGraspPolicy("oracle")
    pol.reset(obs, grasps, task.object_spec.size)
    assert not pol.adopt(obs, 0), "nothing to adopt while approaching"
    obs = _drive_to_pregrasp(task, pol, obs)
    mine = pol._plan[4]
    others = [i for i in range(len(grasps.widths)) if i != mine
              and pol.planner.plan(obs, pol.object_world, only=(i, 0.0)) is not None]
    assert others, "a cube has more than one reachable top grasp"
    assert pol.adopt(obs, others[0]) and pol._plan[4] == others[0] and "adopted" in pol.log[-1]
    pol.act(obs)
    assert pol.grasp_aim[0] == others[0]
    k, T_pre, T_grasp = pol.grasp_targets                      # both stages' targets of the plan
    assert k == others[0] and T_pre is pol.grasp_aim[1] and T_grasp is pol._plan[1]
    pol.planner.excluded.add((mine, 0.0))
    assert not pol.adopt(obs, mine) and pol._plan[4] == others[0]
    thm = ClassicalGraspPolicy("thm")
    thm.reset(obs, grasps, task.object_spec.size)
    thm.phase, thm._plan = Phase.PREGRASP, pol._plan
    assert not thm.adopt(obs, mine)


def test_the_oracles_hand_waits_at_the_pregrasp_it_will_plan_and_an_estimators_at_the_ready_pose(task):
    """Near the standoff the oracle's hand moves to the pre-grasp planned from where the base
    will stop, so its pre-grasp starts next to its goal; an estimator's hand stays at the ready
    pose, out of the forward view's line of sight to the target."""
    from devigrasp.grasps import grasps_for
    from devigrasp.policies import ClassicalGraspPolicy

    gaps = {}
    for name in ("oracle", "thm"):
        obs = task.reset(1)
        grasps = grasps_for(task.object_spec)
        pol = ClassicalGraspPolicy(name)
        pol.reset(obs, grasps, task.object_spec.size)
        obs = _drive_to_pregrasp(task, pol, obs)
        pre = np.linalg.inv(obs.arm_base_world) @ pol._plan[2]
        ee = obs.ee_pose_arm_base[:3, 3]
        gaps[name] = (float(np.linalg.norm(ee - pre[:3, 3])),
                      float(np.linalg.norm(ee - np.asarray(pol.cfg.ready_position))))
    assert gaps["oracle"][0] < ClassicalGraspPolicy("oracle").cfg.stage_margin + 0.02, gaps
    assert gaps["thm"][1] < 0.04 and gaps["thm"][0] > 0.08, gaps


def test_check_env_passes():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import devigrasp.task.env  # noqa: F401  (registers the id)

    env = gym.make("devigrasp/DeViGrasp-v0", level="easy", objects="box_cube_050", n_grasps=16)
    try:
        check_env(env.unwrapped, skip_render_check=True)
        obs, info = env.reset(seed=0)
        assert obs["grasp_mask"].sum() > 0
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert np.isfinite(r) and set(obs) == set(env.observation_space.spaces)
    finally:
        env.close()


def test_grasp_demo_smoke(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    demo = Path(__file__).resolve().parents[1] / "examples" / "grasp_demo.py"
    out = subprocess.run([sys.executable, str(demo), "--steps", "4", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "steps" in out.stdout and list(tmp_path.glob("*.mp4"))


def test_oracle_lifts_an_object_found_in_its_jaws_and_follows_the_goal(task):
    """DAgger labels stay consistent when a learner drove: jaws holding the object in the
    pre-grasp make the oracle lift from where the hand is (not open and start over), and a
    goal already up the lift path moves the oracle's waypoint along to it."""
    from dataclasses import replace

    from controllers.model import matrix_to_rpy
    from devigrasp.grasps import grasps_for
    from devigrasp.policies import ClassicalGraspPolicy, Phase
    from devigrasp.policies.classical import ClassicalConfig

    obs = task.reset(2)
    grasps = grasps_for(task.object_spec)
    # no staged pre-grasp: the hand starts the pre-grasp away from the object
    pol = ClassicalGraspPolicy("oracle", ClassicalConfig(follow_goal=True, stage_distance=0.0))
    pol.reset(obs, grasps, task.object_spec.size)
    obs = _drive_to_pregrasp(task, pol, obs)
    hand = obs.arm_base_world @ obs.ee_pose_arm_base
    far = replace(obs, gripper_holding=True)                      # holding, but not the object
    pol.act(far)
    assert pol.phase in (Phase.PREGRASP, Phase.GRASP) and pol.lift_aim is None
    T_obj = np.eye(4)
    T_obj[:3, 3] = hand[:3, 3] - [0.0, 0.0, 0.5 * task.object_spec.size[2]]  # the hand in its middle
    held = replace(obs, gripper_holding=True, object_pose_world=T_obj)
    u = pol.act(held)
    assert pol.phase == Phase.LIFT and "in the jaws in" in pol.log[-1]
    anchor, target = pol.lift_aim                                 # a lift head's labels
    assert anchor is pol._plan[1] and target is pol.hand_target is pol.lift.path[0]
    assert u[6] == -0.5, "the jaws stay closed, squeezing 2 N·m"
    first = pol.lift.path[0]
    assert np.allclose(first[:2, 3], hand[:2, 3], atol=1e-6) and first[2, 3] > hand[2, 3], "straight up from the hand"
    # a goal already up the path (a learner lifted faster): the labelling expert's waypoint
    # follows it (ClassicalConfig.follow_goal); the classical policy itself stays on its own
    assert len(pol.lift.path) > 2 and pol.lift.index == 0
    goal = held.ee_goal.copy()
    T_goal = np.linalg.inv(held.arm_base_world) @ pol.lift.path[-2]
    goal[:3] = T_goal[:3, 3]
    goal[3:] = matrix_to_rpy(T_goal[:3, :3])
    pol.act(replace(held, ee_goal=goal))
    assert pol.lift.index >= len(pol.lift.path) - 2
    own = ClassicalGraspPolicy("oracle")
    own.reset(obs, grasps, task.object_spec.size)
    own.phase, own._plan, own.lift.index = Phase.LIFT, pol._plan, 0
    own.lift.path = pol.lift.path
    own.act(replace(held, ee_goal=goal))
    assert own.lift.index <= 1
    # lift labels with a lookahead name the waypoint k past the one moved toward, the last at most
    ahead = ClassicalGraspPolicy("oracle", ClassicalConfig(follow_goal=True, lift_label_lookahead=3))
    ahead.reset(obs, grasps, task.object_spec.size)
    path = pol.lift.path
    ahead.phase, ahead._plan, ahead.lift.path, ahead._aim = Phase.LIFT, pol._plan, path, path[0]
    ahead.lift.index = 0
    assert ahead.lift_aim[1] is path[min(3, len(path) - 1)] and ahead.lift_aim[0] is pol._plan[1]
    ahead.lift.index = len(path) - 2
    assert ahead.lift_aim[1] is path[-1]


def test_a_corner_pinch_or_a_drop_opens_the_jaws_and_replans_without_that_candidate(task):
    """An oracle target turned in place re-plans the grasp; jaws that stop far narrower than
    the candidate's width (a corner pinched) give the candidate up before the lift; jaws that
    close fully during the lift (the object slipped out) open, back off and re-plan, rather
    than hold an empty hand to the timeout."""
    import math
    from dataclasses import replace

    from devigrasp.grasps import grasps_for
    from devigrasp.policies import ClassicalGraspPolicy, Phase
    from devigrasp.task.grasp_task import denormalize_action

    obs = task.reset(2)
    pol = ClassicalGraspPolicy("oracle")
    pol.reset(obs, grasps_for(task.object_spec), task.object_spec.size)
    obs = _drive_to_pregrasp(task, pol, obs)
    # the (oracle's) object turned 20° in place, as a nudge of the open jaws turns it: re-plan
    from controllers.model import rpy_to_matrix

    turned = obs.object_pose_world.copy()
    turned[:3, :3] = rpy_to_matrix(0.0, 0.0, np.radians(20.0)) @ turned[:3, :3]
    pol.act(replace(obs, object_pose_world=turned))
    assert "turned 20°: re-planned" in pol.log[-1], pol.log[-1]
    pol.act(obs)                                   # and back
    plan = pol._plan
    width = plan[3]
    # CLOSE, jaws stopped at a quarter of the width: a corner -> retreat, candidate excluded
    pol.phase, pol._counter = Phase.CLOSE, 0
    q_pinch = math.asin(0.25 * width / 0.1)
    pol.act(replace(obs, gripper_holding=True, gripper_q=-q_pinch))
    assert pol.phase == Phase.RETREAT and "pinched" in pol.log[-1]
    assert (plan[4], plan[5]) in pol.planner.excluded
    # CLOSE, jaws stopped at the width: lift
    pol.planner.excluded.clear()
    pol.phase, pol._counter, pol._plan = Phase.CLOSE, 0, plan
    q_full = math.asin(0.95 * width / 0.1)
    u = pol.act(replace(obs, gripper_holding=True, gripper_q=-q_full))
    assert pol.phase == Phase.LIFT and u[6] == -0.5             # 2 N·m of the 4 N·m bound
    category, pol.planner.category = pol.planner.category, "mug"              # a mug's rim: 3 N·m
    assert pol.act(replace(obs, gripper_holding=True, gripper_q=-q_full))[6] == -0.75
    pol.planner.category = category
    # LIFT, jaws fully closed for drop_steps: dropped
    for _ in range(pol.cfg.drop_steps):
        assert pol.phase == Phase.LIFT
        u = pol.act(replace(obs, gripper_holding=False, gripper_q=-0.005))
    assert pol.phase == Phase.RETREAT and pol.drops == 1 and "dropped in lift" in pol.log[-1]
    assert (plan[4], plan[5]) in pol.planner.excluded
    assert denormalize_action(u)[6] > 0, "the jaws open"
    # and it plans again, with another candidate
    for _ in range(40):
        obs = task.step(pol.act(obs)).observation
        if pol.phase == Phase.PREGRASP:
            break
    assert pol.phase == Phase.PREGRASP and pol._plan[4:6] != plan[4:6], pol.log[-4:]


def test_the_privileged_table_front_is_where_a_ray_hits_the_table(task):
    """``StepObservation.table_front_x`` (the teacher's ``table_face`` feature) is the table's
    face as the simulator has it: a ray cast along +x just under the table top hits there."""
    import pybullet as pb

    obs = task.reset(5)
    top = obs.table_height
    hit = pb.rayTest([0.6, 0.0, top - 0.05], [3.0, 0.0, top - 0.05], physicsClientId=task.world.client)[0]
    assert hit[0] == task.world.table_id
    assert hit[3][0] == pytest.approx(obs.table_front_x, abs=1e-3)


def test_the_cached_task_sees_again_after_a_teachers_rollout_turned_its_views_off():
    from devigrasp.bench.episode import get_task

    task = get_task("flat", "none", "mug_classic_090", render_views=False)   # as a teacher's DAgger rollout
    assert not task.config.render_views and task.reset(0).views == {}
    task = get_task("flat", "difficult", "mug_classic_090")                  # as a bench episode after it
    assert task.config.render_views and set(task.reset(0).views) == {"forward", "wrist"}
