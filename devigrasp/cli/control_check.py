"""``devigrasp control-check``: standard whole-body-controller scenarios in PyBullet.

Each scenario runs the controller (``controllers.WholeBodyController``, 100 Hz) in a
``World`` (2 ms physics, 5 substeps per tick, torques held) and reports, per scenario:
``fell``, ``max_roll_rad``, ``max_pitch_rad``, ``v_cmd``, ``v_achieved``, ``yaw_rate_cmd``,
``yaw_rate_achieved``, ``ee_pos_err_mm_p95``, ``ee_rot_err_deg_p95``, ``wbc_ms_median``,
``wbc_ms_p99`` (the whole controller tick: gait + QP set-up + solve), ``qp_ms_median`` (the
solve alone), ``real_time_factor`` (simulated / wall time of the controller + physics + state
I/O loop), ``faults`` (ticks that fell back to the safe command); terrain crossings add
``trials`` and ``crossed``.

How figures are measured:

- The robot first stands 1 s (it settles from the spawn pose); nothing is measured then.
- ``v_achieved``: mean forward speed along the trunk heading, ``yaw_rate_achieved``: mean yaw
  rate, over the measuring window of the scenario (after the ramp-up, see ``measure``).
- EE errors: grasp-frame pose in the arm-base frame vs the commanded goal, from 0.5 s after
  each goal has finished moving (goals move by minimum-jerk over 1 s).
- A fall: |roll| or |pitch| > 0.8 rad, or the trunk less than 0.25 m above the terrain under
  the hips (not under the trunk: on stairs the trunk may be over a riser).
- A crossing: the trunk reaches x ≥ start + 3 m within the time limit without falling. A
  driver steers it: ω = clip(1.5·(atan2(−y, 1 m) − yaw), ±0.3 rad/s), as an operator or the
  grasp policy would; ``lateral_drift_m`` is the largest |y| reached.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controllers import (
    Command,
    GaitConfig,
    RobotModel,
    WholeBodyController,
    matrix_to_rpy,
    quat_to_matrix,
)
from controllers.model import rotation_angle, rpy_to_matrix, yaw_of

DT = 0.01
SETTLE = 1.0
HOME_GOAL = (np.array([0.35, 0.0, 0.30]), np.zeros(3))


def _min_jerk(s):
    s = min(1.0, max(0.0, s))
    return 10 * s**3 - 15 * s**4 + 6 * s**5


@dataclass
class Scenario:
    name: str
    duration: float
    """[s] after the 1 s settle"""
    terrain: str = "flat"
    v: Callable[[float], float] = lambda t: 0.0
    omega: Callable[[float], float] = lambda t: 0.0
    goals: list = field(default_factory=list)
    """[(t_start, pos, rpy)]: EE goals in the arm-base frame, each reached over 1 s"""
    measure: tuple[float, float] = (5.0, 1e9)
    """velocity-measuring window [s] (scenario time)"""
    payload: float = 0.0
    """[kg] attached in the gripper"""
    seeds: int = 1
    cross: float = 0.0
    """[m] distance to cross (terrain scenarios)"""
    gait: GaitConfig | None = None
    v_nominal: float = 0.0
    omega_nominal: float = 0.0
    arm: str = "qp"
    """arm controller: "qp" (EE task in the whole-body QP) or "dls" (DLS IK + arm joint task)"""
    steer: bool = False
    """a driver steers the yaw-rate command back to the line y = 0 (terrain crossings: the
    start yaw is ±0.1 rad and the landings are 3 m wide)"""
    lean_contact: bool = False
    """the World's ``lean_contact`` physics (``sim.WorldConfig``)"""


def _reach_sequence(t0=0.0, period=5.0):
    pts = [((0.45, 0.0, 0.10), (0.0, 0.5, 0.0)), ((0.40, 0.15, 0.0), (0.0, 0.8, 0.3)),
           ((0.50, -0.10, 0.20), (0.2, 0.2, -0.2)), ((0.35, 0.0, -0.10), (0.0, 1.2, 0.0))]
    return [(t0 + i * period, np.array(p), np.array(r)) for i, (p, r) in enumerate(pts)]


