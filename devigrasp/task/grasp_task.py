"""The DeViGrasp-Bench task: reset distribution, the 9-D command, success and terminations.

Timing (VBC, DESIGN §3): one high-level step is 0.16 s = 16 ticks of the 100 Hz whole-body
controller, each tick 5 × 2 ms of physics; an episode ends after at most 150 steps.

The high-level command ``u ∈ R^9 = [Δp(3), Δrpy(3), g, v, ω]`` (DESIGN §3), taken normalized
to [-1, 1] (``ACTION_SCALE`` maps it back):

- ``Δp`` ≤ 0.02 m and ``Δrpy`` ≤ 0.06 rad per step are accumulated into the end-effector goal
  (pose of the ``grasp_point`` frame) in the **arm-base frame** (origin at the Z1 mount,
  yaw-aligned with the trunk, roll/pitch gravity-aligned; see ``controllers.model``); the goal
  position is clipped to x ∈ [0, 0.7], y ∈ [-0.7, 0.7], z ∈ [-0.6, 0.6] m. As in VBC the goal
  rides with the robot: walking moves it in the world.
- ``g`` ≥ 0 opens the gripper, to a tip aperture of ``0.03 + 0.067·g`` m (30 mm at 0, 97 mm
  at 1: ``gripper_open_angle``), ``g`` < 0 closes it with the force bound 4 N·m·|g| (at least
  0.5 N·m: ``controllers.command.gripper_torque``; the classical policy squeezes 2 N·m, g = −½,
  and a mug's rim 3 N·m).
- ``v`` ≤ 0.22 m/s forward and ``ω`` ≤ 0.6 rad/s yaw rate go to the gait.

Success (DESIGN §4): the object is more than 0.35 m above its initial height, the
end-effector (``grasp_point``) within 0.1 m of it, for 25 consecutive steps. "Of it" is the
distance to the object's collision geometry (``World.distance_to_object``), not to its
bounding-box centre: a 25 cm bottle held by its neck has its centre 11 cm from the hand.
Failure ends with a recorded reason: ``timeout`` (150 steps), ``tilt`` (|roll| or |pitch|
> 0.8 rad), ``trunk_low`` (trunk under 0.25 m above the terrain under the hips),
``object_fell`` (object more than 0.1 m below the table top), ``controller`` (20 failed
controller ticks in a row).

Vision: each step both cameras render the target mask and depth, which the task degrades
with ``perception.Degrader`` at the configured level (seeded by the episode seed, keyed by
step and view). The 3-D localisation jitter of DESIGN §5 is in the images too: each view is
rendered with the target displaced by that view's jitter draw of the step (``Degrader.jitter``),
so its mask and segmented depth show the object where the jittered estimate would put it, and
every policy that reads the views meets the same jitter.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import pybullet as pb

from controllers import Command, RobotModel, WholeBodyController
from controllers.command import gripper_torque
from controllers.model import matrix_to_rpy, rpy_to_matrix
from perception import Degrader, get_level

from ..sim.bridge import ControlBridge
from ..sim import World, WorldConfig
from ..sim.cameras import CameraImage, matrix_from_quaternion

ACTION_SCALE = np.array([0.02, 0.02, 0.02, 0.06, 0.06, 0.06, 1.0, 0.22, 0.6])
"""Physical bound of each command entry (DESIGN §3): [m, m, m, rad, rad, rad, -, m/s, rad/s]."""
GOAL_LOW = np.array([0.0, -0.7, -0.6])
GOAL_HIGH = np.array([0.7, 0.7, 0.6])
VIEWS = ("forward", "wrist")
FAILURE_REASONS = ("timeout", "tilt", "trunk_low", "object_fell", "controller")


class TaskError(ValueError):
    """Invalid task configuration or action."""


def normalize_action(u: np.ndarray) -> np.ndarray:
    """Physical command → normalized [-1, 1] action (clipped)."""
    return np.clip(np.asarray(u, float) / ACTION_SCALE, -1.0, 1.0)


def denormalize_action(a: np.ndarray) -> np.ndarray:
    """Normalized action → physical command (clipped to the bounds)."""
    return np.clip(np.asarray(a, float), -1.0, 1.0) * ACTION_SCALE


def gripper_open_angle(g: float) -> float:
    """``jointGripper`` angle [rad] for an open command ``g`` ∈ [0, 1]: tip aperture 0.03 + 0.067·g m."""
    aperture = 0.03 + 0.067 * min(1.0, max(0.0, g))
    return max(-1.2, -math.asin(min(1.0, aperture / 0.1)))


@dataclass(frozen=True)
class TaskConfig:
    """One benchmark cell's task; lengths in metres, times in seconds."""

    terrain: str = "flat"
    level: str = "difficult"
    object: str = "mug_classic_090"
    max_steps: int = 150
    ticks_per_step: int = 16
    lift_height: float = 0.35
    success_ee_distance: float = 0.10
    hold_steps: int = 25
    max_tilt: float = 0.8
    min_trunk_height: float = 0.25
    object_fall_margin: float = 0.10
    arm: str = "qp"
    """``"qp"`` (end-effector task in the whole-body QP) or ``"dls"`` (DLS IK, VBC's arm)."""
    render_views: bool = True
    camera_width: int = 96
    camera_height: int = 54
    motion: str = "static"
    """The table's motion (DQ-Bench, ``devigrasp.sim.motion``): ``static``, ``dq1`` or ``dq2``."""

    def __post_init__(self):
        try:
            get_level(self.level)
        except (ValueError, TypeError) as exc:
            raise TaskError(str(exc)) from None
        from ..sim.motion import MOTIONS

        if self.motion not in MOTIONS:
            raise TaskError(f"unknown motion {self.motion!r}; valid motions: {', '.join(MOTIONS)}")
        if self.arm not in ("qp", "dls"):
            raise TaskError(f"unknown arm controller {self.arm!r}; valid: qp, dls")
        if self.max_steps < 1 or self.ticks_per_step < 1 or self.hold_steps < 1:
            raise TaskError("max_steps, ticks_per_step and hold_steps must be >= 1")

    def world_config(self) -> WorldConfig:
        return WorldConfig(terrain=self.terrain, object=self.object, motion=self.motion,
                           camera_width=self.camera_width, camera_height=self.camera_height)


