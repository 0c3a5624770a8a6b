"""Moving tables (DQ-Bench ``dq1``/``dq2``) and the localisation jitter rendered into the views."""

from __future__ import annotations

import math

import numpy as np
import pytest

from devigrasp.bench import BenchConfig, BenchConfigError
from devigrasp.bench.runner import plan_episodes
from devigrasp.bench.spec import episode_key
from devigrasp.cli import main as cli_main
from devigrasp.sim import World, WorldConfig
from devigrasp.sim.motion import MOTIONS, SPEED_RANGE, TURN_RATE_MAX, TableMotion, TablePath
from devigrasp.sim.scene import WorldError
from devigrasp.task.grasp_task import GraspTask, TaskConfig, TaskError


# ------------------------------------------------------------------------------------ motion


def test_motions_are_drawn_in_their_ranges_and_reproducibly():
    draws = {m: [TableMotion.draw(m, np.random.default_rng(s)) for s in range(200)] for m in ("dq1", "dq2")}
    for m, ds in draws.items():
        lo, hi = SPEED_RANGE[m]
        assert all(lo <= abs(d.vy) <= hi for d in ds)
        assert 0.3 < np.mean([d.vy > 0 for d in ds]) < 0.7  # both directions
        turning = [d for d in ds if d.omega != 0.0]
        assert 0.35 < len(turning) / len(ds) < 0.65  # half the episodes turn
        assert all(abs(d.omega) <= TURN_RATE_MAX for d in turning)
    assert TableMotion.draw("dq2", np.random.default_rng(9)) == TableMotion.draw("dq2", np.random.default_rng(9))
    rng = np.random.default_rng(1)
    assert not TableMotion.draw("static", rng).moving and rng.random() == np.random.default_rng(1).random()


def test_a_turning_table_runs_on_a_circle():
    path = TablePath(TableMotion(vy=0.2, omega=0.25), 1.5, 0.0)
    centre = np.array([1.5 - 0.2 / 0.25, 0.0])  # sideways +y, turning left: the centre is behind
    for _ in range(2000):
        path.advance(0.01)
        assert abs(np.linalg.norm([path.x, path.y] - centre) - 0.8) < 1e-3
    assert math.isclose(path.yaw, 0.25 * 20.0, rel_tol=1e-9)


def test_the_object_rides_a_dq2_table_for_24_s_within_5_mm():
    """No robot touches it: the robot stands unpowered 1.5 m away (and the table passes through
    it, should its circle reach it), and the object (a ball, the easiest to roll) is carried by
    friction."""
    world = World(WorldConfig(motion="dq2", object="ball_tennis_065", table_collides=False))
    try:
        seed = next(s for s in range(20) if world.reset(s).table_motion[1] != 0.0)  # one that turns
        layout = world.reset(seed)
        vy, omega = layout.table_motion
        assert 0.15 <= abs(vy) <= 0.30

        def on_table():
            x, y, yaw = world.table_pose()
            p, _ = world.object_pose()
            c, s = math.cos(yaw), math.sin(yaw)
            dx, dy = p[0] - x, p[1] - y
            return np.array([c * dx + s * dy, -s * dx + c * dy])

        start, worst = on_table(), 0.0
        for _ in range(2400):
            world.step(None)
            worst = max(worst, float(np.linalg.norm(on_table() - start)))
        assert worst <= 0.005, f"the object slipped {1000 * worst:.1f} mm on the table"
        x, y, yaw = world.table_pose()
        assert math.isclose(yaw, omega * 24.0, abs_tol=1e-6) and math.hypot(x - 1.5, y) > 0.1
    finally:
        world.close()


def test_same_seed_same_table_path_and_static_scenes_unchanged():
    a, b = World(WorldConfig(motion="dq1")), World(WorldConfig())
    try:
        la, lb = a.reset(4), b.reset(4)
        assert la.table_center == lb.table_center and la.object_position == lb.object_position
        assert lb.table_motion == (0.0, 0.0) and b.table_path is None
        for _ in range(50):
            a.step(None)
        pose = a.table_pose()
        a.reset(4)
        for _ in range(50):
            a.step(None)
        assert a.table_pose() == pose
    finally:
        a.close()
        b.close()