def _const(x):
    return lambda t: x


def _stand_trot_stand(t):
    return 0.3 if 3.0 <= t < 13.0 else 0.0


SCENARIOS: dict[str, Scenario] = {
    "stand_reach": Scenario("stand_reach", 20.0, goals=_reach_sequence()),
    "stand_reach_dls": Scenario("stand_reach_dls", 20.0, goals=_reach_sequence(), arm="dls"),
    "trot_0.22": Scenario("trot_0.22", 20.0, v=_const(0.22), v_nominal=0.22),
    "trot_0.40": Scenario("trot_0.40", 20.0, v=_const(0.40), v_nominal=0.40),
    "turn_0.6": Scenario("turn_0.6", 20.0, omega=_const(0.6), omega_nominal=0.6),
    "trot_ee_hold": Scenario("trot_ee_hold", 20.0, v=_const(0.22), v_nominal=0.22,
                             goals=[(0.0, np.array([0.45, 0.0, 0.10]), np.array([0.0, 0.5, 0.0]))]),
    "stand_trot_stand": Scenario("stand_trot_stand", 20.0, v=_stand_trot_stand, v_nominal=0.3, measure=(6.0, 13.0)),
    "payload_0.3kg": Scenario("payload_0.3kg", 20.0, v=lambda t: 0.22 if t >= 10.0 else 0.0, v_nominal=0.22,
                              measure=(14.0, 1e9), payload=0.3, goals=_reach_sequence(period=2.5)[:3]),
    "rough": Scenario("rough", 16.0, terrain="rough", v=_const(0.25), v_nominal=0.25, seeds=10, cross=3.0, steer=True),
    "slope": Scenario("slope", 20.0, terrain="slope", v=_const(0.25), v_nominal=0.25, seeds=10, cross=3.0, steer=True),
    "stairs": Scenario("stairs", 25.0, terrain="stairs", v=_const(0.2), v_nominal=0.2, seeds=10, cross=3.0,
                       gait=GaitConfig.stairs(), steer=True),
}


def _goal_at(goals, t):
    """EE goal at scenario time t (minimum-jerk between consecutive goals); (pos, rpy, settled)."""
    if not goals or t < goals[0][0]:
        return None
    prev_p, prev_r = HOME_GOAL
    for i, (ts, p, r) in enumerate(goals):
        nxt = goals[i + 1][0] if i + 1 < len(goals) else 1e9
        if ts <= t < nxt:
            s = _min_jerk(t - ts)
            settled = t - ts >= 1.5
            return prev_p + s * (p - prev_p), prev_r + s * (r - prev_r), settled
        prev_p, prev_r = p, r
    return None


def _world(sc: Scenario):
    from ..sim import World, WorldConfig

    return World(WorldConfig(terrain=sc.terrain, table_distance=80.0, table_landing_clearance=60.0,
                             object="box_cube_050", start_lateral=0.1, start_yaw=0.1, lean_contact=sc.lean_contact))


def _attach_payload(world, mass: float) -> int:
    import pybullet as pb

    c = world.client
    link = world.link_index("gripperStator")
    col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.02, 0.02, 0.02], physicsClientId=c)
    body = pb.createMultiBody(mass, col, -1, [0, 0, 5], physicsClientId=c)
    pb.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=c)  # a mass, not an obstacle
    st = pb.getLinkState(world.robot_id, link, computeForwardKinematics=True, physicsClientId=c)
    offset = world.robot.grasp_point_for_width(0.04)
    pos, quat = pb.multiplyTransforms(st[4], st[5], offset.tolist(), [0, 0, 0, 1])
    pb.resetBasePositionAndOrientation(body, pos, quat, physicsClientId=c)
    pb.createConstraint(world.robot_id, link, body, -1, pb.JOINT_FIXED, [0, 0, 0], offset.tolist(), [0, 0, 0],
                        physicsClientId=c)
    return body


