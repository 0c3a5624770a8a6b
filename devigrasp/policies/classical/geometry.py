"""Pose arithmetic the classical policy's parts share (4×4 poses, RPY [rad], camera pixels)."""

from __future__ import annotations

import math

import numpy as np

from controllers.model import matrix_to_rpy, rpy_to_matrix


def pose(position, rpy) -> np.ndarray:
    """4×4 pose from a position [m] and roll, pitch, yaw [rad]."""
    T = np.eye(4)
    T[:3, :3] = rpy_to_matrix(*rpy)
    T[:3, 3] = position
    return T


def yaw_of(T: np.ndarray) -> float:
    """Heading [rad] of a 4×4 pose's x axis about the world vertical."""
    return math.atan2(T[1, 0], T[0, 0])


def wrap_half_turn(angle: float) -> float:
    """``angle`` wrapped to [−π/2, π/2): the candidates are scored at both yaws 180° apart."""
    return (angle + math.pi / 2) % math.pi - math.pi / 2


def axis_angle(axis, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` [rad] about a unit ``axis`` (Rodrigues)."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def closest_rpy(rpy: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Of the two RPY triples of one rotation, the one nearest ``ref`` (avoids wrap-around)."""
    r, p, y = rpy
    alt = np.array([r + math.pi, math.pi - p, y + math.pi])
    cands = [np.asarray(rpy, float), (alt + math.pi) % (2 * math.pi) - math.pi]

    def dist(a):
        return np.abs((a - ref + math.pi) % (2 * math.pi) - math.pi).sum()

    return min(cands, key=dist)


def rpy_delta(goal_rpy: np.ndarray, R_target: np.ndarray) -> np.ndarray:
    """Wrapped roll/pitch/yaw change [rad] from ``goal_rpy`` to ``R_target`` (of its two RPY
    triples, the one nearer the goal)."""
    rpy = closest_rpy(matrix_to_rpy(R_target), goal_rpy)
    return (rpy - goal_rpy + math.pi) % (2 * math.pi) - math.pi


def rpy_travel(goal_rpy: np.ndarray, R_target: np.ndarray) -> float:
    """Largest per-angle change [rad] the command makes going from ``goal_rpy`` to
    ``R_target`` (it clips each of roll, pitch and yaw to 0.06 rad per step)."""
    return float(np.abs(rpy_delta(goal_rpy, R_target)).max())


def equivalent_yaws(symmetry: str) -> list:
    """Yaw offsets [rad] that map a model of this symmetry onto itself (a free model: two, for
    a choice of candidates)."""
    return {"none": [0.0], "180": [0.0, math.pi], "90": [0.0, math.pi / 2, math.pi, -math.pi / 2],
            "free": [0.0, math.pi]}[symmetry]


def inside_limits(q: np.ndarray, arm, margin: float) -> bool:
    """All joints at least ``margin`` [rad] inside their limits (a pose with room to carry)."""
    return bool(np.all(q > arm.lower + margin) and np.all(q < arm.upper - margin))


def pixels_to_world(frame, u: np.ndarray, v: np.ndarray, z: np.ndarray | None = None) -> np.ndarray:
    """(3, N) world points of pixels (u, v) at depths ``z`` [m] (OpenCV pinhole with the
    frame's ``K`` and ``T_world_camera``); ``z=None``: the rays' world directions (unit depth)."""
    K, T = frame.K, frame.T_world_camera
    zz = np.ones(np.shape(u)) if z is None else z
    cam = np.stack([(u - K[0, 2]) / K[0, 0] * zz, (v - K[1, 2]) / K[1, 1] * zz, zz])
    return T[:3, :3] @ cam if z is None else T[:3, :3] @ cam + T[:3, 3:4]
