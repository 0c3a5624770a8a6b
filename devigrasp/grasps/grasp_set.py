"""Grasp candidates as data: the pinch-frame conventions, ``GraspSet`` and the errors of
grasp sampling.

Conventions
-----------
A **grasp** is the pose of the *pinch frame* in the object frame, ``T_object_grasp`` (4×4),
plus ``width`` [m] (the distance between the two contacts) and a quality score in [0, 1].

- Pinch-frame axes equal the robot's ``gripperStator`` axes at the grasp: **x** = approach
  direction (from the wrist toward the jaw tips), **z** = from the fixed (lower) jaw toward the
  moving (upper) jaw, i.e. the closing axis, **y** = z × x.
- Origin: the midpoint between the two contacts. The fixed jaw's contact (its pad) is at
  origin − (width/2)·z, the moving jaw's at origin + (width/2)·z.
- Given the Z1's one-moving-jaw geometry the ``gripperStator`` frame origin is at
  origin − GRASP_X·x − (FIXED_PAD_Z + width/2)·z: the pinch is centred on the pads at
  ``GRASP_X`` (~14 mm behind the tips), the fixed pad touches the fixed contact
  (``stator_pose``).
- The URDF's ``grasp_point`` frame (the controller's end-effector frame, placed for a 40 mm
  object) that realises the grasp has the same axes and its origin at
  origin − (width/2 − 0.02)·z (``grasp_point_pose``).
- The jaw opening for a grasp is ``RobotDescription.gripper_opening_for_width(width)``.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pybullet

from devigrasp.sim import robot as R

NOMINAL_GRASP_WIDTH = R.NOMINAL_GRASP_WIDTH


class GraspError(RuntimeError):
    """Grasp sampling or the grasp cache failed; the message says why."""


class NoGraspFound(GraspError):
    """No candidate survived; ``stats`` holds how many were rejected at each stage."""

    def __init__(self, message: str, stats: Mapping[str, int]):
        super().__init__(message)
        self.stats = dict(stats)


class FewGraspsWarning(UserWarning):
    """``sample_grasps`` found fewer valid grasps than asked for."""


# ------------------------------------------------------------------------------- conventions


def _as_batch(T: np.ndarray, width) -> tuple[np.ndarray, np.ndarray, bool]:
    T = np.asarray(T, dtype=float)
    single = T.ndim == 2
    Tb = T[None] if single else T
    w = np.broadcast_to(np.asarray(width, dtype=float), Tb.shape[:1])
    return Tb, w, single


def _pinch_batch(pinch_x, n: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(R.GRASP_X if pinch_x is None else pinch_x, dtype=float), (n,))


def stator_pose(T_grasp: np.ndarray, width, pinch_x=None) -> np.ndarray:
    """Pose of the ``gripperStator`` frame that realises a grasp (same frame as ``T_grasp``).

    ``T_grasp``: (4, 4) or (N, 4, 4) pinch-frame pose(s); ``width`` [m]: scalar or (N,);
    ``pinch_x`` [m]: where along the jaws the pinch sits (scalar or (N,), default GRASP_X).
    Origin − pinch_x·x − (FIXED_PAD_Z + width/2)·z, same axes.
    """
    Tb, w, single = _as_batch(T_grasp, width)
    px = _pinch_batch(pinch_x, len(Tb))
    out = Tb.copy()
    out[:, :3, 3] -= px[:, None] * Tb[:, :3, 0] + (R.FIXED_PAD_Z + w / 2)[:, None] * Tb[:, :3, 2]
    return out[0] if single else out


def grasp_point_pose(T_grasp: np.ndarray, width, pinch_x=None) -> np.ndarray:
    """Pose of the URDF's ``grasp_point`` frame (the controller's end effector) for a grasp.

    Same axes; origin shifted by −(width/2 − NOMINAL_GRASP_WIDTH/2)·z, since ``grasp_point``
    sits where the jaws pinch a 40 mm object at GRASP_X, and by −(pinch_x − GRASP_X)·x when
    the pinch sits elsewhere along the jaws (``pinch_x``, scalar or (N,), default GRASP_X).
    """
    Tb, w, single = _as_batch(T_grasp, width)
    px = _pinch_batch(pinch_x, len(Tb))
    out = Tb.copy()
    out[:, :3, 3] -= ((w - NOMINAL_GRASP_WIDTH) / 2)[:, None] * Tb[:, :3, 2] + (px - R.GRASP_X)[:, None] * Tb[:, :3, 0]
    return out[0] if single else out


def grasp_contacts(T_grasp: np.ndarray, width) -> tuple[np.ndarray, np.ndarray]:
    """(fixed-jaw contact, moving-jaw contact) [m] of grasp(s), each (3,) or (N, 3)."""
    Tb, w, single = _as_batch(T_grasp, width)
    o, z = Tb[:, :3, 3], Tb[:, :3, 2]
    fixed, moving = o - (w / 2)[:, None] * z, o + (w / 2)[:, None] * z
    return (fixed[0], moving[0]) if single else (fixed, moving)


def pose_matrix(position: Sequence[float], quat_xyzw: Sequence[float]) -> np.ndarray:
    """4×4 pose from a position [m] and a PyBullet (x, y, z, w) quaternion (e.g. ``pose_of``)."""
    T = np.eye(4)
    T[:3, :3] = np.array(pybullet.getMatrixFromQuaternion([float(q) for q in quat_xyzw])).reshape(3, 3)
    T[:3, 3] = np.asarray(position, dtype=float)
    return T


# ----------------------------------------------------------------------------------- GraspSet


@dataclass(frozen=True)
class GraspSet:
    """N grasp candidates of one object, in one frame (``frame``; ``"object"`` when sampled).

    poses: (N, 4, 4) pinch-frame poses ``T_frame_grasp`` (module docstring conventions).
    widths: (N,) contact distances [m].
    scores: (N,) geometric quality in [0, 1] (higher is better).
    approach: (N, 3) approach directions, ``poses[:, :3, 0]``.
    object_name: the object's name.
    params: the sampler settings and cache key that produced the set (JSON-able).
    frame: name of the frame the poses are in.
    stats: per-stage candidate counts of the run that produced the set (JSON-able).
    pinch_x: (N,) where along the jaws (``gripperStator`` x [m]) each pinch is planned to sit:
        the execution profile's (``profiles.profile_for``) value the sampler checked the
        gripper at; GRASP_X for files written before sampler version 2.
    opening: (N,) ``jointGripper`` angle [rad] the check opened the gripper to (the profile's
        ``open_angle``); ``gripper_opening_for_width`` for older files.
    """

    poses: np.ndarray
    widths: np.ndarray
    scores: np.ndarray
    approach: np.ndarray
    object_name: str
    params: Mapping[str, Any] = field(default_factory=dict)
    frame: str = "object"
    stats: Mapping[str, Any] = field(default_factory=dict)
    pinch_x: np.ndarray | None = None
    opening: np.ndarray | None = None

    def __post_init__(self):
        n = len(self.poses)
        if self.pinch_x is None:
            object.__setattr__(self, "pinch_x", np.full(n, R.GRASP_X))
        if self.opening is None:
            object.__setattr__(self, "opening", np.array(
                [R.RobotDescription.gripper_opening_for_width(float(w)) for w in np.asarray(self.widths).reshape(-1)]))
        object.__setattr__(self, "pinch_x", np.asarray(self.pinch_x, dtype=float).reshape(-1))
        object.__setattr__(self, "opening", np.asarray(self.opening, dtype=float).reshape(-1))
        if self.pinch_x.shape != (n,) or self.opening.shape != (n,):
            raise GraspError(f"inconsistent GraspSet shapes: pinch_x {self.pinch_x.shape}, opening {self.opening.shape}")
        if self.poses.shape != (n, 4, 4) or self.widths.shape != (n,) or self.scores.shape != (n,) \
                or self.approach.shape != (n, 3):
            raise GraspError(f"inconsistent GraspSet shapes: poses {self.poses.shape}, widths {self.widths.shape}, "
                             f"scores {self.scores.shape}, approach {self.approach.shape}")

    @classmethod
    def from_arrays(cls, poses, widths, scores, object_name: str, params=None, frame="object", stats=None,
                    pinch_x=None, opening=None):
        poses = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
        return cls(poses, np.asarray(widths, dtype=float).reshape(-1), np.asarray(scores, dtype=float).reshape(-1),
                   poses[:, :3, 0].copy(), object_name, dict(params or {}), frame, dict(stats or {}), pinch_x, opening)

    def __len__(self) -> int:
        return len(self.poses)

    def __getitem__(self, index) -> "GraspSet":
        """A subset (slice, index array or boolean mask) as a new GraspSet."""
        if isinstance(index, (int, np.integer)):
            index = [int(index)]
        return GraspSet(self.poses[index], self.widths[index], self.scores[index], self.approach[index],
                        self.object_name, self.params, self.frame, self.stats, self.pinch_x[index], self.opening[index])

    def transformed(self, T_frame_object: np.ndarray, frame: str = "world") -> "GraspSet":
        """The same grasps in another frame: poses ``T_frame_object @ T_object_grasp``.

        Online: ``T_armbase_object = inv(T_world_armbase) @ T_world_object`` gives the grasps
        in the arm-base frame of the 9-D command.
        """
        T = np.asarray(T_frame_object, dtype=float)
        if T.shape != (4, 4):
            raise GraspError(f"T_frame_object must be 4×4, got shape {T.shape}")
        poses = T @ self.poses
        return GraspSet(poses, self.widths.copy(), self.scores.copy(), poses[:, :3, 0].copy(), self.object_name,
                        self.params, frame, self.stats, self.pinch_x.copy(), self.opening.copy())

    def contacts(self) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) fixed-jaw and (N, 3) moving-jaw contact points, in ``frame``."""
        return grasp_contacts(self.poses, self.widths)

    def stator_poses(self) -> np.ndarray:
        """(N, 4, 4) ``gripperStator`` poses realising the grasps at their ``pinch_x``."""
        return stator_pose(self.poses, self.widths, self.pinch_x)

    def grasp_point_poses(self) -> np.ndarray:
        """(N, 4, 4) ``grasp_point`` (end-effector) poses realising the grasps at their ``pinch_x``."""
        return grasp_point_pose(self.poses, self.widths, self.pinch_x)

    def openings(self) -> np.ndarray:
        """(N,) ``jointGripper`` angles [rad] to open to before closing on each grasp (``opening``)."""
        return self.opening.copy()

    def to_npz(self, path: os.PathLike) -> Path:
        """Write the set (byte-identical for identical content; atomic rename)."""
        meta = {"object_name": self.object_name, "params": self.params, "frame": self.frame, "stats": self.stats}
        arrays = {"poses": self.poses, "widths": self.widths, "scores": self.scores, "pinch_x": self.pinch_x,
                  "opening": self.opening, "meta": np.array(json.dumps(meta, sort_keys=True))}
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}-", suffix=".npz", dir=path.parent)
        os.close(fd)
        try:
            with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
                for key, arr in arrays.items():
                    buf = io.BytesIO()
                    np.lib.format.write_array(buf, np.ascontiguousarray(arr), allow_pickle=False)
                    info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                    info.compress_type = zipfile.ZIP_DEFLATED
                    zf.writestr(info, buf.getvalue())
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        return path

    @classmethod
    def from_npz(cls, path: os.PathLike) -> "GraspSet":
        try:
            with np.load(Path(path), allow_pickle=False) as data:
                meta = json.loads(str(np.asarray(data["meta"]).reshape(-1)[0]))
                extra = {k: data[k] for k in ("pinch_x", "opening") if k in data.files}
                return cls.from_arrays(data["poses"], data["widths"], data["scores"], meta["object_name"],
                                       meta.get("params"), meta.get("frame", "object"), meta.get("stats"), **extra)
        except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
            raise GraspError(f"cannot read grasp file {path}: {exc}") from exc
