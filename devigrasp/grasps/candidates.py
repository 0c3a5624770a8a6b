"""Offline antipodal grasp candidates for the Z1's one-moving-jaw gripper, cached per object.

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

Sampler (``sample_grasps``, Dex-Net style)
------------------------------------------
1. ``surface_points`` points are drawn on the mesh (area-weighted, from the ``seed``); a ray
   from each, along its inward normal, is cast with ``pybullet.rayTestBatch`` on the mesh
   loaded as a static concave trimesh; the exit point is the second contact. Pairs are kept
   when ``min_width <= width <= max_width`` and both contact normals lie inside the friction
   cone (half-angle ``atan(friction)``) of the contact axis.
2. Each pair gives grasps with either contact on the fixed jaw, at ``rotations`` angles about
   the contact axis (random offset per pair).
3. Rejected: approaches from below (x·ẑ > ``max_approach_up``; ẑ is the object's up, the
   table normal for an object resting on its face), and any pose whose gripper comes within
   ``table_clearance`` of the resting plane z = 0 (exact on the gripper's hull vertices).
4. Collision check in a private PyBullet DIRECT client: a gripper-only URDF made from the
   prepared robot file (``gripperStator`` + ``gripperMover`` + ``link06`` collision hulls),
   opened to ``gripper_opening_for_width(width)``, is placed at the grasp with its fixed pad
   backed off ``jaw_clearance`` along −z (so the intended contact does not count), and again
   ``pregrasp_distance`` back along −x (the approach). It must clear the object's collision
   shape (the one the simulation uses: box, sphere, hull compound; a raw mesh: its hull if
   nearly convex, else the mesh) by ``margin``. Checks stop after ``max_checks`` poses or once
   ``pool_factor·n`` valid grasps are found; about 1 ms each, they dominate the cost.
5. **Score** (geometric quality, the online policy re-scores for reachability), a weighted sum
   of terms in [0, 1], weights ``SCORE_WEIGHTS``:
   ``antipodal`` = 1 − (worst normal-to-axis angle)/(cone half-angle);
   ``top`` = −x·ẑ clipped to [0, 1] (top-down 1, horizontal 0: ROBOT-NOTES reachability, the
   Z1 reaches top-down and tilted approaches, side approaches mostly not);
   ``outside`` = 1 when the fixed jaw's contact lies on the convex hull (bowl rims with the
   fixed jaw outside held, fixed jaw inside failed);
   ``clearance`` = gripper-object distance at the grasp / 10 mm, clipped (robustness to pose
   error).
6. **Diversity**: from the valid pool, greedy selection: the best-scored first, then each next
   one maximises (distance to the chosen set) × (0.5 + score), distance = contact-midpoint
   offset / 20 mm + approach-axis difference + half the closing-axis difference. A set is
   therefore *ordered by selection*, not by score: any prefix is itself spread out
   (``grasps_for(n=16)`` returns the first 16 of a 64-grasp file). Sort by ``scores`` if you
   want the best first.

**Execution profiles** (sampler version 2): each candidate is checked where the policy will
execute it. ``grasp_profiles.profile_for`` (the object's category; ``"user"`` for a bare mesh)
gives its along-jaw pinch position (``pinch_x_for``: balls 0.142, boxes 0.145 or nearer the
tips, others GRASP_X), its jaw opening (``open_angle``) and whether the profile's rules hold
(box top-edge rule, minimum pinch depth below the top for bottles and tools). Steps 3-4 place
the gripper at that ``pinch_x`` and opening; the check queues put profile-feasible candidates
first, and the selection (step 6) fills the set tier by tier, each tier diverse in itself:
feasible with ``EDGE_MARGIN_M`` to spare on the top-edge rule, feasible, the rest. Each pair
also gets the steepest downward approach about its contact axis (a flat object lying on the
table is held only from within a few degrees of vertical). ``GraspSet.pinch_x`` and
``opening`` store the checked values (``stator_poses`` uses them).

No feasible grasp: ``sample_grasps`` raises ``NoGraspFound`` (with the per-stage rejection
counts); fewer than ``n``: it returns those found and warns (``FewGraspsWarning``). The cache
records an empty result as an empty file, and ``grasps_for`` raises ``NoGraspFound`` from it
without sampling again.

Cache (``grasps_for``)
----------------------
Library objects load ``assets/grasps/<name>.npz`` (generated by ``python -m devigrasp.grasps
--all`` and committed). Each file holds the sampler version, a hash of the object recipe and
the parameters; a file whose key does not match the current recipe and sampler is stale: it is
ignored (with a warning) and the grasps are regenerated into ``cache_dir("grasps")``. User
objects are computed once into ``cache_dir("grasps")``, keyed by the file's content hash.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import io
import json
import math
import os
import sys
import tempfile
import time
import warnings
import xml.etree.ElementTree as ET
import zipfile
from collections import Counter
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pybullet
import trimesh

from devigrasp.sim import robot as R
from devigrasp.sim._pybullet import connect
from devigrasp.sim.paths import ASSETS_DIR, cache_dir
from devigrasp.sim import objects as O

SAMPLER_VERSION = 3
"""Bump when the sampler's output changes for the same inputs (invalidates every cache)."""
GRASPS_DIR = ASSETS_DIR / "grasps"
"""Shipped candidates of the library objects, one ``<name>.npz`` each."""
DEFAULT_N = 64
DEFAULT_SEED = 0
SCORE_WEIGHTS = {"antipodal": 0.35, "top": 0.30, "outside": 0.20, "clearance": 0.15}
"""Weights of the score terms (see the module docstring); they sum to 1."""
CLEARANCE_SCALE_M = 0.01
"""Gripper-object distance [m] at which the ``clearance`` score term saturates."""
OUTSIDE_TOL_M = 0.002
"""A contact within this distance [m] of the convex hull's surface is on the outside."""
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
        the execution profile's (``grasp_profiles.profile_for``) value the sampler checked the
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


