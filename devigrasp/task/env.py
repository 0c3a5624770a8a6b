"""Gymnasium environment ``devigrasp/DeViGrasp-v0`` around ``devigrasp.task.GraspTask``.

Observation (a ``gymnasium.spaces.Dict``):

privileged (teacher, oracle, diagnostics)
    ``object_pose``     (7,)  object frame in the arm-base frame: position [m], quaternion (x, y, z, w)
    ``object_feature``  (12,) ``object_feature(spec)``: size (3) [m], mass [kg], category one-hot (6),
                              footprint aspect, height/width ratio
    ``robot_state``     (2·19 + 6,) joint positions and velocities (controller order), trunk
                              roll, pitch [rad], forward speed [m/s], yaw rate [rad/s], trunk height [m],
                              gripper holding flag
    ``ee``              (7,)  end-effector position [m] and RPY [rad] in the arm-base frame, gripper angle [rad]
    ``task_context``    (9,)  accumulated EE goal (6), table top height over the arm base [m], step/150,
                              hold counter/25
    ``grasp_candidates`` (N, 10) per candidate in the arm-base frame: pinch position (3), approach (3),
                              closing axis (3), width [m]
    ``grasp_mask``      (N,)  1 for a real candidate, 0 for padding

visual (deployable)
    ``forward_mask``, ``wrist_mask``   (54, 96) uint8 {0, 1}: degraded target masks
    ``forward_depth``, ``wrist_depth`` (54, 96) float32 [m]: degraded depth (0 = invalid)
    ``proprioception``  (2·19 + 6,) the same vector as ``robot_state`` (a real robot has it)

Action: the normalized 9-D command of DESIGN §3 in [-1, 1] (``devigrasp.task``).

Reward (documented for the learning package; VBC-style terms): ``-0.5·d(ee, object)``
(approach), ``+2·(lift_t − lift_{t−1})`` with lift the object's rise [m] clipped to [0, 0.35]
(so the episode total is 2·max lift), ``+1`` per step while the object is held lifted, ``+10`` on success, ``-0.02·‖a_t − a_{t−1}‖₁`` (action rate),
``-5`` on a failure termination.

Make it with ``import devigrasp`` then ``gymnasium.make("devigrasp/DeViGrasp-v0", ...)`` (the
package registers the id without importing this module), or with
``gymnasium.make("devigrasp.env:devigrasp/DeViGrasp-v0", ...)``. Options: ``terrain``, ``level``,
``objects`` ("seen" | "unseen" | a library name | a path), ``n_grasps`` (N, default 64),
``max_steps``, ``motion`` (``static``, ``dq1``, ``dq2``: the table moves, DQ-Bench). ``reset(seed=..., options={"object": name})`` picks another object; otherwise
the episode's object is drawn from the split with the env's seeded generator.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from controllers.model import matrix_to_rpy

from .grasp_task import GraspTask, TaskConfig

CATEGORY_ORDER = ("bowl", "ball", "box", "bottle", "mug", "tool")
N_JOINTS = 19


def object_feature(spec) -> np.ndarray:
    """A deterministic geometric descriptor of an object (12 numbers, documented above)."""
    size = np.asarray(spec.size, dtype=np.float32)
    onehot = np.zeros(len(CATEGORY_ORDER), np.float32)
    if spec.category in CATEGORY_ORDER:
        onehot[CATEGORY_ORDER.index(spec.category)] = 1.0
    footprint = max(size[0], size[1])
    aspect = min(size[0], size[1]) / max(footprint, 1e-6)
    return np.concatenate([size, [spec.mass], onehot, [aspect, size[2] / max(footprint, 1e-6)]]).astype(np.float32)


def _quat_from_matrix(R: np.ndarray) -> np.ndarray:
    w = math.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1.0 + R[0, 0] - R[1, 1] - R[2, 2])) / 2, R[2, 1] - R[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - R[0, 0] + R[1, 1] - R[2, 2])) / 2, R[0, 2] - R[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - R[0, 0] - R[1, 1] + R[2, 2])) / 2, R[1, 0] - R[0, 1])
    return np.array([x, y, z, w])


class DeViGraspEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 6}

    def __init__(self, terrain: str = "flat", level: str = "difficult", objects: str = "seen",
                 n_grasps: int = 64, max_steps: int = 150, render_mode: str | None = None,
                 arm: str = "qp", motion: str = "static"):
        from ..sim.objects import object_library, resolve_object

        if objects in ("seen", "unseen"):
            self._objects = [s.name for s in object_library(objects)]
        else:
            self._objects = [resolve_object(objects).name if not _is_path(objects) else objects]
        self.objects = objects
        self.n_grasps = int(n_grasps)
        self.render_mode = render_mode
        self.task = GraspTask(TaskConfig(terrain=terrain, level=level, object=self._objects[0],
                                         max_steps=max_steps, arm=arm, motion=motion))
        h, w = self.task.config.camera_height, self.task.config.camera_width
        n_prop = 2 * N_JOINTS + 6
        f32 = np.float32
        inf = np.inf
        self.observation_space = spaces.Dict({
            "object_pose": spaces.Box(-inf, inf, (7,), f32),
            "object_feature": spaces.Box(-inf, inf, (12,), f32),
            "robot_state": spaces.Box(-inf, inf, (n_prop,), f32),
            "ee": spaces.Box(-inf, inf, (7,), f32),
            "task_context": spaces.Box(-inf, inf, (9,), f32),
            "grasp_candidates": spaces.Box(-inf, inf, (self.n_grasps, 10), f32),
            "grasp_mask": spaces.Box(0, 1, (self.n_grasps,), np.uint8),
            "forward_mask": spaces.Box(0, 1, (h, w), np.uint8),
            "wrist_mask": spaces.Box(0, 1, (h, w), np.uint8),
            "forward_depth": spaces.Box(0.0, inf, (h, w), f32),
            "wrist_depth": spaces.Box(0.0, inf, (h, w), f32),
            "proprioception": spaces.Box(-inf, inf, (n_prop,), f32),
        })
        self.action_space = spaces.Box(-1.0, 1.0, (9,), f32)
        self.task_observation = None
        """The last ``devigrasp.task.StepObservation`` (what the classical policy consumes)."""
        self.grasps = None
        self._last_action = np.zeros(9)

    # -- gymnasium --------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        name = options.get("object")
        if name is None:
            name = self._objects[int(self.np_random.integers(len(self._objects)))]
        episode_seed = int(self.np_random.integers(2**31 - 1))
        obs = self.task.reset(episode_seed, object_name=name)
        from ..grasps import grasps_for

        self.grasps = grasps_for(self.task.object_spec, n=self.n_grasps)
        self.task_observation = obs
        self._last_action = np.zeros(9)
        self._prev_lift = 0.0
        return self._obs(obs, hold=0), {"object": name, "episode_seed": episode_seed}

    def step(self, action):
        a = np.asarray(action, dtype=float)
        res = self.task.step(a)
        obs = res.observation
        self.task_observation = obs
        T_obj = obs.object_pose_world
        ee_w = self.task.ee_world()[:3, 3]
        d = float(np.linalg.norm(ee_w - T_obj[:3, 3]))
        lift = min(0.35, max(0.0, res.info["lifted_m"]))
        reward = -0.5 * d + 2.0 * (lift - self._prev_lift) + (1.0 if res.info["hold"] > 0 else 0.0)
        reward -= 0.02 * float(np.abs(a - self._last_action).sum())
        if res.success:
            reward += 10.0
        elif res.terminated:
            reward -= 5.0
        self._prev_lift = lift
        self._last_action = a.copy()
        info = {"success": res.success, "failure_reason": res.failure_reason, **res.info}
        return self._obs(obs, res.info["hold"]), float(reward), bool(res.terminated), bool(res.truncated), info

    def render(self):
        if self.render_mode == "rgb_array":
            return self.task.world.render_overview()
        return None

    def close(self):
        self.task.close()

    # -- observation ------------------------------------------------------------------------
    def _proprio(self, obs) -> np.ndarray:
        st = self.task.bridge.state
        roll, pitch, _ = matrix_to_rpy(obs.base_pose_world[:3, :3])
        extra = [roll, pitch, obs.base_velocity[0], obs.base_velocity[1], obs.base_pose_world[2, 3],
                 float(obs.gripper_holding)]
        return np.concatenate([st.q, st.dq, extra]).astype(np.float32)

    def _obs(self, obs, hold: int) -> dict:
        T_ab_inv = np.linalg.inv(obs.arm_base_world)
        T_ab_obj = T_ab_inv @ obs.object_pose_world
        pose = np.concatenate([T_ab_obj[:3, 3], _quat_from_matrix(T_ab_obj[:3, :3])]).astype(np.float32)
        ee = np.concatenate([obs.ee_pose_arm_base[:3, 3], matrix_to_rpy(obs.ee_pose_arm_base[:3, :3]),
                             [obs.gripper_q]]).astype(np.float32)
        ctx = np.concatenate([obs.ee_goal, [obs.table_height - obs.arm_base_world[2, 3],
                                            obs.step / self.task.config.max_steps,
                                            hold / self.task.config.hold_steps]]).astype(np.float32)
        cands = np.zeros((self.n_grasps, 10), np.float32)
        cmask = np.zeros(self.n_grasps, np.uint8)
        g = self.grasps
        n = min(self.n_grasps, len(g.widths))
        if n:
            P = T_ab_obj[None] @ g.poses[:n]
            cands[:n, 0:3] = P[:, :3, 3]
            cands[:n, 3:6] = P[:, :3, 0]
            cands[:n, 6:9] = P[:, :3, 2]
            cands[:n, 9] = g.widths[:n]
            cmask[:n] = 1
        prop = self._proprio(obs)
        out = {
            "object_pose": pose, "object_feature": object_feature(self.task.object_spec),
            "robot_state": prop, "ee": ee, "task_context": ctx, "grasp_candidates": cands,
            "grasp_mask": cmask, "proprioception": prop.copy(),
        }
        for view in ("forward", "wrist"):
            fr = obs.views.get(view)
            if fr is None:
                h, w = self.task.config.camera_height, self.task.config.camera_width
                out[f"{view}_mask"] = np.zeros((h, w), np.uint8)
                out[f"{view}_depth"] = np.zeros((h, w), np.float32)
            else:
                out[f"{view}_mask"] = np.asarray(fr.mask, np.uint8)
                d = np.nan_to_num(np.asarray(fr.depth, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
                out[f"{view}_depth"] = np.clip(d, 0.0, None)
        return out


def _is_path(s: str) -> bool:
    return any(s.lower().endswith(ext) for ext in (".urdf", ".obj", ".stl"))


def register() -> None:
    """Register ``devigrasp/DeViGrasp-v0`` with Gymnasium (idempotent)."""
    if "devigrasp/DeViGrasp-v0" not in gym.registry:
        gym.register(id="devigrasp/DeViGrasp-v0", entry_point="devigrasp.task.env:DeViGraspEnv", max_episode_steps=None)


register()
