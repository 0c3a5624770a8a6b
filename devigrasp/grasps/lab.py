"""Fixed-base grasp lab: does the Z1 lift a library object with a given execution profile?

``python -m devigrasp.grasps.lab --object NAME | --category CAT | --all [--trials N] [--json FILE]``

Per trial (``run_trial``): ``World.reset(seed)`` places the object (random table height
0.25–0.75 m, position and yaw); the robot's trunk is pinned level by a fixed constraint at
stand height with the arm base ``standoff`` (0.42 m) behind the object in x, the legs held in
the stand pose (their collisions with the table are switched off: the lab studies the grasp,
not where the feet meet the table). The arm joints are position-controlled to DLS IK solutions
(``controllers.DLSArmIK`` on the ``grasp_point`` frame, warm-started along each path), the
gripper by its servo exactly as ``bridge.ControlBridge.apply`` drives it. Physics is the
World's (2 ms steps, 20 solver iterations).

The candidate is chosen as the classical policy chooses it: the object's shipped candidates,
each realised with ``profiles.profile_for`` (or an override), scored
``0.3·quality + 0.4·top + 0.2·clearance + 0.1·nearness`` (+ the profile's tilt preference),
the best one whose grasp and pre-grasp are both reachable (IK within 5 mm / 0.05 rad).

Phases: joint-space move to the pre-grasp (``pregrasp`` 0.10 m back along the approach,
gripper open to ``profile.open_angle(width)``) → straight advance to the grasp at
``approach_speed`` → close (target 0 at ``profile.close_torque``) for ``close_time`` → lift
straight up ``lift`` (0.10 m) at ``lift_speed`` → hold ``hold_time`` (2 s).

Outcome (``TrialResult.outcome``):

- ``lifted``: at the end the object is ≥ ``lift − 0.03`` m above its start and within 5 cm of
  the grasp point;
- ``unreachable``: no candidate reachable;
- ``knocked``: before closing, the object moved > 15 mm or tilted > 10° (the approach hit it);
- ``missed``: the jaw closed fully (nothing between the pads) or the object never rose 3 cm;
- ``dropped``: it rose, but fell or slid out before the end of the hold.

``TrialResult`` also records the rotation of the object in the hand after the lift
(``tilt_deg``: how much it turned while pinched) and the slip (``lift − rise``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import Counter
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pybullet as pb

from . import profiles as GP
from .cache import grasps_for
from .grasp_set import NoGraspFound, pose_matrix
from ..sim import World, WorldConfig
from ..sim import objects as O

OUTCOMES = ("lifted", "missed", "dropped", "knocked", "unreachable")


@dataclass(frozen=True)
class LabConfig:
    """Lab settings (lengths [m], times [s], speeds [m/s])."""

    standoff: float = 0.42
    """Object origin ahead of the arm base, in x."""
    pregrasp: float = 0.10
    approach_speed: float = 0.12
    """The policy's 0.02 m per 0.16 s step."""
    close_time: float = 1.0
    lift: float = 0.10
    lift_speed: float = 0.09
    hold_time: float = 2.0
    arm_gain: float = 0.1
    arm_force: float = 60.0
    pose_noise: float = 0.0
    """Uniform ± error [m] added to the object position the candidate is planned on."""
    profile: str = "current"
    """``current`` (``profiles.profile_for``) or ``baseline`` (the pre-study values)."""
    overrides: tuple = ()
    """(field, value) pairs applied to every trial's profile (the sweeps)."""
    max_candidates: int = 64
    score_weights: tuple = GP.PLAN_WEIGHTS
    """Candidate score weights of quality, top-down, clearance and nearness (``profiles.PLAN_WEIGHTS``)."""
    jaw_spinning_friction: float | None = None
    """Override the jaws' spinning friction (World: 0.002) for a physics study; None keeps it."""
    lean_contact: bool = False
    """The World's ``lean_contact`` physics (``sim.WorldConfig``)."""


