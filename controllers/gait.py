"""Gait: a trot/stand scheduler with a gait clock, a Raibert foothold planner that reads the
terrain height map, and swing trajectories with position, velocity and acceleration.

Leg order everywhere here is the controller's, ``RobotSpec.leg_names`` (FL, FR, RL, RR).

Trot (defaults): period 0.5 s, duty 0.6, FL/RR at phase 0, FR/RL at phase 0.5, step height
0.08 m. A leg is in stance while its phase ``(φ + offset) mod 1 < duty``. Because duty > 0.5
there are two all-stance windows per cycle, φ ∈ [0, duty − 0.5) and [0.5, duty) for the
offsets (0, 0.5): the scheduler stops (trot → stand) only by freezing the clock at the start of
one (once the ramped velocity is near zero), and starts (stand → trot) from there, so no foot is
ever dropped or lifted mid-swing. Velocity and yaw-rate references ramp at ``accel`` and
``yaw_accel``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError

HeightFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""Terrain height map ``h(x, y)`` [m], vectorised over numpy arrays (world frame)."""


def flat_ground(x, y):
    return np.zeros(np.broadcast(np.asarray(x), np.asarray(y)).shape)


@dataclass
class GaitConfig:
    period: float = 0.5
    """[s] one gait cycle"""
    duty: float = 0.6
    """stance fraction of a cycle, in (0.5, 1)"""
    offsets: tuple[float, ...] = (0.0, 0.5, 0.5, 0.0)
    """phase offset per leg (FL, FR, RL, RR)"""
    step_height: float = 0.08
    """[m] swing apex above the highest terrain point along the swing"""
    apex_at: float = 0.5
    """fraction of the swing at which the apex is reached"""
    xy_delay: float = 0.0
    """fraction of the swing the foot lifts before moving horizontally (stairs: 0.25)"""
    raibert_gain: float = 0.25
    """[s] foothold correction per m/s of velocity error (achieved − commanded); ≈ √(z/g). At
    0.1 s the robot strafed off the stairs (1.2 m in 1.5 m of climb); 0.25 s kept it within 0.25 m"""
    max_step: float = 0.18
    """[m] foothold distance from the nominal one, clipped"""
    edge_clearance: float = 0.0
    """[m] keep footholds this far from height discontinuities (stairs: 0.09)"""
    accel: float = 0.6
    """[m/s²] ramp of the forward velocity reference"""
    yaw_accel: float = 2.0
    """[rad/s²] ramp of the yaw-rate reference"""
    start_threshold: float = 0.01
    """|v| [m/s] above which the robot trots; below it and ``start_threshold_omega`` it stands.
    A command deadband: a learned policy never outputs an exact zero, and at the former 1e-3
    (both) its creep of a few mm/s and a few cm/s of yaw kept the robot trotting in place while
    the hand sought a pre-grasp, which shook the arm base by ±1 cm laterally and in height
    (measured in a pointer teacher's trace, flat ground): no 1 cm pose tolerance was ever met.
    The classical policies command exact zeros, and speeds well above both while they walk
    (their approach hands over to the alignment at ≥ 0.018 m/s or ≥ 0.12 rad/s)."""
    start_threshold_omega: float = 0.05
    """|ω| [rad/s] above which the robot trots (see ``start_threshold``)"""
    leash_pos: float = 0.05
    """[m] the base reference never runs further ahead of the measured base"""
    leash_yaw: float = 0.1
    """[rad]"""

    def __post_init__(self):
        if not 0.5 < self.duty < 1.0:
            raise ConfigError(f"duty must be in (0.5, 1), got {self.duty}")
        if self.period <= 0:
            raise ConfigError(f"period must be > 0 s, got {self.period}")
        if len(self.offsets) != 4:
            raise ConfigError(f"offsets needs one phase per leg (4), got {self.offsets}")
        if not 0.0 <= self.xy_delay < self.apex_at < 1.0:
            raise ConfigError(f"need 0 <= xy_delay < apex_at < 1, got {self.xy_delay}, {self.apex_at}")
        if self.start_threshold < 0 or self.start_threshold_omega < 0:
            raise ConfigError(f"start thresholds must be >= 0, got {self.start_threshold}, "
                              f"{self.start_threshold_omega}")

    @property
    def swing_time(self) -> float:
        return (1.0 - self.duty) * self.period

    @property
    def stance_time(self) -> float:
        return self.duty * self.period

    @classmethod
    def stairs(cls) -> GaitConfig:
        """Slower trot for stairs (ROBOT-NOTES): period 0.7 s, swing 0.28 s, lift before
        moving forward, apex at 40 %, clearance 0.10 m, footholds 9 cm from riser edges."""
        return cls(period=0.7, duty=0.6, step_height=0.10, apex_at=0.4, xy_delay=0.25, edge_clearance=0.09)