@dataclass
class StepObservation:
    """What the task exposes after a reset or a step.

    The *visual* part (``views``: degraded ``perception.CameraFrame`` per camera, the
    localisation jitter included) is what a deployable policy may use; the *privileged* part (``object_pose_world``) is for
    the ``oracle`` estimator, the teacher and diagnostics only.
    """

    step: int
    time: float
    views: dict
    """view name → degraded ``perception.CameraFrame`` (mask, depth [m], K, T_world_camera)."""
    degradation: dict
    """view name → ``perception.DegradationInfo`` (which operators fired)."""
    base_pose_world: np.ndarray
    """4×4 trunk pose (odometry: the robot knows where it is)."""
    arm_base_world: np.ndarray
    """4×4 pose of the arm-base frame in the world."""
    ee_pose_arm_base: np.ndarray
    """4×4 pose of the ``grasp_point`` frame in the arm-base frame (measured)."""
    ee_goal: np.ndarray
    """(6,) accumulated goal [x, y, z, roll, pitch, yaw] in the arm-base frame."""
    gripper_q: float
    gripper_holding: bool
    base_velocity: np.ndarray
    """(2,) measured forward speed [m/s] and yaw rate [rad/s]."""
    object_pose_world: np.ndarray
    """Privileged: 4×4 pose of the object frame (bottom centre)."""
    object_name: str
    object_category: str
    table_height: float
    """Privileged: table top z [m] (world)."""
    table_front_x: float = float("nan")
    """Privileged: world x [m] of the table's front face (the table is axis-aligned, the robot
    starts facing +x), what the classical policy measures in the forward depth image."""
    object_model: object = field(repr=False, default=None)
    """The target's ``perception.ObjectModel`` (its mesh and symmetry): a known-object
    pipeline knows what it grasps, as it knows its grasp candidates."""


@dataclass
class StepResult:
    observation: StepObservation
    terminated: bool
    truncated: bool
    success: bool
    failure_reason: str | None
    info: dict