# ------------------------------------------------------------------------------------- params


@dataclass(frozen=True)
class GraspParams:
    """Sampler settings (lengths [m], angles [rad]). Validated at construction."""

    friction: float = 0.5
    """Friction coefficient μ of the cone: normals within atan(μ) of the contact axis."""
    min_width: float = 0.002
    """Narrowest contact distance [m] (a 3 mm paper-cup wall passes)."""
    max_width: float = 0.07
    """Widest contact distance [m]: the Z1 pinches up to q ≈ −1.2 (≈ 97 mm at the tip);
    ``gripper_opening_for_width`` adds a 30 mm margin, so keep objects ≤ ~70 mm."""
    surface_points: int = 5000
    """Surface samples (each casts one ray)."""
    rotations: int = 12
    """Angles about the contact axis per contact pair and jaw assignment."""
    max_approach_up: float = 0.0
    """Largest upward component x·ẑ of the approach: 0 allows horizontal and downward only."""
    table_clearance: float = 0.003
    """Every gripper vertex stays at least this high above the resting plane z = 0 [m]."""
    jaw_clearance: float = 0.003
    """The fixed pad is backed off the fixed contact by this much for the collision check [m]."""
    margin: float = 0.001
    """Gripper-object distance [m] below which a pose collides."""
    pregrasp_distance: float = 0.05
    """The gripper must also be clear this far back along the approach [m]; 0 disables."""
    max_checks: int = 4000
    """Most PyBullet collision checks per object (the check dominates the cost)."""
    pool_factor: int = 4
    """Stop checking once ``pool_factor·n`` valid grasps are found; select ``n`` of them."""

    def __post_init__(self):
        problems = []
        if not 0.0 < self.friction <= 2.0:
            problems.append(f"friction {self.friction} not in (0, 2]")
        if not 0.0 < self.min_width < self.max_width:
            problems.append(f"need 0 < min_width < max_width, got {self.min_width}, {self.max_width}")
        max_open = R.RobotDescription.gripper_aperture(R.GRIPPER_USABLE_OPEN)
        if self.max_width > max_open:
            problems.append(f"max_width {self.max_width} exceeds the usable aperture {max_open:.3f} m")
        if self.surface_points < 10 or self.rotations < 1 or self.max_checks < 1 or self.pool_factor < 1:
            problems.append("surface_points >= 10, rotations >= 1, max_checks >= 1, pool_factor >= 1 required")
        if not -1.0 <= self.max_approach_up <= 1.0:
            problems.append(f"max_approach_up {self.max_approach_up} not in [-1, 1]")
        if min(self.table_clearance, self.margin, self.pregrasp_distance) < 0 or self.jaw_clearance <= self.margin:
            problems.append("clearances must be >= 0 and jaw_clearance > margin (else the contact itself collides)")
        if problems:
            raise GraspError("bad GraspParams: " + "; ".join(problems))

    @property
    def cone_half_angle(self) -> float:
        return math.atan(self.friction)


# ----------------------------------------------------------------------------- gripper model


def _origin(el: ET.Element | None) -> np.ndarray:
    T = np.eye(4)
    if el is None:
        return T
    xyz = [float(v) for v in el.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in el.get("rpy", "0 0 0").split()]
    T[:3, :3] = R.rpy_to_matrix(rpy)
    T[:3, 3] = xyz
    return T


def _matrix_to_rpy(Rm: np.ndarray) -> tuple[float, float, float]:
    pitch = math.asin(max(-1.0, min(1.0, -Rm[2, 0])))
    return math.atan2(Rm[2, 1], Rm[2, 2]), pitch, math.atan2(Rm[1, 0], Rm[0, 0])


def _fmt(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in v)


def _geometry_points(col: ET.Element) -> np.ndarray:
    """Points whose convex hull is a ``<collision>``'s shape, in its link frame."""
    geo = col.find("geometry")
    T = _origin(col.find("origin"))
    if geo.find("mesh") is not None:
        m = geo.find("mesh")
        scale = [float(s) for s in m.get("scale", "1 1 1").split()]
        pts = trimesh.load(m.get("filename"), force="mesh").vertices * scale
    elif geo.find("box") is not None:
        half = np.array([float(s) for s in geo.find("box").get("size").split()]) / 2
        pts = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    elif geo.find("cylinder") is not None:
        r, L = float(geo.find("cylinder").get("radius")), float(geo.find("cylinder").get("length"))
        a = np.linspace(0, 2 * math.pi, 48, endpoint=False)
        ring = np.column_stack([r * np.cos(a), r * np.sin(a)])
        pts = np.vstack([np.column_stack([ring, np.full(len(a), z)]) for z in (-L / 2, L / 2)])
    elif geo.find("sphere") is not None:
        pts = trimesh.creation.icosphere(2, float(geo.find("sphere").get("radius"))).vertices
    else:
        raise GraspError(f"unsupported collision geometry {ET.tostring(geo)[:80]!r} in the gripper")
    return pts @ T[:3, :3].T + T[:3, 3]


def _link_points(link: ET.Element) -> np.ndarray:
    return np.vstack([_geometry_points(c) for c in link.findall("collision")])


