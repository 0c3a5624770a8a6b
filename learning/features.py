"""Observation → feature vectors for the teacher and the student (numpy only, no torch).

Everything here reads a task observation *by attribute* (duck typing: the fields of
``devigrasp.task.StepObservation``), a grasp set by attribute (``poses`` (M, 4, 4) pinch frames
in the object frame, ``widths`` (M,) [m], ``scores`` (M,)), and the object's size (3,) [m] and
category name, so the same code serves data collection, training and ``devigrasp bench``
without importing the simulator (DESIGN §1: ``learning`` ← ``perception`` only).

Only what ``StepObservation`` carries is used: the joint positions and velocities of the
env's ``robot_state`` are not in it (a policy driven by ``devigrasp.bench.episode.run_task_episode``
never sees them), so ``s`` is a 7-number summary of the robot.

Vectors (all float32):

``s`` (7)         robot state: trunk roll, pitch [rad], forward speed [m/s], yaw rate [rad/s],
                  trunk height [m], gripper angle [rad], gripper-holding flag.
``e`` (9)         end-effector in the arm-base frame: position [m], rotation as its first two
                  matrix columns (the continuous 6-D form; RPY wraps).
``xi`` (10 + 1)   task context: accumulated EE goal position [m], sin and cos of its RPY,
                  step / ``max_steps``; the teacher's also the table top height over the arm
                  base [m] (privileged), and with ``TeacherConfig.table_face`` (+ 1) the
                  distance along the heading to the table's front face [m] (privileged,
                  ``table_face_distance``).
``f_o`` (16)      object feature, a deterministic geometric descriptor of the object: size (3)
                  [m], category one-hot (6, ``CATEGORIES``), footprint aspect (short/long
                  side), height / footprint, and five numbers of its offline antipodal grasp
                  set (sampled from the mesh): mean and std width [m], fraction of
                  top-down candidates (approach·ẑ < −0.7), mean quality, count / 64. The mass is
                  left out: every library object weighs 0.1 kg and the policy interface does
                  not pass it.
``G`` (N, 14)     per grasp candidate in the arm-base frame (transformed online each step with
                  the privileged object pose): pinch position (3) [m], approach axis (3),
                  closing axis (3), width [m], quality, pinch position − EE position (3) [m];
                  ``G_mask`` (N,) 1 for a real candidate, 0 for padding.

Pointer labels and commands (``pointer_offset``, ``pointer_command``): a teacher with
``head="pointer"`` names a candidate (its grasp attention's argmax) and an offset of the hand's
target in that candidate's frame (x = approach, z = closing axis, y = z × x; the target keeps
the candidate's rotation); the command then moves the accumulated goal toward that target as
the classical policy's ``_toward`` does: Δp = target − goal (capped at ``grasp_speed`` per
step on the slow final advance), ΔRPY the wrapped change to the candidate's rotation, both
clipped to the command's bounds.

Student (``StudentFeaturizer``, per step): the two views' mask·depth images quantized to
uint8 (0 = not target, 1 = target without valid depth, 2..255 = depth 0..``DEPTH_RANGE`` m), the
THM hold of each view (``perception.TargetRecovery``: which past image stands in for a missing
one, K = 3), and the TMA tokens: the last L = 4 steps of each camera (descriptor, reliability,
validity, pixel statistics from ``perception.describe_view``) plus the memory and recovery
hypotheses of ``perception.TargetRecovery``, with a validity mask and each token's τ.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

CATEGORIES = ("bowl", "ball", "box", "bottle", "mug", "tool")
VIEWS = ("forward", "wrist")
DEPTH_RANGE = 3.0
"""[m] depth quantization range of the student images."""
N_S, N_E, N_XI_STUDENT, N_XI_TEACHER, N_FO, N_G = 7, 9, 10, 11, 16, 14
COMMAND_SCALE = np.array([0.02, 0.02, 0.02, 0.06, 0.06, 0.06, 1.0, 0.22, 0.6])
"""Physical bound of each command entry (DESIGN §3, ``devigrasp.task.ACTION_SCALE``):
[m, m, m, rad, rad, rad, -, m/s, rad/s]."""
TOKEN_DIM = 13
"""Features per TMA token (camera: τ(3), ρ, valid, area, depth mean, depth std, displacement,
four reliability terms; memory/recovery: τ(3), confidence, valid, age/K, freshness, zeros)."""


def _rpy(R: np.ndarray) -> np.ndarray:
    """ZYX roll, pitch, yaw of a rotation matrix (as ``controllers.model.matrix_to_rpy``)."""
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    return np.array([math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])])


def rpy_matrix(rpy) -> np.ndarray:
    """Rotation matrix of ZYX roll, pitch, yaw (the inverse of ``_rpy``)."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _closest_rpy(rpy: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Of the two RPY triples of one rotation, the one nearest ``ref``."""
    r, p, y = rpy
    alt = (np.array([r + math.pi, math.pi - p, y + math.pi]) + math.pi) % (2 * math.pi) - math.pi

    def dist(a):
        return np.abs((a - ref + math.pi) % (2 * math.pi) - math.pi).sum()

    return min((np.asarray(rpy, float), alt), key=dist)