class GraspTask:
    """The benchmark task on one ``World``; reuse it across episodes (``reset(seed)``)."""

    def __init__(self, config: TaskConfig | None = None, gui: bool = False):
        self.config = config or TaskConfig()
        self.world = World(self.config.world_config(), gui=gui)
        self.model = RobotModel(self.world.robot.urdf_path)
        self.controller = WholeBodyController(self.model, arm=self.config.arm, height=self._height)
        self.bridge = ControlBridge(self.world.client, self.world.robot_id, self.model)
        self._grasp_link = self.world.link_index(self.world.robot.grasp_frame)
        self._arm_base_link = self.world.link_index(self.world.robot.arm_base_link)
        self.degrader: Degrader | None = None
        self.step_index = 0
        self.timings = {"physics_ms": 0.0, "control_ms": 0.0, "cameras_ms": 0.0}
        self.table_overlap_m = 0.0
        """[m] the deepest a moving table has reached into the robot this episode
        (``World.table_overlap``, checked after every step); 0 for a still table"""
        self._goal = np.zeros(6)
        self._hold = 0
        self._obj_z0 = 0.0
        self._done = True
        self.episode_seed = None

    # -- helpers ------------------------------------------------------------------------------
    def _height(self, x, y):
        return self.world.terrain.height(x, y)

    @property
    def object_spec(self):
        return self.world.object.spec

    def close(self) -> None:
        self.world.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _arm_base_world(self) -> np.ndarray:
        c, r = self.world.client, self.world.robot_id
        _, quat = pb.getBasePositionAndOrientation(r, physicsClientId=c)
        yaw = matrix_to_rpy(matrix_from_quaternion(quat))[2]
        st = pb.getLinkState(r, self._arm_base_link, computeForwardKinematics=True, physicsClientId=c)
        T = np.eye(4)
        T[:3, :3] = rpy_to_matrix(0.0, 0.0, yaw)
        T[:3, 3] = st[4]
        return T

    def _link_world(self, link: int) -> np.ndarray:
        st = pb.getLinkState(self.world.robot_id, link, computeForwardKinematics=True,
                             physicsClientId=self.world.client)
        T = np.eye(4)
        T[:3, :3] = matrix_from_quaternion(st[5])
        T[:3, 3] = st[4]
        return T

    def ee_world(self) -> np.ndarray:
        return self._link_world(self._grasp_link)

    # -- episode ------------------------------------------------------------------------------
    def reset(self, seed: int, object_name: str | None = None, level: str | None = None) -> StepObservation:
        """Start episode ``seed`` (same seed, same episode); optionally another object/level."""
        if level is not None and level != self.config.level:
            self.config = replace(self.config, level=level)
        if object_name is not None and object_name != self.config.object:
            self.config = replace(self.config, object=object_name)
        layout = self.world.reset(seed, object_name=self.config.object)
        if self.bridge.robot_id != self.world.robot_id:  # the world reloaded the robot
            self.bridge = ControlBridge(self.world.client, self.world.robot_id, self.model)
        self.episode_seed = int(seed)
        self.degrader = Degrader(get_level(self.config.level), seed=int(seed))
        self.step_index = 0
        self.table_overlap_m = 0.0
        self._hold = 0
        self._done = False
        for k in self.timings:
            self.timings[k] = 0.0
        self.bridge.faults.clear()
        self.bridge.safe = type(self.bridge.safe)(self.model.n_joints)
        self.controller = WholeBodyController(self.model, arm=self.config.arm, height=self._height)
        state = self.bridge.read(0.0)
        self.controller.reset(state)
        # settle into the controller's stance before the first command (0.3 s, not counted)
        for _ in range(30):
            self._tick()
        T_ab = self._arm_base_world()
        T_ee = np.linalg.inv(T_ab) @ self.ee_world()
        self._goal[:3] = T_ee[:3, 3]
        self._goal[3:] = matrix_to_rpy(T_ee[:3, :3])
        obj_pos, _ = self.world.object_pose()
        self._obj_z0 = float(obj_pos[2])
        self._table_top = layout.table_center[2]
        self._table_front_x = float(layout.table_center[0] - 0.5 * self.world.config.table_size[0])
        return self._observe()

    def _tick(self) -> None:
        t0 = time.perf_counter()
        self.bridge.tick(self.controller, self.world.time)
        t1 = time.perf_counter()
        self.world.step(None)
        t2 = time.perf_counter()
        self.timings["control_ms"] += (t1 - t0) * 1e3
        self.timings["physics_ms"] += (t2 - t1) * 1e3

    def _observe(self) -> StepObservation:
        t0 = time.perf_counter()
        views, infos = {}, {}
        if self.config.render_views:
            for name in VIEWS:
                offset = self.degrader.jitter(np.zeros(3), self.step_index, view=name)
                img: CameraImage = self.world.render_view(name, target_offset=offset)
                mask, depth, info = self.degrader.view(img.mask, img.depth, name, self.step_index)
                img.mask, img.depth = mask, depth
                views[name] = img.to_frame()
                infos[name] = info
        self.timings["cameras_ms"] += (time.perf_counter() - t0) * 1e3
        c, r = self.world.client, self.world.robot_id
        pos, quat = pb.getBasePositionAndOrientation(r, physicsClientId=c)
        lin, ang = pb.getBaseVelocity(r, physicsClientId=c)
        T_base = np.eye(4)
        T_base[:3, :3] = matrix_from_quaternion(quat)
        T_base[:3, 3] = pos
        T_ab = self._arm_base_world()
        T_ee = np.linalg.inv(T_ab) @ self.ee_world()
        fwd = T_base[:3, 0]
        v_fwd = float(np.dot(lin[:2], fwd[:2]) / max(1e-9, np.linalg.norm(fwd[:2])))
        opos, oquat = self.world.object_pose()
        T_obj = np.eye(4)
        T_obj[:3, :3] = matrix_from_quaternion(oquat)
        T_obj[:3, 3] = opos
        step = self.step_index
        spec = self.world.object.spec
        return StepObservation(
            step=step, time=self.world.time, views=views, degradation=infos, base_pose_world=T_base,
            arm_base_world=T_ab, ee_pose_arm_base=T_ee, ee_goal=self._goal.copy(),
            gripper_q=float(self.bridge.state.q[self.model.gripper_idx]),
            gripper_holding=bool(self.controller.gripper_holding), base_velocity=np.array([v_fwd, ang[2]]),
            object_pose_world=T_obj, object_name=spec.name, object_category=spec.category,
            table_height=float(self._table_top),
            table_front_x=float(self.world.table_pose()[0] - 0.5 * self.world.config.table_size[0]),
            object_model=object_model(spec),
        )

    def step(self, action: np.ndarray) -> StepResult:
        """Apply one normalized 9-D action for 0.16 s; returns the new observation and flags."""
        if self._done:
            raise TaskError("the episode is over: call reset(seed) first")
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != (9,) or not np.all(np.isfinite(a)):
            raise TaskError(f"action must be 9 finite numbers in [-1, 1], got {np.asarray(action).tolist()}")
        u = denormalize_action(a)
        self._goal[:3] = np.clip(self._goal[:3] + u[:3], GOAL_LOW, GOAL_HIGH)
        self._goal[3:] = (self._goal[3:] + u[3:6] + math.pi) % (2 * math.pi) - math.pi
        closed = bool(u[6] < 0)
        self.controller.set_command(Command(
            ee_pos=self._goal[:3].copy(), ee_rpy=self._goal[3:].copy(), gripper_closed=closed,
            gripper_open_angle=None if closed else gripper_open_angle(float(u[6])),
            gripper_torque=gripper_torque(float(u[6])),
            v=float(u[7]), omega=float(u[8])))
        n_faults = len(self.bridge.faults)
        for _ in range(self.config.ticks_per_step):
            self._tick()
        self.step_index += 1
        self.table_overlap_m = max(self.table_overlap_m, self.world.table_overlap())
        obs = self._observe()
        reason = self._failure(obs)
        if reason is None and len(self.bridge.faults) - n_faults >= self.config.ticks_per_step:
            reason = "controller"
        success = False
        if reason is None:
            lifted = obs.object_pose_world[2, 3] - self._obj_z0 > self.config.lift_height
            d = self.world.distance_to_object(self.ee_world()[:3, 3], self.config.success_ee_distance)
            near = d < self.config.success_ee_distance
            self._hold = self._hold + 1 if (lifted and near) else 0
            success = self._hold >= self.config.hold_steps
        truncated = reason is None and not success and self.step_index >= self.config.max_steps
        if truncated:
            reason = "timeout"
        terminated = success or (reason is not None and not truncated)
        self._done = terminated or truncated
        info = {"hold": self._hold, "faults": len(self.bridge.faults), "lifted_m": float(
            obs.object_pose_world[2, 3] - self._obj_z0)}
        return StepResult(obs, terminated, truncated, success, reason, info)

    def _failure(self, obs: StepObservation) -> str | None:
        roll, pitch, _ = matrix_to_rpy(obs.base_pose_world[:3, :3])
        if abs(roll) > self.config.max_tilt or abs(pitch) > self.config.max_tilt:
            return "tilt"
        base = obs.base_pose_world[:3, 3]
        yaw = math.atan2(obs.base_pose_world[1, 0], obs.base_pose_world[0, 0])
        hips = np.array([[0.3455, 0.0], [-0.3455, 0.0]])
        hx = base[0] + math.cos(yaw) * hips[:, 0]
        hy = base[1] + math.sin(yaw) * hips[:, 0]
        if base[2] - float(np.max(self._height(hx, hy))) < self.config.min_trunk_height:
            return "trunk_low"
        if obs.object_pose_world[2, 3] < self._table_top - self.config.object_fall_margin:
            return "object_fell"
        return None


_MODELS: dict = {}


def object_model(spec):
    """The ``perception.ObjectModel`` of an object spec (built once per process)."""
    from perception.pose import ObjectModel

    from ..sim.objects import object_mesh

    key = (spec.name, str(spec.source_path), tuple(spec.size))
    model = _MODELS.get(key)
    if model is None:
        mesh = object_mesh(spec)
        model = ObjectModel.from_mesh(mesh.vertices, mesh.faces, name=spec.name)
        _MODELS[key] = model
    return model