@dataclass(frozen=True)
class GripperModel:
    """The Z1 gripper as the collision check sees it (from the prepared robot URDF).

    ``urdf``: a gripper-only URDF whose root link is ``gripperStator`` (``link06`` fixed behind
    it, ``gripperMover`` on ``jointGripper``). ``stator_points`` (stator frame) and
    ``mover_points`` (mover frame) are the vertices of every collision hull, box and cylinder.
    """

    urdf: Path
    stator_points: np.ndarray
    mover_points: np.ndarray
    T_stator_pivot: np.ndarray
    pivot_axis: np.ndarray

    def points(self, q: np.ndarray) -> np.ndarray:
        """(B, P, 3) gripper points in the stator frame for ``jointGripper`` angles ``q`` (B,)."""
        q = np.atleast_1d(np.asarray(q, dtype=float))
        k = self.pivot_axis
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        s, c = np.sin(q)[:, None, None], np.cos(q)[:, None, None]
        Rq = np.eye(3) + s * K + (1 - c) * (K @ K)  # Rodrigues, (B, 3, 3)
        Rm = self.T_stator_pivot[:3, :3] @ Rq
        mover = np.einsum("bij,pj->bpi", Rm, self.mover_points) + self.T_stator_pivot[:3, 3]
        stator = np.broadcast_to(self.stator_points, (len(q),) + self.stator_points.shape)
        return np.concatenate([stator, mover], axis=1)

    def lowest(self, T_stator: np.ndarray, q: np.ndarray) -> np.ndarray:
        """(B,) lowest z [m] of the gripper's vertices for stator poses (B, 4, 4), angles (B,)."""
        q = np.asarray(q, dtype=float)
        r = T_stator[:, 2, :3]  # world z as a function of stator-frame coordinates
        k = self.pivot_axis
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        Rq = np.eye(3) + np.sin(q)[:, None, None] * K + (1 - np.cos(q))[:, None, None] * (K @ K)
        Rm = self.T_stator_pivot[:3, :3] @ Rq  # (B, 3, 3) mover frame -> stator frame
        v = np.einsum("bji,bj->bi", Rm, r)  # r^T Rm
        z_stator = (r @ self.stator_points.T).min(axis=1)
        z_mover = (v @ self.mover_points.T).min(axis=1) + r @ self.T_stator_pivot[:3, 3]
        return np.minimum(z_stator, z_mover) + T_stator[:, 2, 3]


@lru_cache(maxsize=2)
def gripper_model(robot_urdf: str | None = None) -> GripperModel:
    """Build (once per prepared URDF, cached on disk) the gripper-only model."""
    src = Path(robot_urdf) if robot_urdf else R.load_robot_description().urdf_path
    text = src.read_bytes()
    key = hashlib.sha256(text + b"gripper-v1").hexdigest()[:12]
    root = ET.fromstring(text)
    links = {link.get("name"): link for link in root.findall("link")}
    joints = {j.find("child").get("link"): j for j in root.findall("joint")}
    try:
        stator, mover, wrist = links[R.GRIPPER_STATOR_LINK], links[R.GRIPPER_MOVER_LINK], links[R.WRIST_LINK]
        j_stator, j_grip = joints[R.GRIPPER_STATOR_LINK], joints[R.GRIPPER_MOVER_LINK]
    except KeyError as exc:
        raise GraspError(f"{src} lacks the gripper link or joint {exc}") from exc
    if j_stator.find("parent").get("link") != R.WRIST_LINK or j_grip.get("name") != R.GRIPPER_JOINT:
        raise GraspError(f"{src}: unexpected gripper chain")
    T_wrist_stator = _origin(j_stator.find("origin"))
    T_stator_wrist = np.linalg.inv(T_wrist_stator)
    out = cache_dir("grasps", f"gripper-{key}") / "z1_gripper.urdf"
    if not out.is_file():
        new = ET.Element("robot", name="z1_gripper")
        for link in (stator, wrist, mover):
            el = ET.fromstring(ET.tostring(link))
            for vis in el.findall("visual"):
                el.remove(vis)
            new.append(el)
        fixed = ET.SubElement(new, "joint", name="wrist_behind_stator", type="fixed")
        ET.SubElement(fixed, "origin", xyz=_fmt(T_stator_wrist[:3, 3]), rpy=_fmt(_matrix_to_rpy(T_stator_wrist[:3, :3])))
        ET.SubElement(fixed, "parent", link=R.GRIPPER_STATOR_LINK)
        ET.SubElement(fixed, "child", link=R.WRIST_LINK)
        new.append(ET.fromstring(ET.tostring(j_grip)))
        tmp = out.with_suffix(f".{os.getpid()}.tmp")
        ET.ElementTree(new).write(tmp, encoding="utf-8", xml_declaration=True)
        os.replace(tmp, out)
    wrist_pts = _link_points(wrist) @ T_stator_wrist[:3, :3].T + T_stator_wrist[:3, 3]
    axis = np.array([float(v) for v in j_grip.find("axis").get("xyz").split()])
    return GripperModel(out, np.vstack([_link_points(stator), wrist_pts]), _link_points(mover),
                        _origin(j_grip.find("origin")), axis / np.linalg.norm(axis))


# ---------------------------------------------------------------------------- geometry input


@dataclass
class _Target:
    name: str
    mesh: trimesh.Trimesh
    spec: O.ObjectSpec | None


def _target(obj) -> _Target:
    if isinstance(obj, trimesh.Trimesh):
        mesh, name, spec = obj.copy(), "mesh", None
    else:
        spec = obj if isinstance(obj, O.ObjectSpec) else O.resolve_object(obj)
        mesh, name = O.object_mesh(spec), spec.name
    if len(mesh.faces) == 0:
        raise GraspError(f"object {name} has an empty mesh")
    if mesh.is_watertight and mesh.volume < 0:
        mesh.invert()
    return _Target(name, mesh, spec)


def _mesh_shape(client: int, mesh: trimesh.Trimesh, concave: bool) -> int:
    if concave:
        return pybullet.createCollisionShape(pybullet.GEOM_MESH, vertices=mesh.vertices.tolist(),
                                             indices=mesh.faces.ravel().tolist(),
                                             flags=pybullet.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=client)
    return pybullet.createCollisionShape(pybullet.GEOM_MESH, vertices=mesh.vertices.tolist(), physicsClientId=client)