def min_jerk(s: float) -> tuple[float, float, float]:
    """Minimum-jerk profile on s ∈ [0, 1]: value, d/ds, d²/ds²."""
    if s <= 0.0:
        return 0.0, 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0, 0.0
    s2, s3 = s * s, s * s * s
    return 10 * s3 - 15 * s2 * s2 + 6 * s3 * s2, 30 * s2 - 60 * s3 + 30 * s2 * s2, 60 * s - 180 * s2 + 120 * s3


@dataclass
class FootTarget:
    """What the whole-body QP tracks for one foot this tick (world frame)."""

    stance: bool = True
    pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    vel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acc: np.ndarray = field(default_factory=lambda: np.zeros(3))
    normal: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))


def swing_point(p0, p1, apex_z, s, T, apex_at=0.5, xy_delay=0.0, out=None):
    """Swing trajectory from lift-off ``p0`` to touchdown ``p1`` with apex height ``apex_z``
    (world z) at swing fraction ``apex_at``; the horizontal motion starts at ``xy_delay``.

    Returns position, velocity [m/s], acceleration [m/s²] at fraction ``s`` of a swing lasting
    ``T`` seconds (written into ``out = (pos, vel, acc)`` when given). Horizontal: minimum
    jerk; vertical: minimum jerk up to the apex, then down (zero vertical velocity there).
    """
    pos, vel, acc = out if out is not None else (np.empty(3), np.empty(3), np.empty(3))
    f, df, ddf = min_jerk((s - xy_delay) / (1.0 - xy_delay))
    k = 1.0 / ((1.0 - xy_delay) * T)
    for j in (0, 1):
        d = p1[j] - p0[j]
        pos[j] = p0[j] + d * f
        vel[j] = d * df * k
        acc[j] = d * ddf * k * k
    if s < apex_at:
        a, b, u, span = p0[2], apex_z, s / apex_at, apex_at * T
    else:
        a, b, u, span = apex_z, p1[2], (s - apex_at) / (1.0 - apex_at), (1.0 - apex_at) * T
    f, df, ddf = min_jerk(u)
    pos[2] = a + (b - a) * f
    vel[2] = (b - a) * df / span
    acc[2] = (b - a) * ddf / (span * span)
    return pos, vel, acc