@dataclass
class TrialResult:
    object: str
    category: str
    seed: int
    outcome: str
    candidate: int = -1
    width: float = 0.0
    approach_down: float = 0.0
    pinch_x: float = 0.0
    """Where the contact midpoint sat along the jaws (gripperStator x) [m]."""
    pinch_height: float = 0.0
    """Contact midpoint above the resting plane [m]."""
    pinch_depth: float = 0.0
    """How far the object extends from the midpoint toward the palm [m]."""
    profile: dict = field(default_factory=dict)
    table_height: float = 0.0
    gripper_q: float = 0.0
    """Jaw angle [rad] at the end of the close."""
    rise: float = 0.0
    """Object height gain [m] at the end of the hold."""
    moved_before_close: float = 0.0
    """[m]"""
    tilt_deg: float = 0.0
    """Object rotation [deg] between the end of the close and the end of the hold."""
    seconds: float = 0.0

    @property
    def lifted(self) -> bool:
        return self.outcome == "lifted"


def _rotation_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    Rr = Ra.T @ Rb
    return math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(Rr) - 1) / 2))))


class GraspLab:
    """One World with the robot pinned; ``run_trial(name, seed)`` per trial."""

    def __init__(self, config: LabConfig | None = None,
                 profile_fn: Callable[[object, float], GP.GraspProfile] | None = None):
        from controllers import ArmKinematics, DLSArmIK

        self.cfg = config or LabConfig()
        if profile_fn is None:
            profile_fn = GP.baseline_for if self.cfg.profile == "baseline" else GP.profile_for
        self.profile_fn = profile_fn
        self.world = World(WorldConfig(lean_contact=self.cfg.lean_contact))
        self.ik = DLSArmIK(ArmKinematics(self.world.robot.urdf_path), lam=0.05)
        self.q_home = np.array([self.world.robot.arm_home[j] for j in self.world.robot.arm_joints])
        self.weights = self.cfg.score_weights
        self._grasps: dict[str, object] = {}

    def close(self) -> None:
        self.world.close()

    # -- helpers --------------------------------------------------------------------------
    def profile(self, spec, width: float) -> GP.GraspProfile:
        p = self.profile_fn(spec, width)
        if self.cfg.overrides:
            p = p.with_(**dict(self.cfg.overrides))
        return p

    def _setup(self, name: str, seed: int):
        w = self.world
        c = w.client
        w.reset(seed, object_name=name)
        op = np.array(w.layout.object_position)
        off = w.robot.arm_base_offset
        base = [op[0] - self.cfg.standoff - off[0], op[1], w.robot.stand_height]
        pb.resetBasePositionAndOrientation(w.robot_id, base, [0, 0, 0, 1], physicsClientId=c)
        self._cid = pb.createConstraint(w.robot_id, -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0], [0, 0, 0], base,
                                        physicsClientId=c)
        pb.changeConstraint(self._cid, maxForce=1e5, physicsClientId=c)
        for j, q in zip(self.arm, self.q_home):
            pb.resetJointState(w.robot_id, j, q, physicsClientId=c)
        for link in range(pb.getNumJoints(w.robot_id, physicsClientId=c)):
            lname = pb.getJointInfo(w.robot_id, link, physicsClientId=c)[12].decode()
            if lname.startswith(("FR", "FL", "RR", "RL")):
                pb.setCollisionFilterPair(w.robot_id, w.table_id, link, -1, 0, physicsClientId=c)
        if self.cfg.jaw_spinning_friction is not None:
            for link in ("gripperStator", "gripperMover"):
                pb.changeDynamics(w.robot_id, w.link_index(link), spinningFriction=self.cfg.jaw_spinning_friction,
                                  physicsClientId=c)
        T_ab = np.eye(4)
        T_ab[:3, 3] = w.link_pose(w.robot.arm_base_link)[:3, 3]
        return T_ab

    @property
    def arm(self):
        return [self.world.joint_index(n) for n in self.world.robot.arm_joints]

    def _reach(self, T, q0, tol=(0.005, 0.05)):
        for seed in (q0, self.q_home):
            q, _ = self.ik.solve(T, seed, 100, 1e-4)
            e = self.ik.error(q, T)
            if np.linalg.norm(e[:3]) < tol[0] and np.linalg.norm(e[3:]) < tol[1]:
                return q
        return None

    def _grasps_of(self, spec):
        if spec.name not in self._grasps:
            try:
                self._grasps[spec.name] = grasps_for(spec)
            except NoGraspFound:
                self._grasps[spec.name] = None
        return self._grasps[spec.name]

    def choose(self, spec, T_ab: np.ndarray, T_obj: np.ndarray):
        """(index, T_grasp_armbase, T_pre_armbase, q_grasp, q_pre, width, profile) or None."""
        G = self._grasps_of(spec)
        if G is None:
            return None
        wq, wt, wc, wn = self.weights
        T_ab_obj = np.linalg.inv(T_ab) @ T_obj
        ee = self.ik.arm.fk(self.q_home)[:3, 3]
        rows = []
        for i in range(min(len(G), self.cfg.max_candidates)):
            width = float(G.widths[i])
            prof = self.profile(spec, width)
            pinch = T_ab_obj @ G.poses[i]
            T_e, ok = prof.execution_pose(G.poses[i], width, spec.size)
            T_gp = T_ab_obj @ T_e
            down = -T_gp[2, 0]
            top = max(0.0, down)
            clear = min(1.0, max(0.0, (pinch[2, 3] - T_ab_obj[2, 3]) / 0.03))
            near = math.exp(-np.linalg.norm(T_gp[:3, 3] - ee) / 0.3)
            score = wq * float(G.scores[i]) + wt * top + wc * clear + wn * near
            score += prof.tilt_weight * prof.tilt_score(down) - (0.0 if ok else 1.0)  # as the policy
            rows.append((ok, score, i, T_gp, width, prof))
        rows.sort(key=lambda r: -r[1])
        for ok, score, i, T_gp, width, prof in rows:
            q = self._reach(T_gp, self.q_home)
            if q is None:
                continue
            pre = T_gp.copy()
            pre[:3, 3] -= self.cfg.pregrasp * T_gp[:3, 0]
            qp = self._reach(pre, q)
            if qp is None:
                continue
            return i, T_gp, pre, q, qp, width, prof
        return None

    def _drive(self, q_arm, g_target, torque, seconds):
        w, c = self.world, self.world.client
        n = max(1, int(round(seconds / w.config.control_dt)))
        arm = self.arm
        legs = [w.joint_index(j) for j in w.robot.leg_joints]
        leg_q = [w.robot.stand_leg_pose[j] for j in w.robot.leg_joints]
        grip = w.joint_index(w.robot.gripper_joint)
        for _ in range(n):
            pb.setJointMotorControlArray(w.robot_id, arm, pb.POSITION_CONTROL, targetPositions=list(q_arm),
                                         forces=[self.cfg.arm_force] * 6, positionGains=[self.cfg.arm_gain] * 6,
                                         physicsClientId=c)
            pb.setJointMotorControlArray(w.robot_id, legs, pb.POSITION_CONTROL, targetPositions=leg_q,
                                         forces=[200.0] * len(legs), physicsClientId=c)
            pb.setJointMotorControl2(w.robot_id, grip, pb.POSITION_CONTROL, targetPosition=g_target, force=torque,
                                     positionGain=0.1, velocityGain=1.0, physicsClientId=c)
            w.step(None)

    def _path(self, T_from, T_to, q0, speed, g, torque):
        """Straight Cartesian line, IK warm-started waypoint to waypoint."""
        dt = self.world.config.control_dt
        dist = float(np.linalg.norm(T_to[:3, 3] - T_from[:3, 3]))
        n = max(2, int(math.ceil(dist / (speed * dt * 4))))
        q = q0
        for k in range(1, n + 1):
            T = T_from.copy()
            T[:3, 3] = T_from[:3, 3] + (T_to[:3, 3] - T_from[:3, 3]) * k / n
            q, _ = self.ik.solve(T, q, 30, 1e-4)
            self._drive(q, g, torque, 4 * dt)
        return q

    def _object_T(self):
        pos, quat = self.world.object_pose()
        return pose_matrix(pos, quat)

    def _com_z(self) -> float:
        return float(pb.getBasePositionAndOrientation(self.world.object.body_id, physicsClientId=self.world.client)[0][2])

    # -- a trial ----------------------------------------------------------------------------
    def run_trial(self, name: str, seed: int) -> TrialResult:
        t0 = time.perf_counter()
        w, c = self.world, self.world.client
        spec = O.resolve_object(name)
        T_ab = self._setup(name, seed)
        res = TrialResult(spec.name, spec.category, int(seed), "unreachable", table_height=w.layout.table_height)
        try:
            T_obj0 = self._object_T()
            com0 = self._com_z()
            T_plan = T_obj0.copy()
            if self.cfg.pose_noise > 0:
                rng = np.random.default_rng(10_000 + seed)
                T_plan[:3, 3] += rng.uniform(-self.cfg.pose_noise, self.cfg.pose_noise, 3)
            plan = self.choose(spec, T_ab, T_plan)
            if plan is None:
                return res
            i, T_gp, T_pre, q_g, q_pre, width, prof = plan
            res.candidate, res.width, res.approach_down = int(i), width, float(-T_gp[2, 0])
            res.profile = asdict(prof)
            G = self._grasps_of(spec)
            res.pinch_x = prof.pinch_x_for(G.poses[i], width, spec.size)[0]
            res.pinch_height, res.pinch_depth, _ = GP.candidate_geometry(G.poses[i], spec.size)
            g_open = prof.open_angle(width)
            grip = w.joint_index(w.robot.gripper_joint)
            # settle the object, open, then the pre-grasp along the joint-space line from home
            self._drive(self.q_home, g_open, 4.0, 0.3)
            for s in np.linspace(0, 1, 25)[1:]:
                self._drive(self.q_home + (q_pre - self.q_home) * s, g_open, 4.0, 0.04)
            self._drive(q_pre, g_open, 4.0, 0.3)
            q = self._path(T_pre, T_gp, q_pre, self.cfg.approach_speed, g_open, 4.0)
            self._drive(q, g_open, 4.0, 0.15)
            T_obj1 = self._object_T()
            moved = float(np.linalg.norm(T_obj1[:3, 3] - T_obj0[:3, 3]))
            res.moved_before_close = moved
            if moved > 0.015 or _rotation_deg(T_obj0[:3, :3], T_obj1[:3, :3]) > 10.0:
                res.outcome = "knocked"
                return res
            self._drive(q, 0.0, prof.close_torque, self.cfg.close_time)
            res.gripper_q = float(pb.getJointState(w.robot_id, grip, physicsClientId=c)[0])
            T_closed = self._object_T()
            z0 = com0
            T_lift = T_gp.copy()
            T_lift[2, 3] += self.cfg.lift
            q = self._path(T_gp, T_lift, q, self.cfg.lift_speed, 0.0, prof.close_torque)
            rise_mid = self._com_z() - z0
            self._drive(q, 0.0, prof.close_torque, self.cfg.hold_time)
            T_end = self._object_T()
            res.rise = self._com_z() - z0
            res.tilt_deg = _rotation_deg(T_closed[:3, :3], T_end[:3, :3])
            gp = w.link_pose(w.robot.grasp_frame)[:3, 3]
            # distance from the grasp point to the object (its bounding box centre)
            centre = T_end[:3, :3] @ np.array([0, 0, spec.size[2] / 2]) + T_end[:3, 3]
            near = np.linalg.norm(gp - centre) < 0.05 + 0.5 * max(spec.size)
            if abs(res.gripper_q) < 0.02 or max(rise_mid, res.rise) < 0.03:
                res.outcome = "missed"
            elif res.rise >= self.cfg.lift - 0.03 and near:
                res.outcome = "lifted"
            else:
                res.outcome = "dropped"
            return res
        finally:
            pb.removeConstraint(self._cid, physicsClientId=c)
            res.seconds = round(time.perf_counter() - t0, 2)