def rpy_delta(goal_rpy: np.ndarray, R_target: np.ndarray) -> np.ndarray:
    """Wrapped roll/pitch/yaw change [rad] from ``goal_rpy`` to the rotation ``R_target``."""
    goal_rpy = np.asarray(goal_rpy, float)
    rpy = _closest_rpy(_rpy(np.asarray(R_target, float)), goal_rpy)
    return (rpy - goal_rpy + math.pi) % (2 * math.pi) - math.pi


def candidate_frame(g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(R (3, 3), p (3,))`` of one ``G`` row: columns approach, closing × approach, closing."""
    g = np.asarray(g, float)
    x, z = g[3:6], g[6:9]
    return np.stack([x, np.cross(z, x), z], axis=1), g[0:3]


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle [rad] of the rotation between two rotation matrices."""
    cos = (np.trace(np.asarray(R_a, float).T @ np.asarray(R_b, float)) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, float(cos))))


def pointer_offset(g: np.ndarray, T_target: np.ndarray, max_angle: float = 0.05) -> np.ndarray | None:
    """The hand's target (4, 4, arm-base frame) in the frame of candidate row ``g``: its
    position offset (3,) [m], or None when the target's rotation is not the candidate's
    (more than ``max_angle`` [rad] apart)."""
    R, p = candidate_frame(g)
    T_target = np.asarray(T_target, float)
    if rotation_angle(R, T_target[:3, :3]) > max_angle:
        return None
    return (R.T @ (T_target[:3, 3] - p)).astype(np.float32)


def target_command(target_p: np.ndarray, target_R: np.ndarray, xi: np.ndarray,
                   max_step: float | None = None) -> np.ndarray:
    """Normalized Δp, ΔRPY (6,) moving the accumulated goal (``xi``: its position, sin and cos
    of its RPY) toward a pose in the arm-base frame, as the classical policy's ``_toward``
    does: Δp = target − goal (its norm capped at ``max_step`` [m] when given), ΔRPY the
    wrapped change to ``target_R``, both clipped to the command's bounds."""
    xi = np.asarray(xi, float)
    dp = np.asarray(target_p, float) - xi[0:3]
    n = float(np.linalg.norm(dp))
    if max_step is not None and n > max_step:
        dp *= max_step / n
    drpy = rpy_delta(np.arctan2(xi[3:6], xi[6:9]), target_R)
    return np.clip(np.concatenate([dp, drpy]) / COMMAND_SCALE[:6], -1.0, 1.0)


def nearest_candidate(G: np.ndarray, mask: np.ndarray, T_target: np.ndarray, max_angle: float = 0.6,
                      metres_per_radian: float = 0.05) -> int:
    """The valid row of ``G`` whose pose is nearest ``T_target`` (4, 4, the same frame):
    least position distance + ``metres_per_radian`` × rotation angle, among the rows within
    ``max_angle`` [rad] of its rotation; −1 when there is none. The pointer student's label:
    the expert's grasp on the true pose named among the candidates at an estimated one."""
    T = np.asarray(T_target, float)
    best, best_cost = -1, math.inf
    for i in np.flatnonzero(np.asarray(mask) > 0.5):
        R, p = candidate_frame(G[i])
        angle = rotation_angle(R, T[:3, :3])
        if angle > max_angle:
            continue
        cost = float(np.linalg.norm(p - T[:3, 3])) + metres_per_radian * angle
        if cost < best_cost:
            best, best_cost = int(i), cost
    return best