def test_the_table_overlap_measures_how_deep_a_moving_table_reaches_into_the_robot():
    """A moving table that passes through the robot (``table_collides`` off): ``table_overlap``
    says how far (0 at the start, 1.5 m apart; the trunk's depth when the robot stands in it)."""
    import pybullet as pb

    moving, still = World(WorldConfig(motion="dq1", table_collides=False)), World(WorldConfig())
    try:
        moving.reset(4)
        still.reset(4)
        assert moving.table_overlap() == 0.0 and still.table_overlap() == 0.0
        for world in (moving, still):
            x, y, _ = world.table_pose()
            pos, quat = pb.getBasePositionAndOrientation(world.robot_id, physicsClientId=world.client)
            # the trunk's front half inside the table's near face (0.3 m from its centre)
            pb.resetBasePositionAndOrientation(world.robot_id, [x - 0.3, y, pos[2]], quat,
                                               physicsClientId=world.client)
        depth = moving.table_overlap()
        assert 0.15 < depth < 0.7, depth
        assert still.table_overlap() == 0.0  # a still table collides: nothing to measure
    finally:
        moving.close()
        still.close()


def test_a_moving_table_shoves_the_robot_in_its_way_rather_than_pass_through_it():
    """The robot, unpowered, stands just beyond the end of a table that slides toward it: in
    0.6 s the table's path runs 9-18 cm into where the robot stood. It is pushed along; with
    ``table_collides`` off the table passes into it."""
    import pybullet as pb

    depth = {}
    for collides in (True, False):
        world = World(WorldConfig(motion="dq2", table_collides=collides))
        try:
            seed = next(s for s in range(40) if world.reset(s).table_motion[1] == 0.0)  # slides only
            world.reset(seed)
            vy = world.layout.table_motion[0]
            x, y, _ = world.table_pose()
            pos, _ = pb.getBasePositionAndOrientation(world.robot_id, physicsClientId=world.client)
            # side-on to the table's end, 2 cm clear of it (the trunk is 0.3 m wide)
            start = [x, y + math.copysign(0.5 + 0.15 + 0.02, vy), pos[2]]
            pb.resetBasePositionAndOrientation(world.robot_id, start, [0, 0, 0, 1], physicsClientId=world.client)
            worst = 0.0
            for _ in range(60):
                world.step(None)
                worst = max(worst, world.table_overlap())
            depth[collides] = worst
            moved, _ = pb.getBasePositionAndOrientation(world.robot_id, physicsClientId=world.client)
            if collides:
                assert abs(moved[1] - start[1]) > 0.05  # shoved along the table's course
        finally:
            world.close()
    # the contact lets a table at dq2's speed sink a few centimetres into a leg as it shoves it
    assert depth[True] < 0.08 and depth[False] > 0.15, depth


def test_a_riding_lift_path_keeps_its_waypoints_where_they_stood_from_the_arm_base():
    """Once the lift rides (``LiftPath.ride``), a waypoint's world pose moves with the arm base:
    seen from the base it stays where it stood when the ride began."""
    from types import SimpleNamespace

    from devigrasp.policies.classical.config import ClassicalConfig
    from devigrasp.policies.classical.geometry import pose
    from devigrasp.policies.classical.lift import LiftPath

    lift = LiftPath(ClassicalConfig(), planner=None)
    lift.path = [pose((1.5, 0.2, 0.6), (0.0, 1.2, 0.1)), pose((1.4, 0.2, 0.8), (0.0, 0.8, 0.1))]
    at_start = SimpleNamespace(arm_base_world=pose((1.0, 0.1, 0.5), (0.0, 0.0, 0.3)))
    turned = SimpleNamespace(arm_base_world=pose((1.02, 0.12, 0.5), (0.0, 0.0, 0.7)))
    np.testing.assert_allclose(lift.waypoint(turned, 1), lift.path[1])  # not riding: world-fixed
    lift.ride(at_start)
    lift.ride(turned)  # the first call sets the frame
    for i in range(2):
        seen_then = np.linalg.inv(at_start.arm_base_world) @ lift.path[i]
        seen_now = np.linalg.inv(turned.arm_base_world) @ lift.waypoint(turned, i)
        np.testing.assert_allclose(seen_now, seen_then, atol=1e-12)
    assert lift.riding