def run_scenario(sc: Scenario, seed: int = 0, record: bool = False) -> dict:
    """Run one scenario with one seed; returns its figures (and the tracks if ``record``)."""
    from ..sim.bridge import ControlBridge

    world = _world(sc)
    try:
        world.reset(seed)
        terrain = world.terrain
        model = RobotModel(world.robot.urdf_path)
        ctrl = WholeBodyController(model, arm=sc.arm, height=terrain.height, gait=sc.gait)
        bridge = ControlBridge(world.client, world.robot_id, model, read_contacts=False)
        state = bridge.read(0.0)
        ctrl.reset(state)
        x_start = float(state.base_pos[0])
        if sc.payload > 0:
            _attach_payload(world, sc.payload)
        n_settle, n = int(SETTLE / DT), int(sc.duration / DT)
        hips = model.nominal_feet_base()[:, :2]
        tr = {k: [] for k in ("t", "v_cmd", "v", "w_cmd", "w", "ee_err", "ee_rot", "x", "y", "z_clear")}
        step_ms, qp_ms = [], []
        max_roll = max_pitch = 0.0
        fell = False
        crossed = False
        wall = 0.0
        for k in range(n_settle + n):
            t = (k - n_settle) * DT
            if t >= 0.0:
                goal = _goal_at(sc.goals, t)
                omega = sc.omega(t)
                if sc.steer:
                    st = bridge.state
                    yaw_now = yaw_of(quat_to_matrix(st.base_quat))
                    err = (math.atan2(-st.base_pos[1], 1.0) - yaw_now + math.pi) % (2 * math.pi) - math.pi
                    omega = max(-0.3, min(0.3, 1.5 * err))
                cmd = Command(ee_pos=None if goal is None else goal[0], ee_rpy=None if goal is None else goal[1],
                              v=sc.v(t), omega=omega, gripper_closed=sc.payload > 0)
                ctrl.set_command(cmd)
            else:
                goal = None
            w0 = time.perf_counter()
            bridge.tick(ctrl, k * DT)
            world.step(None)
            wall += time.perf_counter() - w0
            step_ms.append(ctrl.timing["step_ms"])
            qp_ms.append(ctrl.timing["qp_ms"])
            if t < 0.0:
                continue
            s = bridge.state
            R = quat_to_matrix(s.base_quat)
            roll, pitch, _ = matrix_to_rpy(R)
            yaw = yaw_of(R)
            under = terrain.height(s.base_pos[0] + math.cos(yaw) * hips[:, 0] - math.sin(yaw) * hips[:, 1],
                                   s.base_pos[1] + math.sin(yaw) * hips[:, 0] + math.cos(yaw) * hips[:, 1])
            z_clear = float(s.base_pos[2] - np.max(under))
            max_roll, max_pitch = max(max_roll, abs(roll)), max(max_pitch, abs(pitch))
            tr["t"].append(t)
            tr["v_cmd"].append(ctrl.command.v)
            tr["v"].append(math.cos(yaw) * s.base_lin_vel[0] + math.sin(yaw) * s.base_lin_vel[1])
            tr["w_cmd"].append(ctrl.command.omega)
            tr["w"].append(s.base_ang_vel[2])
            tr["x"].append(s.base_pos[0] - x_start)
            tr["y"].append(s.base_pos[1])
            tr["z_clear"].append(z_clear)
            if goal is not None and goal[2]:
                p, Rm = model.ee_in_arm_base()  # model holds this tick's measured state
                tr["ee_err"].append(1e3 * float(np.linalg.norm(p - goal[0])))
                tr["ee_rot"].append(math.degrees(rotation_angle(rpy_to_matrix(*goal[1]).T @ Rm)))
            else:
                tr["ee_err"].append(np.nan)
                tr["ee_rot"].append(np.nan)
            if abs(roll) > 0.8 or abs(pitch) > 0.8 or z_clear < 0.25:
                fell = True
                break
            if sc.cross and s.base_pos[0] - x_start >= sc.cross:
                crossed = True
                break
        t_arr = np.array(tr["t"])
        win = (t_arr >= sc.measure[0]) & (t_arr < sc.measure[1])
        ee = np.array(tr["ee_err"])
        er = np.array(tr["ee_rot"])
        out = {
            "scenario": sc.name, "terrain": sc.terrain, "seed": seed, "fell": fell,
            "max_roll_rad": round(max_roll, 4), "max_pitch_rad": round(max_pitch, 4),
            "v_cmd": sc.v_nominal, "v_achieved": round(float(np.mean(np.array(tr["v"])[win])), 4) if win.any() else None,
            "yaw_rate_cmd": sc.omega_nominal,
            "yaw_rate_achieved": round(float(np.mean(np.array(tr["w"])[win])), 4) if win.any() else None,
            "ee_pos_err_mm_p95": round(float(np.nanpercentile(ee, 95)), 2) if np.isfinite(ee).any() else None,
            "ee_rot_err_deg_p95": round(float(np.nanpercentile(er, 95)), 2) if np.isfinite(er).any() else None,
            "wbc_ms_median": round(float(np.median(step_ms)), 4), "wbc_ms_p99": round(float(np.percentile(step_ms, 99)), 4),
            "qp_ms_median": round(float(np.median(qp_ms)), 4),
            "real_time_factor": round(len(step_ms) * DT / wall, 2), "faults": len(bridge.faults),
            "distance_m": round(float(tr["x"][-1]) if tr["x"] else 0.0, 3),
            "lateral_drift_m": round(float(np.max(np.abs(tr["y"]))) if tr["y"] else 0.0, 3),
        }
        if sc.cross:
            out["crossed"] = crossed and not fell
        if record:
            out["tracks"] = {k: np.asarray(v).tolist() for k, v in tr.items()}
        return out
    finally:
        world.close()


