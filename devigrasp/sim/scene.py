"""``World``: one PyBullet client holding terrain, table, target object and the B1 + Z1.

Timing (DESIGN §3, ROBOT-NOTES): one ``World.step()`` advances ``control_dt`` = 0.01 s, one
tick of the 100 Hz whole-body controller, as ``substeps`` = 5 internal PyBullet steps of
2 ms with 20 solver iterations; torques passed to ``step`` are held over the substeps.

Episode layout (DESIGN §4), all drawn from ``reset(seed)``'s generator:

- the table (0.6 × 1.0 m top, a static box from the ground) stands with its centre
  ``table_distance`` (1.5 m) ahead of the robot's start on flat and rough ground, and on
  slope and stairs ``table_landing_clearance`` beyond the start of the landing; its top is
  ``table_base_height + U[0, table_raise]`` above the ground it stands on (VBC: a 0.25 m
  box raised by U[0, 0.5] m);
- the object rests on the top at x ± 0.15, y ± 0.1 from its centre, yaw U[-π, π];
- the robot starts at x = 0, y ± 0.2 m, yaw ± 0.16 rad, in the stand pose with the arm home;
- with a ``motion`` other than ``static`` (DQ-Bench, ``sim.motion``), the table and the object
  on it move sideways and may turn. The table is a kinematic body: each control tick it is
  placed at the tick's mid-point pose with its velocity, so friction carries the object
  (a few mm of slip over 24 s of ``dq2``). It collides with the robot as a still table does
  (``WorldConfig.table_collides``): a kinematic body is not pushed back, so a table that
  slides or turns into the robot shoves it and may knock it over, as a powered table would.

``reset`` rebuilds only what changed while nothing has been simulated: the robot is re-posed,
the terrain rebuilt only for ``rough`` (new heights per seed) or a new config, table and
object replaced. Once the world has been stepped, ``reset`` rebuilds the simulation from
scratch (~0.15 s): PyBullet's contact cache and its body-id order would otherwise carry the
last episode into the next, and the same seed must give the same episode bit for bit
whatever ran before in the process (the bench's workers run different sequences).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import pybullet as pb

from ._pybullet import connect
from .robot import RobotDescription, load_robot_description
from . import cameras as cams
from .motion import MOTIONS, TableMotion, TablePath, check_motion
from .terrain import Terrain, TerrainConfig, terrain_config


CONTACT_BREAKING = 0.02
"""[m] PyBullet's default contact breaking threshold (a process-wide setting of the engine)."""
LEAN_CONTACT_BREAKING = 0.005
"""[m] the threshold of ``WorldConfig.lean_contact``: more than a jaw or foot moves in a 2 ms substep."""


JAW_TORSION = {"spinningFriction": 0.002, "rollingFriction": 0.0005}
"""The jaws' spinning and rolling friction (ROBOT-NOTES, "The Z1 gripper")."""


class WorldError(ValueError):
    """The world was configured or reset with invalid values."""