# --------------------------------------------------------------------------------------- study


def run_study(names: Sequence[str], trials: int, config: LabConfig | None = None, first_seed: int = 0,
              progress: Callable[[TrialResult], None] | None = None) -> list[TrialResult]:
    lab = GraspLab(config)
    out = []
    try:
        for name in names:
            for seed in range(first_seed, first_seed + trials):
                r = lab.run_trial(name, seed)
                out.append(r)
                if progress:
                    progress(r)
    finally:
        lab.close()
    return out


def summarize(results: Sequence[TrialResult]) -> dict:
    """Per object and per category: trials, lifted, rate and the failure counts."""
    def block(rs):
        modes = Counter(r.outcome for r in rs)
        n = len(rs)
        return {"trials": n, "lifted": modes["lifted"], "rate": modes["lifted"] / n if n else 0.0,
                **{m: modes[m] for m in OUTCOMES if m != "lifted"},
                "mean_tilt_deg": float(np.mean([r.tilt_deg for r in rs if r.lifted])) if modes["lifted"] else None}

    objs, cats = {}, {}
    for r in results:
        objs.setdefault(r.object, []).append(r)
        cats.setdefault(r.category, []).append(r)
    return {"objects": {k: block(v) for k, v in objs.items()}, "categories": {k: block(v) for k, v in cats.items()},
            "overall": block(list(results))}