def candidate_pose(g: np.ndarray) -> np.ndarray:
    """(4, 4) the pose of candidate row ``g`` (``candidate_frame``)."""
    R, p = candidate_frame(g)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def rotation_from_6d(r6: np.ndarray) -> np.ndarray:
    """Rotation matrix from two (not necessarily orthonormal) column vectors (Gram–Schmidt)."""
    a = np.asarray(r6[0:3], float)
    a = a / max(np.linalg.norm(a), 1e-9)
    b = np.asarray(r6[3:6], float)
    b = b - a * float(a @ b)
    b = b / max(np.linalg.norm(b), 1e-9)
    return np.stack([a, b, np.cross(a, b)], axis=1)


def pointer_command(g: np.ndarray, offset: np.ndarray, xi: np.ndarray, slow: bool,
                    grasp_speed: float = 0.012) -> np.ndarray:
    """Normalized Δp, ΔRPY (6,) toward candidate row ``g`` shifted by ``offset`` in its frame,
    in its rotation (``target_command``; ``slow`` caps the step at ``grasp_speed``)."""
    R, p = candidate_frame(g)
    return target_command(p + R @ np.asarray(offset, float), R, xi, grasp_speed if slow else None)


def anchor_row(T_anchor: np.ndarray) -> np.ndarray:
    """(9,) a lift anchor (4, 4, arm-base frame: the hand's pose at the close) as the lift
    head reads it: position, first and third rotation columns (``candidate_frame`` rebuilds
    the rotation from them, as from a candidate row)."""
    T = np.asarray(T_anchor, float)
    return np.concatenate([T[:3, 3], T[:3, 0], T[:3, 2]]).astype(np.float32)


def lift_label(T_anchor: np.ndarray, T_target: np.ndarray) -> np.ndarray:
    """(9,) a lift target (4, 4, arm-base frame) in the anchor's frame: position [m], first two
    rotation columns (what the lift head predicts)."""
    R, p = candidate_frame(anchor_row(T_anchor))
    T = np.asarray(T_target, float)
    R_rel = R.T @ T[:3, :3]
    return np.concatenate([R.T @ (T[:3, 3] - p), R_rel[:, 0], R_rel[:, 1]]).astype(np.float32)