def _aggregate(sc: Scenario, runs: list[dict]) -> dict:
    if len(runs) == 1:
        row = dict(runs[0])
        row.pop("tracks", None)
        if sc.cross:
            row["trials"], row["crossed"] = 1, int(bool(row["crossed"]))
        return row
    row = {"scenario": sc.name, "terrain": sc.terrain, "fell": sum(r["fell"] for r in runs),
           "trials": len(runs), "crossed": sum(bool(r.get("crossed")) for r in runs)}
    for key in ("max_roll_rad", "max_pitch_rad"):
        row[key] = max(r[key] for r in runs)
    row["v_cmd"], row["yaw_rate_cmd"] = sc.v_nominal, sc.omega_nominal
    for key in ("v_achieved", "yaw_rate_achieved", "wbc_ms_median", "qp_ms_median", "real_time_factor"):
        vals = [r[key] for r in runs if r[key] is not None]
        row[key] = round(float(np.mean(vals)), 4) if vals else None
    row["wbc_ms_p99"] = max(r["wbc_ms_p99"] for r in runs)
    row["ee_pos_err_mm_p95"] = row["ee_rot_err_deg_p95"] = None
    row["faults"] = sum(r["faults"] for r in runs)
    row["failed_seeds"] = [r["seed"] for r in runs if not r.get("crossed")]
    row["distance_m_min"] = min(r["distance_m"] for r in runs)
    row["lateral_drift_m_max"] = max(r["lateral_drift_m"] for r in runs)
    return row