def test_the_oracle_turns_with_a_turning_table_while_it_lifts_and_holds():
    """A dq1 table turning at 0.19 rad/s swept its face into the front legs of a robot that
    stood still through the lift and hold, and tipped it over. The base now turns with it: through
    the lift and hold, the table's yaw seen from the arm base stays within a few degrees, while the
    table itself turns through more than 0.5 rad."""
    from devigrasp.bench.episode import get_task, make_policy
    from devigrasp.grasps import grasps_for
    from devigrasp.policies.classical.config import Phase
    from devigrasp.policies.classical.geometry import wrap_half_turn, yaw_of
    from devigrasp.sim.objects import object_com

    task = get_task("flat", "none", "box_soap_095", motion="dq1")
    obs = task.reset(7222776265368228855, object_name="box_soap_095")
    assert abs(task.world.table_path.motion.omega) > 0.15
    policy = make_policy("oracle", None)
    policy.reset(obs, grasps_for(task.object_spec), task.object_spec.size, com=object_com(task.object_spec))
    relative, table_yaw = [], []
    for _ in range(150):
        res = task.step(policy.act(obs))
        obs = res.observation
        if policy.phase in (Phase.LIFT, Phase.HOLD):
            yaw = task.world.table_pose()[2]
            table_yaw.append(yaw)
            relative.append(wrap_half_turn(yaw - yaw_of(obs.arm_base_world)))
        if res.terminated or res.truncated:
            break
    assert res.success, res.failure_reason
    assert abs(wrap_half_turn(table_yaw[-1] - table_yaw[0])) > 0.5
    assert max(abs(wrap_half_turn(r - relative[0])) for r in relative) < 0.1


def test_bad_motions_name_the_valid_ones(capsys):
    with pytest.raises(BenchConfigError, match="valid motions: static, dq1, dq2"):
        BenchConfig(policies="oracle", levels="none", motions="dq3")
    with pytest.raises(BenchConfigError, match="flat or rough"):
        BenchConfig(policies="oracle", levels="none", motions="dq1", terrains="flat,slope")
    with pytest.raises(TaskError, match="valid motions"):
        TaskConfig(motion="fast")
    with pytest.raises(WorldError, match="flat or rough"):
        WorldConfig(terrain="stairs", motion="dq2")
    assert cli_main(["bench", "--policy", "oracle", "--motion", "dq9", "--out", "/tmp/never-written"]) == 2
    assert "valid motions: static, dq1, dq2" in capsys.readouterr().err
    assert MOTIONS == ("static", "dq1", "dq2")


def test_motion_is_a_cell_dimension_and_static_keys_are_unchanged():
    plan = plan_episodes(BenchConfig(policies="oracle", levels="none", motions="static,dq1", episodes=2))
    keys = [spec.key for spec, _ in plan]
    assert keys == ["oracle|none|flat|seen|0|0", "oracle|none|flat|seen|0|1",
                    "oracle|none|flat|seen|0|0|dq1", "oracle|none|flat|seen|0|1|dq1"]
    assert episode_key("thm", "hard", "flat", "seen", 3, 7) == "thm|hard|flat|seen|3|7"
    # the same scene moves: static and moving episodes share their episode seeds
    assert [s.episode_seed for s, _ in plan[:2]] == [s.episode_seed for s, _ in plan[2:]]


# ------------------------------------------------------------------------------------ jitter


def _clipped_std(std: float, clip: float) -> float:
    x = np.clip(np.random.default_rng(0).standard_normal(400_000) * std, -clip, clip)
    return float(x.std())


def test_the_views_carry_the_jitter_per_axis_and_independently_per_view_and_step():
    """A still robot, a jitter-only level: each view's back-projected target, against the same
    scene rendered without jitter, moves by the level's (clipped) per-axis std, independently
    in the two views and from step to step."""
    from perception import backproject, get_level

    from devigrasp.bench.episode import make_policy
    from devigrasp.grasps import grasps_for
    from devigrasp.sim.objects import object_com

    task = GraspTask(TaskConfig(level="jitter=0.06,clip=0.09", object="mug_classic_090"))
    try:
        obs = task.reset(5)
        policy = make_policy("oracle")
        policy.reset(obs, grasps_for(task.object_spec), task.object_spec.size, com=object_com(task.object_spec))
        while task.world.render_view("wrist").mask.sum() <= 100:  # walk until the wrist sees it well
            obs = task.step(policy.act(obs)).observation
            assert task.step_index < 80
        level = get_level(task.config.level)
        want = _clipped_std(level.jitter_std, level.jitter_clip)
        shifts = {"forward": [], "wrist": []}
        first = task.step_index
        for k in range(300):
            task.step_index = first + k  # the robot stands still; the draws are keyed by step
            obs = task._observe()
            for view, frame in obs.views.items():
                jittered, clean = backproject(frame), backproject(task.world.render_view(view).to_frame())
                assert jittered is not None and clean is not None
                shifts[view].append(jittered - clean)
    finally:
        task.close()
    fwd, wrist = np.array(shifts["forward"]), np.array(shifts["wrist"])
    assert np.all(np.abs(fwd.std(0) / want - 1.0) < 0.10), fwd.std(0) / want
    # up close the wrist's centroid of a silhouette that the jaws cut measures ~0.9 of the shift
    assert np.all(np.abs(wrist.std(0) / want - 1.0) < 0.15), wrist.std(0) / want
    for axis in range(3):
        assert abs(np.corrcoef(fwd[:, axis], wrist[:, axis])[0, 1]) < 0.2  # views draw apart
        assert abs(np.corrcoef(fwd[:-1, axis], fwd[1:, axis])[0, 1]) < 0.2  # steps draw apart