@dataclass(frozen=True)
class WorldConfig:
    """What the world is made of; lengths in metres, times in seconds."""

    terrain: str | TerrainConfig = "flat"
    object: str = "mug_classic_090"
    """A library object name or a path to a user ``.urdf`` / ``.obj`` / ``.stl``."""
    control_dt: float = 0.01
    substeps: int = 5
    solver_iterations: int = 40
    """PyBullet's ``numSolverIterations``: at 20 a jaw closing on a bottle's thin neck sinks
    into its hull and the contact flings the bottle on the lift; at 40 it holds, at the same
    cost per walking step (the solver converges early there)."""
    table_size: tuple[float, float] = (0.6, 1.0)
    """Table top (depth along x, width along y)."""
    table_base_height: float = 0.25
    table_raise: float = 0.5
    table_distance: float = 1.5
    table_landing_clearance: float = 1.3
    object_xy_range: tuple[float, float] = (0.15, 0.10)
    start_lateral: float = 0.2
    start_yaw: float = 0.16
    start_clearance: float = 0.01
    """The robot is spawned this much above its standing height."""
    camera_width: int = 96
    camera_height: int = 54
    motion: str = "static"
    """Table motion (``sim.motion.MOTIONS``): ``static``, ``dq1`` or ``dq2``."""
    table_collides: bool = True
    """A moving table collides with the robot, as a still one does: it is kinematic (it keeps
    its path whatever it meets), so it shoves a leg or the trunk in its way and may knock the
    robot over. False lets it pass through the robot (``World.table_overlap`` says how deep)."""
    lean_contact: bool = False
    """Cheaper contact: no rolling friction on the jaws and the object (two solver rows fewer per
    contact point; spinning friction stays), and contact points kept within
    ``LEAN_CONTACT_BREAKING`` instead of PyBullet's 20 mm. Off: a candidate for a paired benchmark
    (docs/results/archive/contact-cost), not a tested default."""

    def __post_init__(self):
        if not isinstance(self.terrain, TerrainConfig):
            object.__setattr__(self, "terrain", terrain_config(self.terrain))
        if self.motion not in MOTIONS:
            raise WorldError(f"unknown motion {self.motion!r}; valid motions: {', '.join(MOTIONS)}")
        if self.motion != "static" and self.terrain.kind not in ("flat", "rough"):
            raise WorldError(f"a moving table ({self.motion}) needs flat or rough ground, not "
                             f"{self.terrain.kind!r}: on a landing it would leave the landing")
        if self.control_dt <= 0 or self.substeps < 1 or self.solver_iterations < 1:
            raise WorldError(
                f"need control_dt > 0, substeps >= 1, solver_iterations >= 1; got "
                f"{self.control_dt}, {self.substeps}, {self.solver_iterations}"
            )
        if self.table_base_height <= 0 or self.table_raise < 0:
            raise WorldError("table_base_height must be > 0 and table_raise >= 0")

    @property
    def physics_dt(self) -> float:
        return self.control_dt / self.substeps


@dataclass
class EpisodeLayout:
    """What ``reset(seed)`` drew (everything needed to rebuild the same scene)."""

    seed: int
    table_center: tuple[float, float, float]
    """Centre of the table top surface [m]."""
    table_height: float
    """Top height above the ground under the table [m]."""
    object_position: tuple[float, float, float]
    """Object frame origin (bottom centre) in the world [m]."""
    object_yaw: float
    robot_position: tuple[float, float, float]
    robot_yaw: float
    table_motion: tuple[float, float] = (0.0, 0.0)
    """Sideways speed [m/s] and turn rate [rad/s] of the table (``sim.motion.TableMotion``)."""

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class _Handles:
    joint_index: dict[str, int] = field(default_factory=dict)
    link_index: dict[str, int] = field(default_factory=dict)