def _static_body(client: int, shape: int) -> int:
    return pybullet.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape, physicsClientId=client)


# ------------------------------------------------------------------------------------ sampler


class _Rays:
    """Ray casting on the exact mesh, in its own client holding only that mesh (a static
    concave trimesh), so rays never hit the collision shapes of the check."""

    def __init__(self, mesh: trimesh.Trimesh):
        self.client = connect(pybullet.DIRECT)
        _static_body(self.client, _mesh_shape(self.client, mesh, concave=True))

    def cast(self, start: np.ndarray, end: np.ndarray) -> list:
        out = []
        for k in range(0, len(start), 8192):  # PyBullet caps a batch
            out += pybullet.rayTestBatch(start[k:k + 8192].tolist(), end[k:k + 8192].tolist(),
                                         physicsClientId=self.client)
        return out

    def close(self) -> None:
        pybullet.disconnect(physicsClientId=self.client)


def _antipodal_pairs(rays: _Rays, mesh: trimesh.Trimesh, p: GraspParams, rng: np.random.Generator, stats: Counter):
    """Contact pairs (p1, n1, p2, n2) with outward unit normals, from rays along −n."""
    pts, fi = trimesh.sample.sample_surface(mesh, p.surface_points, seed=rng)
    n1 = mesh.face_normals[fi]
    eps = 1e-4
    hits = rays.cast(pts - eps * n1, pts - (p.max_width + eps) * n1)
    stats["surface_points"] = len(pts)
    hit = np.array([h[0] >= 0 for h in hits])
    p2 = np.array([h[3] for h in hits], dtype=float)
    n2 = -np.array([h[4] for h in hits], dtype=float)  # PyBullet's normal faces the ray origin (inside)
    width = np.linalg.norm(p2 - pts, axis=1)
    ok = hit & (width >= p.min_width) & (width <= p.max_width)
    stats["rejected_width"] = int(len(pts) - ok.sum())
    axis = np.zeros_like(pts)
    axis[ok] = (p2[ok] - pts[ok]) / width[ok, None]
    cos_c = math.cos(p.cone_half_angle)
    c1 = np.einsum("ij,ij->i", -n1, axis)
    c2 = np.einsum("ij,ij->i", n2, axis)
    good = ok & (c1 >= cos_c) & (c2 >= cos_c)
    stats["rejected_friction"] = int(ok.sum() - good.sum())
    stats["antipodal_pairs"] = int(good.sum())
    return pts[good], n1[good], p2[good], n2[good], width[good], axis[good], np.minimum(c1, c2)[good]