def test_without_jitter_the_views_are_the_plain_render():
    task = GraspTask(TaskConfig(level="difficult,jitter=0,clip=0", object="box_cube_050"))
    try:
        task.reset(2)
        plain = task.world.render_view("forward")
        assert task.degrader.jitter(np.zeros(3), 0, view="forward").tolist() == [0.0, 0.0, 0.0]
        again = task.world.render_view("forward", target_offset=np.zeros(3))
        assert np.array_equal(plain.mask, again.mask) and np.array_equal(plain.depth, again.depth)
    finally:
        task.close()


# ------------------------------------------------------------------ the policy's motion model


def _pose(x, y, yaw=0.0):
    T = np.eye(4)
    T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    T[:2, 3] = x, y
    return T


def test_target_motion_calls_a_jittered_still_target_still_and_fits_a_moving_one():
    from devigrasp.policies.classical.motion import TargetMotion

    rng = np.random.default_rng(3)
    still, moving = TargetMotion(), TargetMotion()
    flags = []
    for k in range(60):
        t = 0.16 * k
        e = rng.normal(0.0, 0.01, 2)  # a fused estimate's centimetre of jitter
        still.update(t, _pose(1.5 + e[0], e[1]))
        moving.update(t, _pose(1.5 + e[0], 0.12 * t + e[1], 0.2 * t))
        flags.append(still.moving)
    assert not any(flags) and not still.velocity.any()
    assert moving.moving
    np.testing.assert_allclose(moving.velocity[:2], [0.0, 0.12], atol=0.02)
    assert abs(moving.yaw_rate - 0.2) < 0.02
    ahead = moving.predict(_pose(1.5, 0.0), 0.5)
    np.testing.assert_allclose(ahead[:2, 3], [1.5, 0.06], atol=0.011)
    assert still.predict(_pose(1.5, 0.0), 0.5)[1, 3] == 0.0


def test_a_plan_rides_the_tables_carry_not_the_objects_roll():
    """A moving target's plan rides the frame the table carries the object in (position and
    yaw): a handle the jaws nudge into a roll leaves the grasp where it was."""
    from devigrasp.policies.classical.geometry import pose
    from devigrasp.policies.classical.policy import _carried

    upright = pose((1.2, 0.3, 0.8), (0.0, 0.0, 0.7))
    rolled = pose((1.2, 0.3, 0.8), (1.1, -0.4, 0.7))
    np.testing.assert_allclose(_carried(rolled), _carried(upright), atol=1e-12)
    np.testing.assert_allclose(_carried(upright), upright, atol=1e-12)


def test_a_far_views_shrinking_range_error_is_not_motion():
    """Walking in, a far view's range error shrinks (here 18 cm over 3 s along the heading):
    with the heading given, only motion across it counts."""
    from devigrasp.policies.classical.motion import TargetMotion

    rng = np.random.default_rng(5)
    across, along = TargetMotion(), TargetMotion()
    for k in range(40):
        t = 0.16 * k
        bias = 0.18 * max(0.0, 1.0 - t / 3.0)
        e = rng.normal(0.0, 0.02, 2)
        across.update(t, _pose(1.5 + e[0], 0.1 * t + e[1]), heading=(1.0, 0.0))
        along.update(t, _pose(1.5 + bias + e[0], e[1]), heading=(1.0, 0.0))
        assert not along.moving, k
    assert across.moving


def test_the_gymnasium_env_takes_a_motion():
    from devigrasp.task.env import DeViGraspEnv

    env = DeViGraspEnv(level="none", objects="box_cube_050", n_grasps=8, motion="dq2")
    try:
        env.reset(seed=1)
        start = env.task.world.table_pose()
        for _ in range(3):
            env.step(np.zeros(9, dtype=np.float32))
        moved = math.hypot(env.task.world.table_pose()[0] - start[0], env.task.world.table_pose()[1] - start[1])
        assert moved > 0.15 * 3 * 0.16 * 0.9  # dq2: at least 0.15 m/s for three 0.16 s steps
    finally:
        env.close()