def lift_command(anchor: np.ndarray, lift_p: np.ndarray, lift_r6: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """Normalized Δp, ΔRPY (6,) toward the lift head's target (``lift_p``, ``lift_r6`` in the
    frame of ``anchor``, an ``anchor_row``), as ``target_command``."""
    R, p = candidate_frame(anchor)
    return target_command(p + R @ np.asarray(lift_p, float), R @ rotation_from_6d(lift_r6), xi)


def robot_state(obs) -> np.ndarray:
    roll, pitch, _ = _rpy(np.asarray(obs.base_pose_world)[:3, :3])
    v = np.asarray(obs.base_velocity, float)
    return np.array([roll, pitch, v[0], v[1], obs.base_pose_world[2, 3], obs.gripper_q,
                     float(obs.gripper_holding)], np.float32)


def ee_state(obs) -> np.ndarray:
    T = np.asarray(obs.ee_pose_arm_base)
    return np.concatenate([T[:3, 3], T[:3, 0], T[:3, 1]]).astype(np.float32)


def task_context(obs, max_steps: int = 150, privileged: bool = False, table_face: bool = False) -> np.ndarray:
    g = np.asarray(obs.ee_goal, float)
    xi = [g[:3], np.sin(g[3:]), np.cos(g[3:]), [obs.step / max_steps]]
    if privileged:
        xi.append([obs.table_height - obs.arm_base_world[2, 3]])
    if table_face:
        xi.append([table_face_distance(obs)])
    return np.concatenate(xi).astype(np.float32)


def table_face_distance(obs, far: float = 2.0) -> float:
    """[m] from the arm base to the table's front face (``obs.table_front_x``, privileged) along
    the heading, clipped to [−0.5, ``far``]; ``far`` when unknown or facing away. The classical
    policy stops its approach on this distance (measured in its forward depth image)."""
    T = np.asarray(obs.arm_base_world, float)
    front = float(getattr(obs, "table_front_x", float("nan")))
    heading = T[0, 0]
    if not math.isfinite(front) or heading < 0.2:
        return far
    return float(np.clip((front - T[0, 3]) / heading, -0.5, far))


def object_feature(size, category: str, grasps) -> np.ndarray:
    size = np.asarray(size, float)
    onehot = np.zeros(len(CATEGORIES))
    if category in CATEGORIES:
        onehot[CATEGORIES.index(category)] = 1.0
    foot = max(size[0], size[1], 1e-6)
    w = np.asarray(grasps.widths, float)
    appr_z = np.asarray(grasps.poses, float)[:, 2, 0] if len(w) else np.zeros(0)
    gstats = [w.mean(), w.std(), float(np.mean(appr_z < -0.7)), float(np.mean(grasps.scores)),
              len(w) / 64.0] if len(w) else [0.0] * 5
    return np.concatenate([size, onehot, [min(size[0], size[1]) / foot, size[2] / foot], gstats]).astype(np.float32)


def grasp_candidates(obs, grasps, n: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """``(G (n, 14), mask (n,))`` in the arm-base frame (module docstring)."""
    G = np.zeros((n, N_G), np.float32)
    mask = np.zeros(n, np.float32)
    m = min(n, len(grasps.widths))
    if m:
        T_ab_obj = np.linalg.inv(np.asarray(obs.arm_base_world)) @ np.asarray(obs.object_pose_world)
        P = T_ab_obj[None] @ np.asarray(grasps.poses[:m], float)
        ee = np.asarray(obs.ee_pose_arm_base)[:3, 3]
        G[:m, 0:3] = P[:, :3, 3]
        G[:m, 3:6] = P[:, :3, 0]
        G[:m, 6:9] = P[:, :3, 2]
        G[:m, 9] = grasps.widths[:m]
        G[:m, 10] = grasps.scores[:m]
        G[:m, 11:14] = P[:, :3, 3] - ee
        mask[:m] = 1.0
    return G, mask


class TeacherFeaturizer:
    """Privileged features per step: ``{"f_o", "s", "e", "xi", "G", "G_mask"}``."""

    def __init__(self, n_grasps: int = 64, max_steps: int = 150, table_face: bool = False):
        self.n_grasps, self.max_steps = int(n_grasps), int(max_steps)
        self.table_face = bool(table_face)
        self.grasps = None
        self.f_o = None

    def reset(self, obs, grasps, object_size, category: str | None = None) -> None:
        self.grasps = grasps
        self.f_o = object_feature(object_size, category or getattr(obs, "object_category", ""), grasps)

    def __call__(self, obs) -> dict:
        G, mask = grasp_candidates(obs, self.grasps, self.n_grasps)
        return {"f_o": self.f_o, "s": robot_state(obs), "e": ee_state(obs),
                "xi": task_context(obs, self.max_steps, privileged=True, table_face=self.table_face),
                "G": G, "G_mask": mask}


def quantize_view(mask: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """mask·depth as uint8 (module docstring)."""
    m = np.asarray(mask).astype(bool)
    d = np.nan_to_num(np.asarray(depth, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    q = np.zeros(m.shape, np.uint8)
    ok = m & (d > 0)
    q[m] = 1
    q[ok] = (2 + np.clip(d[ok] / DEPTH_RANGE, 0.0, 1.0) * 253).astype(np.uint8)
    return q


def camera_token(o) -> np.ndarray:
    """A camera token from a ``perception.ViewObservation``."""
    t = np.zeros(TOKEN_DIM, np.float32)
    if o is None or not o.valid:
        return t
    t[0:3] = o.tau
    t[3] = o.reliability
    t[4] = 1.0
    t[5] = min(1.0, o.n_valid / 200.0)
    t[6] = o.depth_mean / DEPTH_RANGE
    t[7] = min(1.0, o.depth_std / 0.5)
    t[8] = min(1.0, o.displacement)
    t[9:13] = o.terms
    return t


def hypothesis_token(h, hold: int) -> np.ndarray:
    """A memory/recovery token from a ``perception.Hypothesis``."""
    t = np.zeros(TOKEN_DIM, np.float32)
    t[0:3] = h.tau
    t[3] = h.confidence
    t[4] = float(h.valid)
    t[5] = min(3.0, h.age / max(hold, 1))
    t[6] = h.freshness
    return t


class StudentFeaturizer:
    """Per-step student inputs from the degraded views (THM, recovery and descriptors from
    ``perception``; only the bookkeeping of the token window and the held images is here).

    ``__call__(obs)`` returns ``{"img" (2, H, W) uint8 current views, "held" (2, H, W) uint8
    THM images (the current one when valid, else the most recent valid one no older than K,
    else zeros), "held_age" (2,) int (−1: none), "tokens" (2L + 2, TOKEN_DIM), "token_valid"
    (2L + 2,), "token_tau" (2L + 2, 3), "s", "xi"}``. Token order: forward t−L+1..t, wrist
    t−L+1..t, memory, recovery.
    """

    def __init__(self, window: int = 4, capacity: int = 8, hold: int = 3, inertia: float = 3.0,
                 max_steps: int = 150):
        from perception import TargetRecovery

        self.L, self.hold, self.max_steps = int(window), int(hold), int(max_steps)
        self.recovery = TargetRecovery(VIEWS, capacity=capacity, hold=hold, inertia=inertia)
        self.reset()

    @property
    def n_tokens(self) -> int:
        return 2 * self.L + 2

    def reset(self) -> None:
        self.recovery.reset()
        self._prev = {v: None for v in VIEWS}
        self._tokens = {v: deque([np.zeros(TOKEN_DIM, np.float32)] * self.L, maxlen=self.L) for v in VIEWS}
        self._images = {v: {} for v in VIEWS}  # step -> image, for the THM hold

    def __call__(self, obs) -> dict:
        from perception import describe_view

        step = int(obs.step)
        obs_by_view, imgs = {}, []
        for v in VIEWS:
            fr = obs.views.get(v) if obs.views else None
            if fr is None:
                o = None
                img = None
            else:
                o = describe_view(fr, self._prev[v])
                img = quantize_view(fr.mask, fr.depth)
            if o is not None and o.valid:
                self._prev[v] = o
            obs_by_view[v] = o
            imgs.append(img)
        rec = self.recovery.update(obs_by_view, step)
        H = W = None
        for img in imgs:
            if img is not None:
                H, W = img.shape
        if H is None:
            H, W = 54, 96
        cur = np.stack([img if img is not None else np.zeros((H, W), np.uint8) for img in imgs])
        held = np.zeros_like(cur)
        held_age = np.full(2, -1, np.int64)
        for i, v in enumerate(VIEWS):
            o = obs_by_view[v]
            if o is not None and o.valid:
                self._images[v][step] = cur[i]
            _, age = self.recovery.memories[v].held(step)
            if age >= 0 and (step - age) in self._images[v]:
                held[i] = self._images[v][step - age]
                held_age[i] = age
            for s in [s for s in self._images[v] if s < step - self.hold]:
                del self._images[v][s]
            self._tokens[v].append(camera_token(o))
        cams = [t for v in VIEWS for t in self._tokens[v]]
        tokens = np.stack(cams + [hypothesis_token(rec.memory, self.hold), hypothesis_token(rec.recovery, self.hold)])
        valid = tokens[:, 4] > 0.5
        return {"img": cur, "held": held, "held_age": held_age, "tokens": tokens, "token_valid": valid,
                "token_tau": tokens[:, 0:3].copy(), "s": robot_state(obs),
                "xi": task_context(obs, self.max_steps, privileged=False)}