class FootholdPlanner:
    """Raibert heuristic with a yaw term, on a terrain height map.

    Touchdown point = hip's predicted position at touchdown (base reference extrapolated with the
    commanded (v, ω)) + ``v·T_stance/2`` + ``raibert_gain·(v_measured − v_commanded)``, the
    yaw term rotating the hip offset by ``ω·T_stance/2``; clipped to ``max_step`` around the
    nominal foothold. Height: the highest point under the foot sphere, ``max over the disc of
    h + √(r² − d²)`` (feet frames are sphere centres). With ``edge_clearance`` the foothold
    slides away from height steps (riser edges).
    """

    def __init__(self, nominal_xy: np.ndarray, foot_radius: float, height: HeightFn = flat_ground):
        self.nominal_xy = np.asarray(nominal_xy, float)[:, :2]
        self.r = foot_radius
        self.height = height
        self._edge_cache: dict = {}
        ang = np.linspace(0, 2 * math.pi, 8, endpoint=False)
        rings = [(0.0, 0.0)] + [(rr * math.cos(a), rr * math.sin(a)) for rr in (0.5 * foot_radius, foot_radius) for a in ang]
        self._disc = np.array(rings)
        self._disc_d = np.linalg.norm(self._disc, axis=1)

    def foot_z(self, x: float, y: float) -> float:
        """Sphere-centre height of a foot resting on the terrain at (x, y)."""
        h = self.height(x + self._disc[:, 0], y + self._disc[:, 1])
        return float(np.max(h + np.sqrt(np.maximum(self.r**2 - self._disc_d**2, 0.0))))

    def plan(self, leg: int, base_xy, yaw: float, v_world_cmd, omega: float, v_world_meas, t_remaining: float,
             cfg: GaitConfig) -> np.ndarray:
        """Touchdown point (x, y, z) of ``leg`` [m, world]."""
        p = self.plan_xy(leg, base_xy, yaw, v_world_cmd, omega, v_world_meas, t_remaining, cfg)
        return np.array([p[0], p[1], self.foot_z(p[0], p[1])])

    def plan_xy(self, leg: int, base_xy, yaw: float, v_world_cmd, omega: float, v_world_meas,
                t_remaining: float, cfg: GaitConfig) -> np.ndarray:
        """Horizontal touchdown point (see the class docstring); no terrain height query
        unless ``edge_clearance`` is set."""
        # scalar arithmetic: this runs for every swing leg on every tick
        yaw_td = yaw + omega * t_remaining
        vx, vy = float(v_world_cmd[0]), float(v_world_cmd[1])
        hx, hy = self.nominal_xy[leg]
        ct, st = math.cos(yaw_td), math.sin(yaw_td)
        ox, oy = ct * hx - st * hy, st * hx + ct * hy
        hipx = float(base_xy[0]) + vx * t_remaining + ox
        hipy = float(base_xy[1]) + vy * t_remaining + oy
        # Raibert: half a stance of motion ahead, plus velocity feedback; yaw term: the hip's
        # tangential velocity from ω over half a stance.
        half = 0.5 * cfg.stance_time
        k = cfg.raibert_gain
        dx = (vx - omega * oy) * half + k * (float(v_world_meas[0]) - vx)
        dy = (vy + omega * ox) * half + k * (float(v_world_meas[1]) - vy)
        n = math.hypot(dx, dy)
        if n > cfg.max_step:
            dx, dy = dx * cfg.max_step / n, dy * cfg.max_step / n
        p = np.array([hipx + dx, hipy + dy])
        if cfg.edge_clearance > 0.0:
            p = self._away_from_edges(p, cfg.edge_clearance, np.array([math.cos(yaw), math.sin(yaw)]))
        return p

    def _away_from_edges(self, p, clearance, fwd):
        """Slide a foothold along the heading until no height step lies within ``clearance``
        (cached on a 5 mm / 0.01 rad grid: the terrain does not change)."""
        key = (round(p[0] / 0.005), round(p[1] / 0.005), round(math.atan2(fwd[1], fwd[0]) / 0.01), clearance)
        hit = self._edge_cache.get(key)
        if hit is None:
            hit = self._edge_cache[key] = self._edge_search(p, clearance, fwd) - p
            if len(self._edge_cache) > 20000:
                self._edge_cache.clear()
        return p + hit

    def _edge_search(self, p, clearance, fwd):
        """The smallest shift along ``fwd`` (within ±2·clearance) whose ±clearance neighbourhood
        along ``fwd`` is level; one vectorised height query."""
        offs = np.linspace(-clearance, clearance, 7)
        shifts = np.linspace(-2 * clearance, 2 * clearance, 17)
        along = shifts[:, None] + offs[None, :]
        h = self.height(p[0] + fwd[0] * along, p[1] + fwd[1] * along)
        cost = np.ptp(h, axis=1) * 100.0 + np.abs(shifts)
        k = int(np.argmin(cost))  # first minimum: ties keep the smaller |shift| order of linspace
        return p + fwd * shifts[k]


