"""Short physics runs of the whole-body controller in PyBullet (World: 2 ms physics, 100 Hz
controller, torques held). Each test states its scenario and tolerance."""

import math
from dataclasses import replace

import pytest

from devigrasp.cli.control_check import SCENARIOS, run_scenario


def test_stand_reach_tracks_ee_within_5mm_2deg():
    """Standing 1 s settle + 6 s: two EE reaches in the arm-base frame ((0.45, 0, 0.10) pitched
    0.5 rad, then (0.40, 0.15, 0.0) pitched 0.8 / yawed 0.3), each reached by minimum jerk over
    1 s and measured from 1.5 s after it starts: p95 error ≤ 5 mm and ≤ 2°; no fall."""
    sc = replace(SCENARIOS["stand_reach"], duration=6.0, goals=SCENARIOS["stand_reach"].goals[:2], measure=(0, 1e9))
    r = run_scenario(sc)
    assert not r["fell"]
    assert r["ee_pos_err_mm_p95"] <= 5.0 and r["ee_rot_err_deg_p95"] <= 2.0, r
    assert r["faults"] == 0


def test_trot_tracks_speed_within_10_percent():
    """Trot at 0.4 m/s on flat ground for 5 s (after 1 s standing): mean forward speed over
    the last 3 s within 10 % of 0.4 m/s, yaw rate within 0.04 rad/s of 0, roll/pitch < 0.1 rad."""
    sc = replace(SCENARIOS["trot_0.40"], duration=5.0, measure=(2.0, 1e9))
    r = run_scenario(sc)
    assert not r["fell"]
    assert abs(r["v_achieved"] - 0.4) <= 0.04, r
    assert abs(r["yaw_rate_achieved"]) <= 0.04
    assert r["max_roll_rad"] < 0.1 and r["max_pitch_rad"] < 0.1


def test_turn_tracks_yaw_rate_within_10_percent():
    """Trot in place turning at 0.6 rad/s for 4 s: mean yaw rate over the last 2 s within 10 %."""
    sc = replace(SCENARIOS["turn_0.6"], duration=4.0, measure=(2.0, 1e9))
    r = run_scenario(sc)
    assert not r["fell"] and abs(r["yaw_rate_achieved"] - 0.6) <= 0.06, r


def test_trot_with_ee_held_relative_to_trunk_within_15mm():
    """Trot at 0.22 m/s for 5 s holding the EE at (0.45, 0, 0.10), pitch 0.5 rad in the arm-base
    frame: p95 error relative to the arm base ≤ 15 mm."""
    sc = replace(SCENARIOS["trot_ee_hold"], duration=5.0, measure=(2.0, 1e9))
    r = run_scenario(sc)
    assert not r["fell"] and r["ee_pos_err_mm_p95"] <= 15.0, r


def test_forced_qp_failures_fall_back_safely(monkeypatch):
    """Standing, the QP is made to fail on 10 consecutive ticks: the bridge applies the held
    last-good torques instead (the robot stays up, trunk height within 3 cm) and reports 10
    faults, each naming QPFailure; control then resumes."""
    from controllers import RobotModel, WholeBodyController
    from devigrasp.sim.bridge import ControlBridge
    from devigrasp.sim import World, WorldConfig

    world = World(WorldConfig(object="box_cube_050", table_distance=80.0))
    try:
        world.reset(0)
        model = RobotModel(world.robot.urdf_path)
        ctrl = WholeBodyController(model)
        bridge = ControlBridge(world.client, world.robot_id, model)
        ctrl.reset(bridge.read())
        z = []
        for k in range(200):
            if 100 <= k < 110:
                ctrl.qp.fail_next = True
            act = bridge.tick(ctrl, k * 0.01)
            assert act.safe == (100 <= k < 110)
            world.step(None)
            z.append(bridge.state.base_pos[2])
        assert len(bridge.faults) == 10 and all("QPFailure" in f.error for f in bridge.faults)
        assert abs(z[-1] - z[99]) < 0.03 and min(z[100:]) > 0.45
    finally:
        world.close()


@pytest.mark.parametrize("name", ["rough", "slope", "stairs"])
def test_terrain_crossing_one_seed(name):
    """Seed 0 of each bench terrain (rough ±4 cm, 15° ramp to a 0.30 m landing, three 0.10 m
    steps): 3 m crossed without a fall, lateral drift under 0.5 m (~3 s wall each)."""
    r = run_scenario(SCENARIOS[name], seed=0)
    assert r["crossed"] and not r["fell"], r
    assert r["lateral_drift_m"] < 0.5


@pytest.mark.slow
@pytest.mark.parametrize("name", ["rough", "slope", "stairs"])
def test_terrain_crossing_ten_seeds(name):
    """The control-check figure: rough and slope crossed with all 10 seeds, stairs with ≥ 8."""
    crossed = sum(bool(run_scenario(SCENARIOS[name], seed=s)["crossed"]) for s in range(10))
    assert crossed >= (8 if name == "stairs" else 10), crossed


def test_gripper_closes_on_object_with_bounded_torque_and_reports_holding():
    """Standing, a static 40 mm box sits between the open jaws; closing stops the jaw on it
    (tip aperture 35–50 mm), the servo torque stays within the 4 N·m bound and the controller
    reports holding; reopening clears it."""
    import pybullet as pb

    from controllers import Command, RobotModel, WholeBodyController
    from devigrasp.sim.bridge import ControlBridge
    from devigrasp.sim import World, WorldConfig

    world = World(WorldConfig(object="box_cube_050", table_distance=80.0))
    try:
        world.reset(0)
        model = RobotModel(world.robot.urdf_path)
        ctrl = WholeBodyController(model)
        bridge = ControlBridge(world.client, world.robot_id, model)
        ctrl.reset(bridge.read())
        for k in range(100):  # settle, open
            bridge.tick(ctrl, k * 0.01)
            world.step(None)
        T = world.link_pose("grasp_point")
        c = world.client
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.01, 0.01, 0.02], physicsClientId=c)
        from controllers import matrix_to_rpy

        quat = pb.getQuaternionFromEuler(matrix_to_rpy(T[:3, :3]).tolist())
        pb.createMultiBody(0, col, -1, T[:3, 3].tolist(), quat, physicsClientId=c)
        p_ab, R_ab = model.ee_in_arm_base()
        ctrl.set_command(Command(ee_pos=p_ab, ee_rpy=matrix_to_rpy(R_ab), gripper_closed=True))
        torques = []
        for k in range(100, 250):
            bridge.tick(ctrl, k * 0.01)
            world.step(None)
            torques.append(abs(pb.getJointState(world.robot_id, world.joint_index("jointGripper"),
                                                physicsClientId=c)[3]))
        q = bridge.state.q[model.gripper_idx]
        assert 0.035 <= 0.1 * math.sin(abs(q)) <= 0.05, q
        assert ctrl.gripper_holding
        assert max(torques) <= 4.0 + 1e-6
        ctrl.set_command(Command(ee_pos=p_ab, ee_rpy=matrix_to_rpy(R_ab), gripper_closed=False))
        for k in range(250, 300):
            bridge.tick(ctrl, k * 0.01)
            world.step(None)
        assert not ctrl.gripper_holding
    finally:
        world.close()