def format_table(summary: dict) -> str:
    lines = [f"{'':<24} {'lift':>9} {'rate':>6}  missed dropped knocked unreach  tilt°"]

    def row(name, b):
        tilt = f"{b['mean_tilt_deg']:5.1f}" if b["mean_tilt_deg"] is not None else "    -"
        return (f"{name:<24} {b['lifted']:>4}/{b['trials']:<4} {100 * b['rate']:5.0f}%  {b['missed']:>6} "
                f"{b['dropped']:>7} {b['knocked']:>7} {b['unreachable']:>7}  {tilt}")

    for k, b in summary["objects"].items():
        lines.append(row(k, b))
    lines.append("-" * 78)
    for k, b in sorted(summary["categories"].items()):
        lines.append(row(f"[{k}]", b))
    lines.append(row("overall", summary["overall"]))
    return "\n".join(lines)


def _parse_override(s: str):
    k, _, v = s.partition("=")
    if k not in GP.GraspProfile.__dataclass_fields__ or not v:
        raise argparse.ArgumentTypeError(f"--set wants FIELD=VALUE with FIELD in {list(GP.GraspProfile.__dataclass_fields__)}")
    return k, float(v)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m devigrasp.grasps.lab", description=__doc__.split("\n\n")[0])
    which = ap.add_mutually_exclusive_group(required=True)
    which.add_argument("--object", action="append", metavar="NAME")
    which.add_argument("--category", action="append", choices=O.CATEGORIES)
    which.add_argument("--all", action="store_true")
    ap.add_argument("--trials", type=int, default=12)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--json", type=Path, help="write every trial and the summary here")
    ap.add_argument("--profile", choices=("current", "baseline"), default="current",
                    help="current: profiles.profile_for; baseline: the pre-study execution")
    ap.add_argument("--set", action="append", type=_parse_override, default=[], metavar="FIELD=VALUE",
                    help="override a GraspProfile field for every trial (repeatable)")
    ap.add_argument("--standoff", type=float, default=LabConfig.standoff)
    ap.add_argument("--pose-noise", type=float, default=0.0)
    ap.add_argument("--jaw-spinning-friction", type=float, default=None,
                    help="physics study: the jaws' spinning friction (the World sets 0.002)")
    ap.add_argument("--lean-contact", action="store_true",
                    help="physics study: the World's lean_contact (no rolling friction, 5 mm contact margin)")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    if a.all:
        names = [s.name for s in O.object_library()]
    elif a.category:
        names = [s.name for s in O.object_library() if s.category in a.category]
    else:
        names = a.object
    cfg = LabConfig(standoff=a.standoff, pose_noise=a.pose_noise, profile=a.profile, overrides=tuple(a.set),
                    jaw_spinning_friction=a.jaw_spinning_friction, lean_contact=a.lean_contact)

    def show(r: TrialResult):
        if not a.quiet:
            print(f"  {r.object:<22} seed {r.seed:>3} {r.outcome:<11} cand {r.candidate:>3} w {r.width * 1000:4.0f} mm "
                  f"down {r.approach_down:4.2f} px {r.pinch_x * 1000:3.0f} h {r.pinch_height * 1000:3.0f} "
                  f"d {r.pinch_depth * 1000:3.0f} q {r.gripper_q:5.2f} rise {r.rise:6.3f} tilt {r.tilt_deg:5.1f}° "
                  f"moved {r.moved_before_close * 1000:4.1f} mm  ({r.seconds:.1f} s)", flush=True)

    t0 = time.perf_counter()
    results = run_study(names, a.trials, cfg, a.first_seed, show)
    summary = summarize(results)
    print(format_table(summary))
    print(f"{len(results)} trials in {time.perf_counter() - t0:.0f} s (profile {a.profile}, overrides {dict(a.set)})")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps({"config": asdict(cfg), "summary": summary,
                                      "trials": [asdict(r) for r in results]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