class GaitScheduler:
    """Gait clock, stand/trot mode, velocity ramps, base reference and per-foot targets."""

    def __init__(self, cfg: GaitConfig, planner: FootholdPlanner, dt: float):
        self.cfg = cfg
        self.planner = planner
        self.dt = dt
        self.phase = 0.02
        self.trotting = False
        self.v = 0.0
        self.omega = 0.0
        self.base_ref = np.zeros(2)
        self.yaw_ref = 0.0
        self.targets = [FootTarget() for _ in range(4)]
        self._liftoff = np.zeros((4, 3))
        self._latched = np.zeros((4, 3))
        self._in_swing = [False] * 4
        self._apex = np.zeros(4)
        self._td = np.zeros((4, 3))
        self._fresh = [True] * 4
        self._td_key = [(0.0, 0.0)] * 4
        self._path_s = np.linspace(0.0, 1.0, 5)
        self._v_world = np.zeros(2)

    def reset(self, base_xy, yaw: float, feet_world: np.ndarray) -> None:
        self.phase, self.trotting, self.v, self.omega = 0.02, False, 0.0, 0.0
        self.base_ref[:] = base_xy
        self.yaw_ref = yaw
        for i in range(4):
            self._latched[i] = feet_world[i]
            self._latched[i, 2] = self.planner.foot_z(*feet_world[i, :2])
            self.targets[i] = FootTarget(True, self._latched[i].copy())
        self._in_swing[:] = [False] * 4

    def leg_phase(self, leg: int) -> float:
        return (self.phase + self.cfg.offsets[leg]) % 1.0

    def all_stance(self, phase: float | None = None) -> bool:
        ph = self.phase if phase is None else phase
        return all((ph + o) % 1.0 < self.cfg.duty for o in self.cfg.offsets)

    def update(self, v_cmd: float, omega_cmd: float, base_xy, yaw_meas: float, v_world_meas, feet_world: np.ndarray):
        cfg, dt = self.cfg, self.dt
        # velocity ramps
        a, b = cfg.accel * dt, cfg.yaw_accel * dt
        self.v += min(a, max(-a, v_cmd - self.v))
        self.omega += min(b, max(-b, omega_cmd - self.omega))
        moving = abs(v_cmd) > cfg.start_threshold or abs(omega_cmd) > cfg.start_threshold_omega
        still = abs(self.v) < 0.02 and abs(self.omega) < 0.05
        # clock
        if self.trotting:
            new = self.phase + dt / cfg.period
            crossed = math.floor(new * 2.0) != math.floor(self.phase * 2.0)  # passed 0 or 0.5
            self.phase = new % 1.0
            if crossed and not moving and still:
                self.trotting = False
                self.phase = (round(self.phase * 2.0) / 2.0 + 0.02) % 1.0
        elif moving:
            self.trotting = True
        if not self.trotting:
            self.v, self.omega = (self.v, self.omega) if moving else (0.0, 0.0)
        # base reference: integrate the ramped command, leashed to the measured base
        c, s = math.cos(self.yaw_ref), math.sin(self.yaw_ref)
        v_world = self._v_world
        v_world[0], v_world[1] = c * self.v, s * self.v
        br = self.base_ref
        br[0] += v_world[0] * dt
        br[1] += v_world[1] * dt
        self.yaw_ref += self.omega * dt
        bx, by = float(base_xy[0]), float(base_xy[1])
        dx, dy = br[0] - bx, br[1] - by
        n = math.hypot(dx, dy)
        if n > cfg.leash_pos:
            br[0], br[1] = bx + dx * cfg.leash_pos / n, by + dy * cfg.leash_pos / n
        dyaw = (self.yaw_ref - yaw_meas + math.pi) % (2 * math.pi) - math.pi
        if abs(dyaw) > cfg.leash_yaw:
            self.yaw_ref = yaw_meas + math.copysign(cfg.leash_yaw, dyaw)
        # feet
        T_sw = cfg.swing_time
        in_swing, fresh, key = self._in_swing, self._fresh, self._td_key
        for i in range(4):
            tgt = self.targets[i]
            ph = (self.phase + cfg.offsets[i]) % 1.0 if self.trotting else 0.0
            if self.trotting and ph >= cfg.duty:
                s_sw = (ph - cfg.duty) / (1.0 - cfg.duty)
                if not in_swing[i]:
                    in_swing[i] = True
                    fresh[i] = True
                    self._liftoff[i] = feet_world[i]
                t_rem = (1.0 - s_sw) * T_sw
                xy = self.planner.plan_xy(i, self.base_ref, self.yaw_ref, v_world, self.omega, v_world_meas, t_rem, cfg)
                td = self._td[i]
                td[0], td[1] = xy[0], xy[1]
                # terrain queries are cached until the foothold moves by more than 5 mm
                if fresh[i] or abs(xy[0] - key[i][0]) + abs(xy[1] - key[i][1]) > 0.005:
                    fresh[i] = False
                    key[i] = (float(xy[0]), float(xy[1]))
                    td[2] = self.planner.foot_z(xy[0], xy[1])
                    self._apex[i] = max(self._liftoff[i, 2], td[2], self._path_max(self._liftoff[i], td)) + cfg.step_height
                swing_point(self._liftoff[i], td, self._apex[i], s_sw, T_sw, cfg.apex_at, cfg.xy_delay,
                            out=(tgt.pos, tgt.vel, tgt.acc))
                tgt.stance = False
            elif not tgt.stance or in_swing[i]:
                # touchdown: latch the measured xy, z from the terrain (not the measured foot,
                # else the trunk creeps up)
                in_swing[i] = False
                x, y = feet_world[i, 0], feet_world[i, 1]
                self._latched[i] = (x, y, self.planner.foot_z(x, y))
                tgt.normal = self.surface_normal(x, y)
                tgt.stance = True
                tgt.pos[:] = self._latched[i]
                tgt.vel[:] = 0.0
                tgt.acc[:] = 0.0
        return self.targets

    def _path_max(self, p0, p1) -> float:
        """Highest foot-sphere height along the straight swing path (5 samples)."""
        xs = p0[0] + (p1[0] - p0[0]) * self._path_s
        ys = p0[1] + (p1[1] - p0[1]) * self._path_s
        return float(np.max(self.planner.height(xs, ys))) + self.planner.r

    def surface_normal(self, x: float, y: float, h: float = 0.03) -> np.ndarray:
        """Unit terrain normal at (x, y) from a central-difference gradient (vertical at a riser
        edge, where the 'gradient' is a step, not a surface)."""
        z = self.planner.height(np.array([x + h, x - h, x, x]), np.array([y, y, y + h, y - h]))
        gx, gy = (z[0] - z[1]) / (2 * h), (z[2] - z[3]) / (2 * h)
        if abs(gx) > 1.0 or abs(gy) > 1.0 or (gx == 0.0 and gy == 0.0):
            return np.array([0.0, 0.0, 1.0])
        n = np.array([-gx, -gy, 1.0])
        return n / np.linalg.norm(n)