def _plot(sc: Scenario, runs: list[dict], plots_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for r in runs:
        tr = r["tracks"]
        ax[0].plot(tr["t"], tr["v"], lw=0.8, alpha=0.8)
        ax[1].plot(tr["t"], tr["w"], lw=0.8, alpha=0.8)
        ax[2].plot(tr["t"], tr["ee_err"] if sc.goals else tr["x"], lw=0.8)
    tr = runs[0]["tracks"]
    ax[0].plot(tr["t"], tr["v_cmd"], "k--", label="commanded")
    ax[1].plot(tr["t"], tr["w_cmd"], "k--", label="commanded")
    ax[0].set_ylabel("forward v [m/s]")
    ax[1].set_ylabel("yaw rate [rad/s]")
    ax[2].set_ylabel("EE error [mm]" if sc.goals else "x travelled [m]")
    ax[2].set_xlabel("t [s]")
    ax[0].legend(loc="lower right")
    ax[0].set_title(f"{sc.name}: commanded (dashed) vs achieved")
    fig.tight_layout()
    plots_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(plots_dir / f"{sc.name}.png", dpi=90)
    plt.close(fig)


def run_control_check(scenarios=None, seeds: int = 10, json_path=None, plots_dir=None, quick: bool = False,
                      progress: bool = False, lean_contact: bool = False) -> list[dict]:
    """Run the scenarios (default: all) and return one row per scenario.

    ``seeds`` sets the trials of the terrain crossings; ``quick`` shortens every scenario to
    5 s and the crossings to 2 seeds (a smoke run, not the reported figures); ``lean_contact``
    runs them on the World's ``lean_contact`` physics.
    """
    names = list(SCENARIOS) if scenarios is None else list(scenarios)
    unknown = sorted(set(names) - set(SCENARIOS))
    if unknown:
        raise ValueError(f"unknown scenarios {unknown}; valid: {', '.join(SCENARIOS)}")
    rows = []
    for name in names:
        sc = SCENARIOS[name]
        if lean_contact:
            from dataclasses import replace

            sc = replace(sc, lean_contact=True)
        if quick:
            from dataclasses import replace

            sc = replace(sc, duration=min(sc.duration, 6.0), measure=(3.0, 1e9))
        n_seeds = (min(seeds, 2) if quick else seeds) if sc.cross else 1
        runs = [run_scenario(sc, seed, record=plots_dir is not None) for seed in range(n_seeds)]
        row = _aggregate(sc, runs)
        if plots_dir is not None:
            _plot(sc, runs, Path(plots_dir))
        rows.append(row)
        if progress:
            print(json.dumps(row), file=sys.stderr, flush=True)
    if json_path is not None:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(rows, indent=2))
    return rows


COLUMNS = ("scenario", "fell", "max_roll_rad", "max_pitch_rad", "v_cmd", "v_achieved", "yaw_rate_cmd",
           "yaw_rate_achieved", "ee_pos_err_mm_p95", "ee_rot_err_deg_p95", "wbc_ms_median", "wbc_ms_p99",
           "real_time_factor", "trials", "crossed")


def format_table(rows: list[dict]) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in rows:
        lines.append("| " + " | ".join("" if r.get(c) is None else str(r.get(c)) for c in COLUMNS) + " |")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, help="write the per-scenario rows to this JSON file")
    parser.add_argument("--plots", type=Path, help="write commanded-vs-achieved plots (PNG) here")
    parser.add_argument("--scenarios", type=lambda s: s.split(","),
                        help=f"comma-separated subset of: {', '.join(SCENARIOS)}")
    parser.add_argument("--seeds", type=int, default=10, help="seeds per terrain crossing (default 10)")
    parser.add_argument("--quick", action="store_true", help="short smoke run (5 s, 2 seeds)")
    parser.add_argument("--lean-contact", action="store_true",
                        help="on the World's lean_contact physics (no rolling friction, 5 mm contact margin)")


def main(args: argparse.Namespace) -> int:
    rows = run_control_check(args.scenarios, args.seeds, args.json, args.plots, args.quick, progress=True,
                             lean_contact=args.lean_contact)
    print(format_table(rows))
    return 0
