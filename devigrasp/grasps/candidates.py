"""Offline antipodal grasp candidates for the Z1's one-moving-jaw gripper, cached per object.

The pinch-frame conventions and ``GraspSet`` are in ``grasp_set``; the gripper model of the
collision checks in ``gripper``; ``python -m devigrasp.grasps`` in ``cli``.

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
execute it. ``profiles.profile_for`` (the object's category; ``"user"`` for a bare mesh)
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
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
import warnings
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pybullet
import trimesh

from devigrasp.sim import robot as R
from devigrasp.sim._pybullet import connect
from devigrasp.sim.paths import ASSETS_DIR
from devigrasp.sim import objects as O

from .grasp_set import FewGraspsWarning, GraspError, GraspSet, NoGraspFound, stator_pose
from .gripper import GripperModel, gripper_model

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

    ``profiles.profile_for`` (the object's category; ``"user"`` for a bare mesh) gives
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
        # The execution profile (profiles) of each candidate: where along the jaws the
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
