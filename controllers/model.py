"""The controller's model of the B1 + Z1: a placo ``RobotWrapper`` (Pinocchio inside) built from
the prepared URDF, with name maps, limits and the frames the controllers use.

The arm-base frame (DESIGN §3), used by every end-effector command:

- origin at the Z1 mount (the ``link00`` frame origin);
- z axis straight up (opposite gravity), x axis the trunk's forward axis projected onto the
  horizontal plane, y = z × x: i.e. ``R_world_armbase = Rz(yaw_trunk)``, yaw-aligned with the
  trunk, roll and pitch gravity-aligned (the trunk's roll and pitch do not tilt it).

So a goal ``p`` in the arm-base frame is the world point
``p_world = p_link00_world + Rz(yaw_trunk) @ p``, and an orientation ``R`` (from roll, pitch,
yaw ``Rz(y) Ry(p) Rx(r)``) is ``R_world = Rz(yaw_trunk) @ R``. With zero RPY the grasp frame's
x axis (the jaws' direction) points forward and horizontal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ConfigError, FrameNotFound
from .state import RobotState


@dataclass(frozen=True)
class RobotSpec:
    """Names the controllers need, defaulting to the B1 + Z1 of DeViGrasp."""

    leg_names: tuple[str, ...] = ("FL", "FR", "RL", "RR")
    foot_frames: tuple[str, ...] = ("FL_foot", "FR_foot", "RL_foot", "RR_foot")
    hip_frames: tuple[str, ...] = ("FL_thigh", "FR_thigh", "RL_thigh", "RR_thigh")
    arm_joints: tuple[str, ...] = tuple(f"joint{i}" for i in range(1, 7))
    gripper_joint: str = "jointGripper"
    trunk_frame: str = "trunk"
    arm_base_frame: str = "link00"
    ee_frame: str = "grasp_point"
    foot_radius: float = 0.04
    """[m] collision-sphere radius: foot frames sit at the sphere centres."""
    stand_thigh: float = 0.8
    """[rad]"""
    stand_calf: float = -1.6
    """[rad]"""
    arm_home: tuple[float, ...] = (0.0, 0.6, -0.9, 0.3, 0.0, 0.0)
    """[rad]"""
    stand_height: float = 0.50
    """trunk height over flat ground in the stand pose [m]"""


# ---------------------------------------------------------------------------- rotations
def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``(x, y, z, w)``."""
    x, y, z, w = q
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    return np.array(
        [
            [1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)],
            [2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)],
            [2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)],
        ]
    )


def rpy_to_matrix(r: float, p: float, y: float) -> np.ndarray:
    """``Rz(y) Ry(p) Rx(r)`` (URDF convention)."""
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_rpy(R: np.ndarray) -> np.ndarray:
    """Inverse of ``rpy_to_matrix`` (pitch in [-π/2, π/2]).

    At pitch ±π/2 (an exactly vertical x axis: a top-down grasp) roll and yaw turn about the
    same axis and only their difference is defined; ``R[2, 1], R[2, 2], R[1, 0], R[0, 0]`` are
    then all zero and ``atan2(0, 0)`` would drop the rotation about the vertical. There roll
    is 0 and the yaw comes from the y column: ``Rz(y) Ry(±π/2)`` has ``R[0, 1] = −sin y``,
    ``R[1, 1] = cos y``."""
    p = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    if math.hypot(R[0, 0], R[1, 0]) < 1e-9:
        return np.array([0.0, p, math.atan2(-R[0, 1], R[1, 1])])
    r = math.atan2(R[2, 1], R[2, 2])
    y = math.atan2(R[1, 0], R[0, 0])
    return np.array([r, p, y])


def rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_of(R: np.ndarray) -> float:
    """Heading of a rotation: the yaw of its x axis projected on the horizontal plane."""
    return math.atan2(R[1, 0], R[0, 0])