def _perpendicular_basis(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ref = np.where(np.abs(z[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    e1 = np.cross(z, ref)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(z, e1)


def _hull_depth(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Depth [m] of points below the surface of the mesh's convex hull (≈ 0 on it)."""
    hull = mesh.convex_hull
    normals = hull.face_normals
    offsets = np.einsum("ij,ij->i", normals, hull.triangles[:, 0])
    return np.min(offsets[None, :] - points @ normals.T, axis=1)


class _Checker:
    """A private DIRECT client holding the gripper and the object's collision shape."""

    def __init__(self, target: _Target, model: GripperModel):
        self.client = connect(pybullet.DIRECT)
        c = self.client
        self.model = model
        self.gripper = pybullet.loadURDF(str(model.urdf), useFixedBase=True, physicsClientId=c)
        info = pybullet.getDynamicsInfo(self.gripper, -1, physicsClientId=c)
        self.link_T_inertial = (info[3], info[4])
        self.joint = next(j for j in range(pybullet.getNumJoints(self.gripper, physicsClientId=c))
                          if pybullet.getJointInfo(self.gripper, j, physicsClientId=c)[1].decode() == R.GRIPPER_JOINT)
        if target.spec is not None:
            self.obj = O.load_object(c, target.spec, (0.0, 0.0, 0.0), 0.0).body_id
        else:
            mesh = target.mesh
            convex = mesh.is_watertight and mesh.volume >= O.CONVEX_ENOUGH * mesh.convex_hull.volume
            self.obj = _static_body(c, _mesh_shape(c, mesh.convex_hull if convex else mesh, concave=not convex))

    def distances(self, T_stator: np.ndarray, q: float, cap: float) -> tuple[float, float]:
        """(smallest gripper-object distance, smallest distance away from the fixed pad's face)
        [m], each ``cap`` when farther than ``cap``. The fixed pad is meant to sit near its
        contact; everything else should stay clear (the second value scores robustness)."""
        c = self.client
        pos = T_stator[:3, 3].tolist()
        bp, bq = pybullet.multiplyTransforms(pos, _quat(T_stator[:3, :3]), *self.link_T_inertial)
        pybullet.resetBasePositionAndOrientation(self.gripper, bp, bq, physicsClientId=c)
        pybullet.resetJointState(self.gripper, self.joint, q, physicsClientId=c)
        pts = pybullet.getClosestPoints(self.gripper, self.obj, distance=cap, physicsClientId=c)
        if not pts:
            return cap, cap
        dist = np.array([pt[8] for pt in pts])
        onA = (np.array([pt[5] for pt in pts]) - T_stator[:3, 3]) @ T_stator[:3, :3]  # stator frame
        pad = ((onA[:, 0] > R.PAD_X_RANGE[0] - 0.003) & (onA[:, 0] < R.PAD_X_RANGE[1] + 0.003)
               & (np.abs(onA[:, 2] - R.FIXED_PAD_Z) < 0.003))
        return min(cap, float(dist.min())), min(cap, float(dist[~pad].min()) if (~pad).any() else cap)

    def close(self) -> None:
        pybullet.disconnect(physicsClientId=self.client)


def _quat(Rm: np.ndarray) -> list[float]:
    """(x, y, z, w) quaternion of a rotation matrix."""
    m = Rm
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.array(q)
    return (q / np.linalg.norm(q)).tolist()


EDGE_JITTER_M = 0.02
"""Random jitter [m] added to the material depth behind the pinch when ranking candidates."""


def _check_queues(rays: _Rays, poses: np.ndarray, idx: np.ndarray, rng: np.random.Generator):
    """Two orders in which to collision-check candidates ``idx``: (random, edge-first).

    Edge-first ranks candidates by how far the object's material reaches back from the pinch
    along the approach (−x), plus a random jitter of up to ``EDGE_JITTER_M``: the jaws must
    wrap around a free edge, and on thin-walled objects (cup and bowl rims, handles) only
    pinches near the edge survive. The check loop draws from whichever order has found more
    valid grasps so far, so compact objects keep an unbiased sample.
    """
    shuffled = idx[rng.permutation(len(idx))]
    if len(idx) == 0:
        return shuffled, shuffled
    o, x = poses[idx, :3, 3], poses[idx, :3, 0]
    reach = 0.15
    hits = rays.cast(o, o - reach * x)
    depth = np.array([h[2] * reach if h[0] >= 0 else reach for h in hits])
    ranked = idx[np.argsort(depth + rng.uniform(0.0, EDGE_JITTER_M, len(idx)), kind="stable")]
    return shuffled, ranked


EDGE_MARGIN_M = 0.005
"""[m] deeper than the top-edge rule's minimum a box pinch should sit to be in the first tier
(lab, 50 mm cube: 15-22 mm below the top 2/8, 20-27 mm 7/8; the rule's minimum is 20 mm)."""


def _profile_geometry(target: _Target, poses: np.ndarray, widths: np.ndarray, idx: np.ndarray):
    """(pinch_x, opening, feasible, margin), each (N,), of candidates under their profile.

    ``grasp_profiles.profile_for`` (the object's category; ``"user"`` for a bare mesh) gives
    the along-jaw pinch position the policy will use (``pinch_x_for``: boxes slide toward the
    palm by the top-edge rule, low pinches toward the tips), its jaw opening (``open_angle``)
    and whether the profile's rules (pinch depth, top edge, height) hold; ``margin`` [m]: how
    much deeper than the top-edge rule needs a feasible edge-rule pinch sits (inf for the
    other profiles). Only ``idx`` are
    evaluated; the others keep GRASP_X, the width rule's opening and feasible = False.
    """
    from devigrasp.grasps import profiles as GP

    n = len(poses)
    pinch_x = np.full(n, R.GRASP_X)
    opening = np.array([R.RobotDescription.gripper_opening_for_width(float(v)) for v in widths]) if n else np.zeros(0)
    feasible = np.zeros(n, dtype=bool)
    margin = np.full(n, np.inf)
    if target.spec is not None:
        category, size = target.spec, np.asarray(target.spec.size, dtype=float)
    else:
        lo, hi = target.mesh.bounds
        category = "user"
        size = np.array([2 * max(abs(lo[0]), abs(hi[0])), 2 * max(abs(lo[1]), abs(hi[1])), hi[2]])
    profiles: dict[float, Any] = {}
    for i in idx:
        wi = float(widths[i])
        if wi not in profiles:
            profiles[wi] = GP.profile_for(category, wi)
        prof = profiles[wi]
        pinch_x[i], feasible[i] = prof.pinch_x_for(poses[i], wi, size)
        opening[i] = prof.open_angle(wi)
        if feasible[i] and prof.edge_rule:  # how much deeper than the top-edge rule needs
            depth = GP.candidate_geometry(poses[i], size)[1]
            margin[i] = GP.max_top_x(wi, prof.fixed_jaw_clearance) + depth - pinch_x[i]
    return pinch_x, opening, feasible, margin


def _select_diverse(poses: np.ndarray, scores: np.ndarray, n: int) -> np.ndarray:
    """Indices of ``n`` spread-out, well-scored grasps, in selection order (see module doc)."""
    if len(poses) <= n and len(poses) <= 1:
        return np.arange(len(poses))
    feat = np.hstack([poses[:, :3, 3] / 0.02, poses[:, :3, 0], 0.5 * poses[:, :3, 2]])
    chosen = [int(np.argmax(scores))]
    dmin = np.linalg.norm(feat - feat[chosen[0]], axis=1)
    weight = 0.5 + scores
    for _ in range(min(n, len(poses)) - 1):
        gain = dmin * weight
        gain[chosen] = -1.0
        k = int(np.argmax(gain))
        chosen.append(k)
        dmin = np.minimum(dmin, np.linalg.norm(feat - feat[k], axis=1))
    return np.array(chosen)


def sample_grasps(obj, n: int = DEFAULT_N, seed: int = DEFAULT_SEED, params: GraspParams | None = None,
                  **overrides) -> GraspSet:
    """Sample ``n`` diverse antipodal grasps of ``obj`` in its object frame.

    ``obj``: an ``ObjectSpec``, a library name or a user file path, or a ``trimesh.Trimesh`` in
    the object frame (z up, resting on z = 0). ``params`` (default ``GraspParams()``) with any
    field overridden by keyword, e.g. ``sample_grasps(spec, 64, friction=0.4)``.

    Raises ``NoGraspFound`` if no candidate survives; warns ``FewGraspsWarning`` and returns
    fewer when fewer than ``n`` survive. Deterministic for a given ``seed``.
    """
    if n < 1:
        raise GraspError(f"n must be >= 1, got {n}")
    try:
        p = dataclasses.replace(params or GraspParams(), **overrides)
    except TypeError as exc:
        valid = ", ".join(f.name for f in dataclasses.fields(GraspParams))
        raise GraspError(f"{exc}; valid sampler settings: {valid}") from exc
    t0 = time.perf_counter()
    target = _target(obj)
    mesh = target.mesh
    rng = np.random.default_rng(seed)
    stats: Counter = Counter()
    model = gripper_model()
    checker, rays = _Checker(target, model), _Rays(mesh)
    try:
        p1, n1, p2, n2, width, axis, cos_worst = _antipodal_pairs(rays, mesh, p, rng, stats)
        outside1 = _hull_depth(mesh, p1) <= OUTSIDE_TOL_M if len(p1) else np.zeros(0, bool)
        outside2 = _hull_depth(mesh, p2) <= OUTSIDE_TOL_M if len(p2) else np.zeros(0, bool)
        # Candidates: pair × jaw assignment (+1: fixed jaw at p1) × rotation about the axis.
        K = p.rotations
        m = len(p1)
        sign = np.tile(np.repeat([1.0, -1.0], K), m)
        pair = np.repeat(np.arange(m), 2 * K)
        theta = (rng.uniform(0, 2 * math.pi, m)[pair] + np.tile(np.arange(K), 2 * m) * (2 * math.pi / K))
        z = axis[pair] * sign[:, None]
        e1, e2 = _perpendicular_basis(z) if len(z) else (z, z)
        x = np.cos(theta)[:, None] * e1 + np.sin(theta)[:, None] * e2
        # Plus, per pair and jaw assignment, the steepest downward approach about the contact
        # axis (−ẑ projected off it): a flat object on the table (a marker 20 mm tall) is held
        # only from within a few degrees of vertical, which 30° rotation steps rarely hit.
        if len(z):
            # −ẑ − (−ẑ·a) a = −ẑ + a_z a (perpendicular to the axis a)
            down = np.array([0.0, 0.0, -1.0]) + axis[:, 2:3] * axis
            norm = np.linalg.norm(down, axis=1)
            snap = np.flatnonzero(norm > 0.05)  # axis within ~87° of vertical: no unique "down"
            x_snap = np.repeat(down[snap] / norm[snap, None], 2, axis=0)
            pair = np.concatenate([pair, np.repeat(snap, 2)])
            sign = np.concatenate([sign, np.tile([1.0, -1.0], len(snap))])
            z = axis[pair] * sign[:, None]
            x = np.vstack([x, x_snap])  # −ẑ's projection is the same for both jaw assignments
        stats["candidates"] = len(x)
        up_ok = x[:, 2] <= p.max_approach_up + 1e-12
        stats["rejected_from_below"] = int((~up_ok).sum())
        idx = np.flatnonzero(up_ok)
        poses = np.zeros((len(x), 4, 4))
        poses[:, :3, 0], poses[:, :3, 2] = x, z
        poses[:, :3, 1] = np.cross(z, x)
        poses[:, :3, 3] = ((p1 + p2) / 2)[pair]
        poses[:, 3, 3] = 1.0
        w = width[pair]
        # The execution profile (grasp_profiles) of each candidate: where along the jaws the
        # policy will put the pinch, how far it opens, and whether the profile's rules hold.
        pinch_x, q_open, feasible, edge_margin = _profile_geometry(target, poses, w, idx)
        stats["profile_feasible"] = int(feasible[idx].sum())
        # The checked pose: fixed pad backed off jaw_clearance along −z.
        T_check = stator_pose(poses, w, pinch_x) if len(poses) else poses
        if len(poses):
            T_check[:, :3, 3] -= p.jaw_clearance * z
        # Table clearance, exact on the gripper's hull vertices, vectorised.
        table_ok = np.zeros(len(x), dtype=bool)
        for start in range(0, len(idx), 1024):
            chunk = idx[start:start + 1024]
            table_ok[chunk] = model.lowest(T_check[chunk], q_open[chunk]) >= p.table_clearance
        stats["rejected_table"] = int(len(idx) - table_ok[idx].sum())
        queues = [np.concatenate([q[feasible[q]], q[~feasible[q]]])  # profile-feasible first
                  for q in _check_queues(rays, poses, idx[table_ok[idx]], rng)]
        stats["profile_feasible_table_ok"] = int(feasible[idx[table_ok[idx]]].sum())
        # Collision checks: draw from whichever queue (random / edge-first) has succeeded more.
        pool = p.pool_factor * n
        valid, clear = [], []
        checks, seen = 0, np.zeros(len(x), dtype=bool)
        head, tries, wins = [0, 0], [0, 0], [0, 0]
        while checks < p.max_checks and len(valid) < pool:
            for arm in (0, 1):
                while head[arm] < len(queues[arm]) and seen[queues[arm][head[arm]]]:
                    head[arm] += 1
            live = [arm for arm in (0, 1) if head[arm] < len(queues[arm])]
            if not live:
                break
            rate = [(wins[a] + 1) / (tries[a] + 2) for a in (0, 1)]
            arm = max(live, key=lambda a: (rate[a], a == checks % 2))
            i = queues[arm][head[arm]]
            seen[i] = True
            tries[arm] += 1
            checks += 1
            d, d_clear = checker.distances(T_check[i], q_open[i], CLEARANCE_SCALE_M)
            if d < p.margin:
                stats["rejected_collision"] += 1
                continue
            if p.pregrasp_distance > 0:
                T_pre = T_check[i].copy()
                T_pre[:3, 3] -= p.pregrasp_distance * x[i]
                if checker.distances(T_pre, q_open[i], p.margin)[0] < p.margin:
                    stats["rejected_pregrasp"] += 1
                    continue
            wins[arm] += 1
            valid.append(i)
            clear.append(d_clear)
        stats["checks_random"], stats["checks_edge_first"] = tries
        stats["collision_checks"] = checks
        stats["valid"] = len(valid)
        stats["valid_profile_feasible"] = int(feasible[valid].sum()) if valid else 0
    finally:
        checker.close()
        rays.close()
    stats["seconds"] = round(time.perf_counter() - t0, 3)
    if not valid:
        raise NoGraspFound(f"no feasible grasp for {target.name}: {dict(stats)} (object too wide for the "
                           f"{p.max_width * 1000:.0f} mm aperture, no antipodal pair, or no collision-free "
                           f"approach from above)", stats)
    valid = np.array(valid)
    ang = np.arccos(np.clip(cos_worst[pair[valid]], -1, 1))
    fixed_out = np.where(sign[valid] > 0, outside1[pair[valid]], outside2[pair[valid]])
    terms = {
        "antipodal": np.clip(1 - ang / p.cone_half_angle, 0, 1),
        "top": np.clip(-x[valid, 2], 0, 1),
        "outside": fixed_out.astype(float),
        "clearance": np.clip(np.array(clear) / CLEARANCE_SCALE_M, 0, 1),
    }
    scores = sum(SCORE_WEIGHTS[k] * v for k, v in terms.items())
    # Tiers, each diverse within itself, filled in order until n: profile-feasible with
    # EDGE_MARGIN_M to spare on the top-edge rule, feasible, the rest (the policy ranks a
    # profile's infeasible candidates last anyway; it picks by score, so a set without the
    # marginal ones when enough clear ones exist is what steers it).
    tiers = [np.flatnonzero(feasible[valid] & (edge_margin[valid] >= EDGE_MARGIN_M)),
             np.flatnonzero(feasible[valid] & (edge_margin[valid] < EDGE_MARGIN_M)),
             np.flatnonzero(~feasible[valid])]
    order = np.zeros(0, dtype=int)
    for tier in tiers:
        if len(order) < n and len(tier):
            order = np.concatenate([order, tier[_select_diverse(poses[valid[tier]], scores[tier], n - len(order))]])
    chosen = valid[order]
    if len(chosen) < n:
        warnings.warn(f"{target.name}: only {len(chosen)} of {n} grasps found ({dict(stats)})", FewGraspsWarning,
                      stacklevel=2)
    run = {"sampler_version": SAMPLER_VERSION, "seed": int(seed), "n": int(n), "settings": dataclasses.asdict(p)}
    if target.spec is not None:
        run["object_key"] = object_key(target.spec)
        run["key"] = cache_key(target.spec, seed, p)
    return GraspSet.from_arrays(poses[chosen], w[chosen], np.round(scores[order], 6), target.name, run,
                                "object", dict(stats), pinch_x[chosen], q_open[chosen])


# -------------------------------------------------------------------------------------- cache


def object_key(spec: O.ObjectSpec) -> str:
    """Hash of what the object's geometry is made from (recipe or file content, not location)."""
    recipe = {k: v for k, v in spec.recipe.items() if k not in ("path", "color")}
    blob = json.dumps({"objects_format": O.FORMAT_VERSION, "name": spec.name, "recipe": recipe}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def cache_key(spec: O.ObjectSpec, seed: int = DEFAULT_SEED, params: GraspParams | None = None) -> str:
    """Key of a cached grasp file: object, sampler version, gripper geometry, seed and settings."""
    blob = json.dumps({"object": object_key(spec), "sampler": SAMPLER_VERSION, "robot": R.GRIPPER_COLLISION_VERSION,
                       "seed": int(seed), "settings": dataclasses.asdict(params or GraspParams())}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def shipped_path(spec: O.ObjectSpec) -> Path:
    return GRASPS_DIR / f"{spec.name}.npz"


def _usable(path: Path, key: str, n: int) -> GraspSet | None:
    """The file's set if it matches ``key`` and was asked for at least ``n`` grasps."""
    if not path.is_file():
        return None
    try:
        gs = GraspSet.from_npz(path)
    except GraspError as exc:
        warnings.warn(f"ignoring unreadable grasp file: {exc}", stacklevel=3)
        return None
    if gs.params.get("key") != key or gs.params.get("n", 0) < n:
        return None
    return gs


def grasps_for(obj, n: int = DEFAULT_N, *, seed: int = DEFAULT_SEED, params: GraspParams | None = None,
               regenerate: bool = False) -> GraspSet:
    """Cached grasp candidates of an object (``ObjectSpec``, library name or user file path).

    Library objects read ``assets/grasps/<name>.npz`` when it matches the current recipe,
    sampler and settings; otherwise (stale with a warning, missing, other settings, or more
    grasps asked for than it holds) they are sampled once into ``cache_dir("grasps")``, as are
    user objects (keyed by content hash). Returns the first ``n`` (see "Diversity").
    """
    spec = obj if isinstance(obj, O.ObjectSpec) else O.resolve_object(obj)
    key = cache_key(spec, seed, params)
    if not regenerate and spec.source_path is None:
        shipped = shipped_path(spec)
        gs = _usable(shipped, key, n)
        if gs is not None:
            return _nonempty(gs)[:n]
        if shipped.is_file() and params is None and seed == DEFAULT_SEED:
            try:
                old = GraspSet.from_npz(shipped)
            except GraspError:
                old = None
            if old is not None and old.params.get("key") != key:
                warnings.warn(f"shipped grasps {shipped} are stale (object recipe or sampler changed); "
                              f"regenerating into {cache_dir('grasps')}; refresh them with "
                              f"`python -m devigrasp.grasps --all`", stacklevel=2)
    path = cache_dir("grasps") / f"{spec.name}-{key[:16]}.npz"
    if not regenerate:
        gs = _usable(path, key, n)
        if gs is not None:
            return _nonempty(gs)[:n]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FewGraspsWarning)
            gs = sample_grasps(spec, n=n, seed=seed, params=params)
    except NoGraspFound as exc:
        _empty_set(spec, n, seed, params or GraspParams(), exc.stats).to_npz(path)  # do not retry every call
        raise
    gs.to_npz(path)
    return gs


def _empty_set(spec: O.ObjectSpec, n: int, seed: int, p: GraspParams, stats) -> GraspSet:
    """The record of a run that found nothing (so the cache remembers it)."""
    run = {"sampler_version": SAMPLER_VERSION, "seed": int(seed), "n": int(n), "settings": dataclasses.asdict(p),
           "object_key": object_key(spec), "key": cache_key(spec, seed, p)}
    return GraspSet.from_arrays(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0), spec.name, run, "object", stats)


def _nonempty(gs: GraspSet) -> GraspSet:
    if len(gs) == 0:
        raise NoGraspFound(f"no feasible grasp for {gs.object_name} (cached result: {dict(gs.stats)})", gs.stats)
    return gs


# ---------------------------------------------------------------------------------------- CLI


def plot_grasps(gs: GraspSet, mesh: trimesh.Trimesh, path: os.PathLike, axis_length: float = 0.04) -> Path:
    """PNG of the mesh with each grasp's approach axis (coloured by score) and its contacts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    fig = plt.figure(figsize=(6, 6), dpi=100)
    ax = fig.add_subplot(projection="3d")
    ax.add_collection3d(Poly3DCollection(mesh.triangles, facecolor=(0.7, 0.7, 0.75, 0.25), edgecolor=(0.5, 0.5, 0.5, 0.08),
                                         linewidths=0.2))
    cmap = plt.get_cmap("viridis")
    o = gs.poses[:, :3, 3]
    segs = np.stack([o - axis_length * gs.approach, o], axis=1)
    ax.add_collection3d(Line3DCollection(segs, colors=cmap(gs.scores), linewidths=1.2))
    fixed, moving = gs.contacts()
    ax.scatter(*fixed.T, s=6, c="k", depthshade=False, label="fixed jaw")
    ax.scatter(*moving.T, s=6, c="r", depthshade=False, label="moving jaw")
    lo = np.minimum(mesh.bounds[0], segs.reshape(-1, 3).min(0))
    hi = np.maximum(mesh.bounds[1], segs.reshape(-1, 3).max(0))
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(c[0] - r, c[0] + r), ax.set_ylim(c[1] - r, c[1] + r), ax.set_zlim(max(0, c[2] - r) - 0.005, c[2] + r)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    ax.set_title(f"{gs.object_name}: {len(gs)} grasps (approach axes, colour = score)", fontsize=9)
    ax.legend(loc="upper left", fontsize=7)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


@dataclass(frozen=True)
class CliArgs:
    """``python -m devigrasp.grasps`` arguments."""

    objects: tuple[str, ...]
    """Library names or user file paths (``--all``: every library object)."""
    n: int = DEFAULT_N
    seed: int = DEFAULT_SEED
    out: Path | None = None
    """Output folder; default: ``assets/grasps`` for library objects, the cache for user files."""
    plot: Path | None = None
    progress: bool = True


def parse_args(argv: Sequence[str] | None = None) -> CliArgs:
    ap = argparse.ArgumentParser(prog="python -m devigrasp.grasps",
                                 description="Sample and cache antipodal grasp candidates for the Z1 gripper.")
    which = ap.add_mutually_exclusive_group(required=True)
    which.add_argument("--all", action="store_true", help="every library object (seen and unseen)")
    which.add_argument("--object", action="append", metavar="NAME", help="a library name or a .urdf/.obj/.stl path "
                                                                           "(repeatable)")
    ap.add_argument("--n", type=int, default=DEFAULT_N, help="grasps per object (default %(default)s)")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--out", type=Path, help="output folder (default: assets/grasps for library objects)")
    ap.add_argument("--plot", type=Path, metavar="DIR", help="write DIR/<name>.png per object")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)
    objects = tuple(s.name for s in O.object_library()) if a.all else tuple(a.object)
    return CliArgs(objects, a.n, a.seed, a.out, a.plot, not a.no_progress)


def main_args(args: CliArgs) -> int:
    from tqdm import tqdm

    rows, t_all = [], time.perf_counter()
    bar = tqdm(args.objects, desc="grasps", unit="obj", disable=not args.progress, file=sys.stderr)
    for name in bar:
        bar.set_postfix_str(Path(name).name)
        spec = O.resolve_object(name)
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", FewGraspsWarning)
                gs = sample_grasps(spec, n=args.n, seed=args.seed)
        except NoGraspFound as exc:  # recorded as an empty set, so grasps_for does not retry
            gs = _empty_set(spec, args.n, args.seed, GraspParams(), exc.stats)
        folder = args.out or (GRASPS_DIR if spec.source_path is None else None)
        if folder is None:
            path = cache_dir("grasps") / f"{spec.name}-{gs.params['key'][:16]}.npz"
        else:
            path = Path(folder) / f"{spec.name}.npz"
        gs.to_npz(path)
        if args.plot and len(gs):
            plot_grasps(gs, O.object_mesh(spec), Path(args.plot) / f"{spec.name}.png")
        rows.append((spec.name, spec.category, len(gs), time.perf_counter() - t0, str(path)))
    total = time.perf_counter() - t_all
    print(f"{'object':<24} {'category':<8} {'grasps':>6} {'s':>6}  file")
    for name, cat, count, secs, where in rows:
        print(f"{name:<24} {cat:<8} {count:>6} {secs:>6.2f}  {where}")
    cats = Counter()
    for _, cat, count, _, _ in rows:
        cats[cat] += count
    print("per category: " + ", ".join(f"{c} {k}" for c, k in sorted(cats.items())))
    short = [r[0] for r in rows if r[2] < args.n]
    print(f"{len(rows)} objects in {total:.1f} s; fewer than {args.n}: {', '.join(short) if short else 'none'}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return main_args(parse_args(argv))

