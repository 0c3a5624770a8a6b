"""``controller.*`` entries of ``devigrasp perf`` (medians, unit in the name).

- ``controller.wbc_tick_ms``: one ``WholeBodyController.step`` (gait, targets, QP) while
  trotting at 0.22 m/s on flat ground in PyBullet;
- ``controller.qp_solve_ms``: the placo QP solve alone, same ticks;
- ``controller.state_io_ms``: the bridge's batched state read + torque application;
- ``controller.physics_tick_ms``: one 10 ms ``World.step`` (5 × 2 ms substeps) while trotting;
- ``controller.loop_real_time_factor``: simulated / wall time of the whole loop (trotting);
- ``controller.dls_iter_ms``: one DLS IK iteration on the arm-only Z1 model;
- ``controller.dls_solve_ms``: DLS IK from home to a reachable pose to 0.1 mm.
"""

from __future__ import annotations

import time

import numpy as np


def run_benchmarks(repeats: int = 50) -> dict[str, float]:
    from controllers import (
        ArmKinematics,
        Command,
        DLSArmIK,
        RobotModel,
        WholeBodyController,
    )

    from ..sim.bridge import ControlBridge
    from ..sim import World, WorldConfig

    out: dict[str, float] = {}
    world = World(WorldConfig(object="box_cube_050", table_distance=80.0))
    try:
        world.reset(0)
        model = RobotModel(world.robot.urdf_path)
        ctrl = WholeBodyController(model, height=world.terrain.height)
        bridge = ControlBridge(world.client, world.robot_id, model, read_contacts=False)
        ctrl.reset(bridge.read())
        for k in range(100):  # settle
            bridge.tick(ctrl, k * 0.01)
            world.step(None)
        ctrl.set_command(Command(v=0.22))
        step, qp, io, phys = [], [], [], []
        n = max(200, 4 * repeats)
        t_loop = time.perf_counter()
        for k in range(n):
            bridge.tick(ctrl, k * 0.01)
            t0 = time.perf_counter()
            world.step(None)
            phys.append((time.perf_counter() - t0) * 1e3)
            step.append(ctrl.timing["step_ms"])
            qp.append(ctrl.timing["qp_ms"])
            io.append(bridge.io_ms)
        wall = time.perf_counter() - t_loop
        out["controller.wbc_tick_ms"] = float(np.median(step))
        out["controller.wbc_tick_p99_ms"] = float(np.percentile(step, 99))
        out["controller.qp_solve_ms"] = float(np.median(qp))
        out["controller.state_io_ms"] = float(np.median(io))
        out["controller.physics_tick_ms"] = float(np.median(phys))
        out["controller.loop_real_time_factor"] = n * 0.01 / wall
    finally:
        world.close()
    arm = ArmKinematics(model.urdf_path)
    ik = DLSArmIK(arm)
    q0 = np.array([0.0, 0.6, -0.9, 0.3, 0.0, 0.0])
    goal = arm.fk(np.array([0.3, 1.0, -1.2, 0.2, 0.1, 0.2]))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        ik.iterate(q0, goal)
        times.append((time.perf_counter() - t0) * 1e3)
    out["controller.dls_iter_ms"] = float(np.median(times))
    times = []
    for _ in range(max(5, repeats // 5)):
        t0 = time.perf_counter()
        ik.solve(goal, q0, iters=100, tol=1e-4)
        times.append((time.perf_counter() - t0) * 1e3)
    out["controller.dls_solve_ms"] = float(np.median(times))
    return out