class World:
    """A DeViGrasp scene owning its PyBullet client (DIRECT by default, ``gui=True`` for a window)."""

    def __init__(self, config: WorldConfig | None = None, gui: bool = False,
                 robot: RobotDescription | None = None):
        self.config = config or WorldConfig()
        self.robot = robot or load_robot_description()
        self.client = connect(pb.GUI if gui else pb.DIRECT)
        if self.client < 0:
            raise WorldError("could not connect to PyBullet (a GUI needs a display)")
        self._gui = gui
        self._handles = _Handles()
        self._build()
        self.actuated = [self.joint_index(n) for n in self.robot.actuated_joints]
        self.layout: EpisodeLayout | None = None
        self.time = 0.0

    def _build(self) -> None:
        """A fresh simulation: physics settings, ground plane, robot (terrain, table and object
        follow in ``reset``). Body ids restart at 0, so every episode built this way meets an
        identical engine state."""
        c = self.client
        pb.resetSimulation(physicsClientId=c)
        self._probe = None  # distance_to_object's probe shape went with the old engine
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=self.config.control_dt, numSubSteps=self.config.substeps,
            numSolverIterations=self.config.solver_iterations, deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        self.plane_id = self._make_plane()
        self.robot_id = self._load_robot()
        self.terrain: Terrain | None = None
        self.table_id: int | None = None
        self.table_path: TablePath | None = None
        self.object = None  # objects.LoadedObject

    def _load_robot(self) -> int:
        """Load the prepared B1 + Z1 for torque control (default motors off, no joint damping)."""
        c = self.client
        robot_id = pb.loadURDF(
            str(self.robot.urdf_path), [0, 0, 1.0], flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c
        )
        for i in range(pb.getNumJoints(robot_id, physicsClientId=c)):
            info = pb.getJointInfo(robot_id, i, physicsClientId=c)
            self._handles.joint_index[info[1].decode()] = i
            self._handles.link_index[info[12].decode()] = i
            pb.changeDynamics(robot_id, i, jointDamping=0.0, linearDamping=0.0, angularDamping=0.0,
                              physicsClientId=c)
            if info[2] == pb.JOINT_REVOLUTE:  # disable the default velocity motors: torque control
                pb.setJointMotorControl2(robot_id, i, pb.VELOCITY_CONTROL, force=0.0, physicsClientId=c)
        for foot in self.robot.foot_frames:
            pb.changeDynamics(robot_id, self._handles.link_index[foot], lateralFriction=0.8, physicsClientId=c)
        for link in ("gripperStator", "gripperMover"):
            pb.changeDynamics(robot_id, self._handles.link_index[link], lateralFriction=1.2,
                              physicsClientId=c, **JAW_TORSION)
        self._stepped = False
        return robot_id

    # -- handles ----------------------------------------------------------------------------
    def joint_index(self, name: str) -> int:
        try:
            return self._handles.joint_index[name]
        except KeyError:
            raise KeyError(f"unknown joint {name!r}; valid: {sorted(self._handles.joint_index)}") from None

    def link_index(self, name: str) -> int:
        if name in ("base", "root"):
            return -1
        try:
            return self._handles.link_index[name]
        except KeyError:
            raise KeyError(f"unknown link {name!r}; valid: {sorted(self._handles.link_index)}") from None

    def _make_plane(self) -> int:
        c = self.client
        col = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[8, 8, 0.001], rgbaColor=[0.82, 0.82, 0.78, 1],
                                   physicsClientId=c)
        body = pb.createMultiBody(0, col, vis, basePosition=[0, 0, 0], physicsClientId=c)
        pb.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=c)
        return body

    # -- episode ----------------------------------------------------------------------------
    def reset(self, seed: int, object_name: str | None = None) -> EpisodeLayout:
        """Draw and build episode ``seed``'s scene; returns what was drawn."""
        from .objects import load_object, remove_object, resolve_object

        if not isinstance(seed, (int, np.integer)) or seed < 0:
            raise WorldError(f"seed must be a non-negative integer, got {seed!r}")
        cfg = self.config
        ss = np.random.SeedSequence(int(seed))
        terrain_rng, layout_rng, motion_rng = (np.random.default_rng(s) for s in ss.spawn(3))
        c = self.client
        # Once simulated, the engine carries the episode on: PyBullet's contact cache
        # warm-starts the next one with this one's impulses, and bodies re-created in another
        # order get other ids (Bullet orders its solver by them). Rebuild from scratch
        # (~0.15 s) so that the same seed gives the same episode bit for bit, whatever ran
        # before in this process.
        if self._stepped:
            self._build()

        if self.terrain is None or cfg.terrain.kind == "rough" or self.terrain.config != cfg.terrain:
            if self.terrain is not None:
                self.terrain.remove()
            self.terrain = Terrain(cfg.terrain, c, rng=terrain_rng)
            # The ground plane sits under a rough height field, else at z = 0.
            plane_z = -cfg.terrain.rough_amplitude - 0.01 if cfg.terrain.kind == "rough" else 0.0
            pb.resetBasePositionAndOrientation(self.plane_id, [0, 0, plane_z], [0, 0, 0, 1], physicsClientId=c)

        # Table
        tcfg = cfg.terrain
        if tcfg.kind in ("slope", "stairs"):
            table_x = tcfg.feature_end_x + cfg.table_landing_clearance
        else:
            table_x = cfg.table_distance
        ground = float(self.terrain.height(table_x, 0.0)) if tcfg.kind != "rough" else 0.0
        table_h = cfg.table_base_height + float(layout_rng.uniform(0.0, cfg.table_raise))
        if self.table_id is not None:
            pb.removeBody(self.table_id, physicsClientId=c)
        depth, width = cfg.table_size
        bottom = ground - (cfg.terrain.rough_amplitude if tcfg.kind == "rough" else 0.0)
        half = [depth / 2, width / 2, (ground + table_h - bottom) / 2]
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=[0.55, 0.38, 0.24, 1],
                                   physicsClientId=c)
        self.table_id = pb.createMultiBody(0, col, vis, basePosition=[table_x, 0, bottom + half[2]],
                                           physicsClientId=c)
        pb.changeDynamics(self.table_id, -1, lateralFriction=1.0, physicsClientId=c)
        top_z = ground + table_h

        # Object
        spec = resolve_object(object_name or cfg.object)
        if self.object is not None:
            remove_object(c, self.object)
        ox = table_x + float(layout_rng.uniform(-cfg.object_xy_range[0], cfg.object_xy_range[0]))
        oy = float(layout_rng.uniform(-cfg.object_xy_range[1], cfg.object_xy_range[1]))
        oyaw = float(layout_rng.uniform(-math.pi, math.pi))
        self.object = load_object(c, spec, (ox, oy, top_z), oyaw)
        self._object_spec = spec
        self._apply_contact_settings()

        # Robot
        ry = float(layout_rng.uniform(-cfg.start_lateral, cfg.start_lateral))
        ryaw = float(layout_rng.uniform(-cfg.start_yaw, cfg.start_yaw))
        rz = self._standing_height(0.0, ry, ryaw) + cfg.start_clearance
        self.reset_robot((0.0, ry, rz), ryaw)

        motion = TableMotion.draw(cfg.motion, motion_rng)
        self.table_path = TablePath(motion, table_x, 0.0) if motion.moving else None
        self._table_z = bottom + half[2]
        if self.table_path is not None and not cfg.table_collides:
            for link in self._handles.link_index.values():
                pb.setCollisionFilterPair(self.table_id, self.robot_id, -1, link, 0, physicsClientId=c)
            pb.setCollisionFilterPair(self.table_id, self.robot_id, -1, -1, 0, physicsClientId=c)
        if self.table_path is not None:
            lin, w = self.table_path.velocity()
            pb.resetBaseVelocity(self.table_id, lin.tolist(), [0.0, 0.0, w], physicsClientId=c)
            pb.resetBaseVelocity(self.object.body_id, self.table_path.point_velocity((ox, oy)).tolist(),
                                 [0.0, 0.0, w], physicsClientId=c)

        self.time = 0.0
        self.layout = EpisodeLayout(
            seed=int(seed), table_center=(table_x, 0.0, top_z), table_height=table_h,
            object_position=(ox, oy, top_z), object_yaw=oyaw, robot_position=(0.0, ry, rz), robot_yaw=ryaw,
            table_motion=(motion.vy, motion.omega),
        )
        return self.layout

    def _apply_contact_settings(self) -> None:
        """``lean_contact`` on the jaws and the object; the breaking threshold is set on every
        reset because PyBullet keeps it per process, not per client."""
        c = self.client
        lean = self.config.lean_contact
        pb.setPhysicsEngineParameter(contactBreakingThreshold=LEAN_CONTACT_BREAKING if lean else CONTACT_BREAKING,
                                     physicsClientId=c)
        torsion = {**JAW_TORSION, "rollingFriction": 0.0} if lean else JAW_TORSION
        for link in ("gripperStator", "gripperMover"):
            pb.changeDynamics(self.robot_id, self.link_index(link), physicsClientId=c, **torsion)
        if lean:
            obj = self.object.body_id
            for link in range(-1, pb.getNumJoints(obj, physicsClientId=c)):
                pb.changeDynamics(obj, link, rollingFriction=0.0, physicsClientId=c)

    def table_pose(self) -> tuple[float, float, float]:
        """The table's planar pose now: centre x, y [m] and yaw [rad]."""
        if self.table_path is None:
            x, y, _ = self.layout.table_center
            return float(x), float(y), 0.0
        return self.table_path.x, self.table_path.y, self.table_path.yaw

    def table_overlap(self) -> float:
        """[m] how deep a moving table reaches into the robot now: the largest penetration
        between the table and any robot link (0 when clear, and for a still table). With
        ``table_collides`` off the table passes into legs, trunk and arm, and this measures how
        far; with it on, the contact's few millimetres."""
        if self.table_path is None:
            return 0.0
        pts = pb.getClosestPoints(self.table_id, self.robot_id, 0.0, physicsClientId=self.client)
        return max([0.0] + [-float(p[8]) for p in pts])

    def table_contacts(self) -> dict[str, float]:
        """The robot links touching the table now, each with its summed normal force [N]
        (the trunk is the robot's base link)."""
        names = {i: n for n, i in self._handles.link_index.items()}
        forces: dict[str, float] = {}
        for c in pb.getContactPoints(self.table_id, self.robot_id, physicsClientId=self.client):
            name = names.get(c[4], "trunk")
            forces[name] = forces.get(name, 0.0) + float(c[9])
        return forces

    def _standing_height(self, x: float, y: float, yaw: float) -> float:
        """Trunk z that puts the stand pose's feet on the highest terrain under them."""
        hips = np.array([[0.3455, -0.2], [0.3455, 0.2], [-0.3455, -0.2], [-0.3455, 0.2]])
        c, s = math.cos(yaw), math.sin(yaw)
        xs = x + c * hips[:, 0] - s * hips[:, 1]
        ys = y + s * hips[:, 0] + c * hips[:, 1]
        return self.robot.spawn_height + float(np.max(self.terrain.height(xs, ys)))

    def reset_robot(self, position, yaw: float) -> None:
        """Place the robot in the stand pose with the arm home, at rest."""
        c = self.client
        quat = pb.getQuaternionFromEuler([0, 0, yaw])
        pb.resetBasePositionAndOrientation(self.robot_id, position, quat, physicsClientId=c)
        pb.resetBaseVelocity(self.robot_id, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        pose = {**self.robot.stand_leg_pose, **self.robot.arm_home, self.robot.gripper_joint: 0.0}
        for name, q in pose.items():
            pb.resetJointState(self.robot_id, self.joint_index(name), q, 0.0, physicsClientId=c)

    # -- stepping ---------------------------------------------------------------------------
    def step(self, torques: np.ndarray | None = None) -> None:
        """Advance one control tick (``control_dt``) holding ``torques`` (actuated-joint order)."""
        c = self.client
        if torques is not None:
            pb.setJointMotorControlArray(self.robot_id, self.actuated, pb.TORQUE_CONTROL,
                                         forces=np.asarray(torques, float).tolist(), physicsClientId=c)
        if self.table_path is not None:
            (x, y, yaw), lin, w = self.table_path.advance(self.config.control_dt)
            pb.resetBasePositionAndOrientation(self.table_id, [x, y, self._table_z],
                                               pb.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=c)
            pb.resetBaseVelocity(self.table_id, lin.tolist(), [0.0, 0.0, w], physicsClientId=c)
        pb.stepSimulation(physicsClientId=c)
        self._stepped = True
        self.time += self.config.control_dt

    # -- observation ------------------------------------------------------------------------
    def link_pose(self, link: str) -> np.ndarray:
        """4×4 world pose of a robot link frame (URDF link frame, not its COM)."""
        c = self.client
        if link in ("base", "trunk"):
            pos, quat = pb.getBasePositionAndOrientation(self.robot_id, physicsClientId=c)
        else:
            st = pb.getLinkState(self.robot_id, self.link_index(link), computeForwardKinematics=True,
                                 physicsClientId=c)
            pos, quat = st[4], st[5]
        T = np.eye(4)
        T[:3, :3] = cams.matrix_from_quaternion(quat)
        T[:3, 3] = pos
        return T

    def camera_pose(self, name: str) -> np.ndarray:
        mount = self.robot.camera(name)
        return self.link_pose(mount.link) @ mount.T_link_camera()

    def _mount(self, name: str):
        mount = self.robot.camera(name)
        cfg = self.config
        if (mount.width, mount.height) != (cfg.camera_width, cfg.camera_height):
            from dataclasses import replace

            mount = replace(mount, width=cfg.camera_width, height=cfg.camera_height)
        return mount

    def render_view(self, name: str, rgb: bool = False, target_offset=None) -> cams.CameraImage:
        """Render the ``forward`` or ``wrist`` camera; the mask marks the target object.

        target_offset: a world displacement (3,) [m]: the view shows the object moved by it
        (the localisation jitter of DESIGN §5), and the table moved up or down with it, so
        that a lower target does not sink into the table top and vanish. Both are put back,
        pose and velocity, before anything is simulated, but a move of centimetres still
        reaches the contact solver: the same episode runs differently at a jittered level and
        at ``none``, even for a policy that reads no view.
        """
        target = self.object.body_id if self.object is not None else None
        if target is None or target_offset is None or not np.any(target_offset):
            return cams.render(self.client, self._mount(name), self.camera_pose(name), target, self.time, rgb=rgb)
        c = self.client
        d = [float(x) for x in target_offset]
        moves = [(target, d)] + ([(self.table_id, [0.0, 0.0, d[2]])] if self.table_id is not None else [])
        saved = []
        for body, delta in moves:
            pos, quat = pb.getBasePositionAndOrientation(body, physicsClientId=c)
            saved.append((body, pos, quat, *pb.getBaseVelocity(body, physicsClientId=c)))
            pb.resetBasePositionAndOrientation(body, [p + e for p, e in zip(pos, delta)], quat, physicsClientId=c)
        try:
            return cams.render(self.client, self._mount(name), self.camera_pose(name), target, self.time, rgb=rgb)
        finally:
            for body, pos, quat, lin, ang in saved:
                pb.resetBasePositionAndOrientation(body, pos, quat, physicsClientId=c)
                pb.resetBaseVelocity(body, lin, ang, physicsClientId=c)

    def render_overview(self, width: int = 640, height: int = 360, eye=None, target=None) -> np.ndarray:
        """A third-person RGB picture of robot and table."""
        base = np.array(pb.getBasePositionAndOrientation(self.robot_id, physicsClientId=self.client)[0])
        table = np.array(self.layout.table_center) if self.layout else base + [1.5, 0, 0]
        mid = 0.5 * (base + table)
        if target is None:
            target = [mid[0], mid[1], 0.5 * (base[2] + table[2]) - 0.1]
        if eye is None:  # from the robot's right, far enough back to frame robot and table
            span = float(np.linalg.norm(table[:2] - base[:2]))
            eye = [mid[0] - 0.3, mid[1] - (1.4 + 0.9 * span), max(base[2], table[2]) + 0.6 + 0.35 * span]
        return cams.render_overview(self.client, eye, target, width, height)

    def distance_to_object(self, point_world, max_distance: float = 1.0) -> float:
        """[m] from a world point to the target object's collision geometry (0 inside a piece,
        ``inf`` when farther than ``max_distance``): a 1 mm probe sphere against each of the
        object's shapes (``getClosestPoints`` with a shape, no body added)."""
        if self.object is None:
            return math.inf
        c = self.client
        if self._probe is None:
            self._probe = pb.createCollisionShape(pb.GEOM_SPHERE, radius=0.001, physicsClientId=c)
        pts = pb.getClosestPoints(self.object.body_id, -1, float(max_distance), collisionShapeB=self._probe,
                                  collisionShapePositionB=[float(x) for x in point_world[:3]], physicsClientId=c)
        if not pts:
            return math.inf
        return max(0.0, min(p[8] for p in pts) + 0.001)

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World position of the object frame origin (bottom centre) and its (x, y, z, w) quaternion."""
        from .objects import pose_of

        return pose_of(self.client, self.object)

    def close(self) -> None:
        if self.client is not None and self.client >= 0:
            try:
                pb.disconnect(physicsClientId=self.client)
            except pb.error:
                pass
            self.client = -1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