def rotation_angle(R: np.ndarray) -> float:
    """Angle [rad] of a rotation matrix (geodesic distance to the identity)."""
    return math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0)))


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# ---------------------------------------------------------------------------- model
class RobotModel:
    """placo/Pinocchio model of the robot and the bookkeeping around it.

    ``update(state)`` writes a ``RobotState`` into the model (world-frame base twist converted
    to Pinocchio's local free-flyer velocity) and updates kinematics once; every query after
    it (frame poses, Jacobians, the arm-base frame) reads that one configuration.
    """

    def __init__(self, urdf_path: str | Path, spec: RobotSpec = RobotSpec()):
        import placo  # imported here so `controllers.state` etc. stay importable without it

        self.spec = spec
        self.urdf_path = Path(urdf_path)
        if not self.urdf_path.is_file():
            raise ConfigError(f"URDF not found: {self.urdf_path}")
        self.robot = placo.RobotWrapper(str(self.urdf_path), placo.Flags.ignore_collisions)
        self.joint_names: tuple[str, ...] = tuple(self.robot.joint_names())
        """Controller joint order (Pinocchio's): every ``RobotState.q`` follows it."""
        self.n_joints = len(self.joint_names)
        self.nv = self.robot.model.nv
        self._index = {n: i for i, n in enumerate(self.joint_names)}
        frames = set(self.robot.frame_names())
        for f in (*spec.foot_frames, *spec.hip_frames, spec.trunk_frame, spec.arm_base_frame, spec.ee_frame):
            if f not in frames:
                raise FrameNotFound(f, sorted(frames))
        self.leg_idx = np.array(
            [self._index[f"{leg}_{p}_joint"] for leg in spec.leg_names for p in ("hip", "thigh", "calf")]
        )
        self.arm_idx = np.array([self.joint(n) for n in spec.arm_joints])
        self.gripper_idx = self.joint(spec.gripper_joint)
        m = self.robot.model
        self.effort_limit = np.array(m.effortLimit[6:])
        self.lower = np.array(m.lowerPositionLimit[7:])
        self.upper = np.array(m.upperPositionLimit[7:])
        self.velocity_limit = np.array(m.velocityLimit[6:])
        self.mass = float(self.robot.total_mass())
        self.q_stand = np.zeros(self.n_joints)
        for leg in spec.leg_names:
            self.q_stand[self.joint(f"{leg}_thigh_joint")] = spec.stand_thigh
            self.q_stand[self.joint(f"{leg}_calf_joint")] = spec.stand_calf
        self.q_stand[self.arm_idx] = spec.arm_home
        self._q = np.zeros(m.nq)
        self._qd = np.zeros(m.nv)
        self.R_world_base = np.eye(3)
        self._nominal_feet = None

    def joint(self, name: str) -> int:
        """Index of a joint in the controller order."""
        try:
            return self._index[name]
        except KeyError:
            raise ConfigError(f"unknown joint {name!r}; valid: {list(self.joint_names)}") from None

    # -- state -------------------------------------------------------------------------
    def update(self, state: RobotState) -> None:
        """Write ``state`` into the model and update kinematics (once per tick)."""
        q, qd = self._q, self._qd
        q[0:3] = state.base_pos
        q[3:7] = state.base_quat
        q[7:] = state.q
        R = quat_to_matrix(state.base_quat)
        self.R_world_base = R
        qd[0:3] = R.T @ state.base_lin_vel
        qd[3:6] = R.T @ state.base_ang_vel
        qd[6:] = state.dq
        self.robot.state.q = q
        self.robot.state.qd = qd
        self.robot.update_kinematics()

    def set_configuration(self, base_pos, base_quat, q_joints) -> None:
        """Set a static configuration (zero velocity) and update kinematics."""
        s = RobotState(self.n_joints)
        s.base_pos[:] = base_pos
        s.base_quat[:] = base_quat
        s.q[:] = q_joints
        self.update(s)

    # -- frames ------------------------------------------------------------------------
    def frame_pose(self, frame: str) -> np.ndarray:
        """4×4 pose of ``frame`` in the world at the current configuration."""
        return self.robot.get_T_world_frame(frame)

    def frame_jacobian(self, frame: str) -> np.ndarray:
        """6×nv Jacobian ``[v; ω]`` of ``frame`` in the local-world-aligned convention (the
        frame's origin velocity and angular velocity in world axes; Pinocchio free-flyer
        velocity is local: ``v = [R^T v_base_world, R^T ω_world, dq]``)."""
        return self.robot.frame_jacobian(frame, "local_world_aligned")

    def arm_base_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """``(p_world, R_world_armbase)`` of the arm-base frame (see the module docstring)."""
        p = self.frame_pose(self.spec.arm_base_frame)[:3, 3].copy()
        return p, rot_z(yaw_of(self.R_world_base))

    def ee_in_arm_base(self) -> tuple[np.ndarray, np.ndarray]:
        """End-effector (grasp frame) position and rotation in the arm-base frame."""
        p_ab, R_ab = self.arm_base_pose()
        T = self.frame_pose(self.spec.ee_frame)
        return R_ab.T @ (T[:3, 3] - p_ab), R_ab.T @ T[:3, :3]

    def arm_base_to_world(self, pos, rpy) -> tuple[np.ndarray, np.ndarray]:
        """World position and rotation of a pose given in the arm-base frame."""
        p_ab, R_ab = self.arm_base_pose()
        return p_ab + R_ab @ np.asarray(pos, float), R_ab @ rpy_to_matrix(*rpy)

    def nominal_feet_base(self) -> np.ndarray:
        """Foot positions (4×3) in the trunk frame in the stand pose (flat ground)."""
        if self._nominal_feet is None:
            saved_q, saved_qd = self._q.copy(), self._qd.copy()
            self.set_configuration(np.zeros(3), (0, 0, 0, 1), self.q_stand)
            self._nominal_feet = np.array([self.frame_pose(f)[:3, 3] for f in self.spec.foot_frames])
            self.robot.state.q, self.robot.state.qd = saved_q, saved_qd
            self._q[:], self._qd[:] = saved_q, saved_qd
            self.robot.update_kinematics()
        return self._nominal_feet
