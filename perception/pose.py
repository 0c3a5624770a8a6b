"""Pose of a known rigid object resting on a plane, from segmented depth (DESIGN §10).

A robot that knows *which* object it looks at (its mesh) can do better than the centre of
the visible surface: :func:`estimate_pose` fits the model's silhouette to the target masks
of one or several calibrated views, uses the depth where it agrees with the model, and lets
a support plane (the table top seen around the object) fix the height, roll and pitch. What
is left to fit is ``(x, y, yaw)`` of an upright object.

The fit works on pixel *rays*, each a hinge constraint on the model placed at the candidate
pose:

- a target pixel's ray must pass through the model (*coverage*);
- a pixel that shows the background behind the object must miss it (*free space*); a pixel
  with no depth (removed by dropout or occlusion) or with something nearer than the object
  (the robot's own jaws) says nothing, so a removed rectangle of the silhouette or an
  occluder in front does not pull the fit;
- a target pixel's depth point must lie on the model's surface, used only when the view's
  depth agrees with the silhouette fit (at 30 % depth noise it does not, and is ignored).

How far a ray misses the model is read from a 2-D distance field of the model's footprint
at a few heights (the object is upright), so every residual is in metres and smooth in the
pose; :func:`scipy.optimize.least_squares` solves it from a few starting yaws (fewer for a
symmetric model, one for a model free about the vertical).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from . import _validate as _v
from .errors import InvalidInputError, InvalidTypeError, PerceptionError
from .frame import MAX_VALID_DEPTH, CameraFrame

__all__ = [
    "SYMMETRIES",
    "ObjectModel",
    "PoseError",
    "PoseMeasurement",
    "SupportPlane",
    "estimate_pose",
    "estimate_support",
    "pose_error",
    "symmetry_period",
]

SYMMETRIES = ("none", "180", "90", "free")
"""Rotational symmetry of a model about its vertical axis: none, a half turn, a quarter
turn, or any angle (balls, bowls, round cups and bottles)."""


class PoseError(PerceptionError, ValueError):
    """A model or pose problem that is not a bad argument type (e.g. a mesh with no faces)."""


def symmetry_period(symmetry: str) -> float:
    """Yaw period [rad] of a symmetry: 2π, π, π/2, or 0 for ``"free"``."""
    if symmetry not in SYMMETRIES:
        raise InvalidInputError(f"unknown symmetry {symmetry!r}; valid: {', '.join(SYMMETRIES)}")
    return {"none": 2 * math.pi, "180": math.pi, "90": math.pi / 2, "free": 0.0}[symmetry]


def pose_error(T_est, T_true, symmetry: str = "none") -> tuple[float, float]:
    """(position error [mm], yaw error [deg] modulo the model's symmetry) between two 4×4
    object poses. The yaw error of a ``"free"`` model is 0."""
    T_est = np.asarray(T_est, float)
    T_true = np.asarray(T_true, float)
    if T_est.shape != (4, 4) or T_true.shape != (4, 4):
        raise InvalidInputError(f"poses must be 4x4, got {T_est.shape} and {T_true.shape}")
    d = 1e3 * float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    period = symmetry_period(symmetry)
    if period == 0.0:
        return d, 0.0
    yaw_e = math.atan2(T_est[1, 0], T_est[0, 0])
    yaw_t = math.atan2(T_true[1, 0], T_true[0, 0])
    e = (yaw_e - yaw_t + 0.5 * period) % period - 0.5 * period
    return d, abs(math.degrees(e))


# ------------------------------------------------------------------------------------ model

_CELL = 0.0015
"""[m] grid cell of the footprint distance fields (a 96×54 view's pixel is ≥ 4 mm at 0.3 m)."""
_SLICES = 14
"""Horizontal cross-sections of the model; the top one sits at its full height."""


def _rasterize_section(vertices, faces, h: float, x0: float, y0: float, shape) -> np.ndarray:
    """Filled outer outline (uint8 0/1) of the model's cross-section at height ``h``."""
    import cv2

    tri = vertices[faces]  # (F, 3, 3)
    z = tri[:, :, 2] - h
    above = z > 0
    n_above = above.sum(axis=1)
    cut = (n_above > 0) & (n_above < 3)
    img = np.zeros(shape, np.uint8)
    if not cut.any():
        return img
    t, zc = tri[cut], z[cut]
    pts = []
    for a, b in ((0, 1), (1, 2), (2, 0)):
        za, zb = zc[:, a], zc[:, b]
        crosses = (za > 0) != (zb > 0)
        s = np.where(crosses, za / np.where(crosses, za - zb, 1.0), np.nan)
        p = t[:, a, :2] + s[:, None] * (t[:, b, :2] - t[:, a, :2])
        pts.append(p)
    pts = np.stack(pts, axis=1)  # (F', 3, 2): two of three are finite per triangle
    segs = []
    for row in pts:
        ok = np.isfinite(row[:, 0])
        if ok.sum() == 2:
            segs.append(row[ok])
    if not segs:
        return img
    segs = np.asarray(segs)
    px = np.round(((segs - [x0, y0]) / _CELL) * 16).astype(np.int32)  # 4-bit sub-pixel
    for a, b in px:
        cv2.line(img, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), 1, 1, cv2.LINE_8, 4)
    contours, _ = cv2.findContours(img, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(img, contours, -1, 1, thickness=cv2.FILLED)
    return img


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """A known rigid object: its surface in the object frame (z up, z = 0 the resting face)
    and its symmetry about the vertical.

    Build it with :meth:`from_mesh` (vertices and triangles) or :meth:`from_pieces` (convex
    pieces, e.g. a collision decomposition). Construction precomputes the footprint's
    signed distance at ``_SLICES`` heights (a few ms for a library object).

    Attributes:
        vertices: (V, 3) float64 [m]; faces: (F, 3) int64.
        symmetry: one of :data:`SYMMETRIES` (``"auto"`` at construction: detected from the
            cross-sections).
        name: for messages.
        size: (3,) bounding-box extent [m]; height: size[2]; radius: largest horizontal
            distance of a vertex from the vertical axis [m].
    """

    vertices: np.ndarray
    faces: np.ndarray
    symmetry: str = "auto"
    name: str = ""
    size: np.ndarray = field(init=False, repr=False)
    height: float = field(init=False, repr=False)
    radius: float = field(init=False, repr=False)
    _grid: np.ndarray = field(init=False, repr=False)
    _flat: tuple = field(init=False, repr=False)
    _heights: np.ndarray = field(init=False, repr=False)
    _origin: np.ndarray = field(init=False, repr=False)
    _samples: np.ndarray = field(init=False, repr=False)
    _surface: np.ndarray = field(init=False, repr=False)
    _tree: object = field(init=False, repr=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        V = np.asarray(self.vertices)
        F = np.asarray(self.faces)
        if V.dtype.kind not in "fiu" or V.ndim != 2 or V.shape[1] != 3 or V.shape[0] < 4:
            raise InvalidInputError(f"model vertices must be an (V, 3) real array with V >= 4, got shape {V.shape}")
        if F.ndim != 2 or F.shape[1] != 3 or F.shape[0] < 4 or F.dtype.kind not in "iu":
            raise PoseError(
                f"model {self.name!r} needs at least 4 triangular faces as an (F, 3) integer array, got shape {F.shape}")
        V = V.astype(np.float64)
        if not np.isfinite(V).all():
            raise InvalidInputError(f"model {self.name!r} has non-finite vertices")
        if F.min() < 0 or F.max() >= len(V):
            raise InvalidInputError(f"model {self.name!r} faces index vertices outside 0..{len(V) - 1}")
        lo, hi = V.min(axis=0), V.max(axis=0)
        size = hi - lo
        if size.min() <= 1e-4 or size.max() > 5.0:
            raise InvalidInputError(f"model {self.name!r} extent {size.tolist()} m must be within (0.1 mm, 5 m)")
        if abs(lo[2]) > 1e-3 * max(1.0, size[2]) and lo[2] != 0:
            # the object frame rests on z = 0; a mesh elsewhere is moved down to it
            V = V - [0.0, 0.0, lo[2]]
            lo, hi = V.min(axis=0), V.max(axis=0)
        set_(self, "vertices", V)
        set_(self, "faces", F.astype(np.int64))
        set_(self, "size", size)
        set_(self, "height", float(hi[2]))
        set_(self, "radius", float(np.max(np.hypot(V[:, 0], V[:, 1]))))
        margin = 0.03
        x0, y0 = lo[0] - margin, lo[1] - margin
        nx = int(math.ceil((size[0] + 2 * margin) / _CELL)) + 1
        ny = int(math.ceil((size[1] + 2 * margin) / _CELL)) + 1
        H = float(hi[2])
        heights = np.linspace(min(5e-4, 0.05 * H), H - min(5e-4, 0.05 * H), _SLICES)
        import cv2

        grid = np.empty((_SLICES, ny, nx, 3), np.float32)
        filled = []
        for k, h in enumerate(heights):
            occ = _rasterize_section(V, self.faces, float(h), x0, y0, (ny, nx))
            filled.append(occ)
            inside = cv2.distanceTransform(occ, cv2.DIST_L2, 5)
            outside = cv2.distanceTransform(1 - occ, cv2.DIST_L2, 5)
            sdf = np.where(occ > 0, -(inside - 0.5), outside - 0.5) * _CELL
            gy, gx = np.gradient(sdf, _CELL)
            grid[k, :, :, 0] = sdf
            grid[k, :, :, 1] = gx
            grid[k, :, :, 2] = gy
        if not any(o.any() for o in filled):
            raise PoseError(f"model {self.name!r} has no closed cross-section: is it a surface mesh with faces?")
        set_(self, "_grid", grid)
        set_(self, "_flat", tuple(np.ascontiguousarray(grid[..., j]).reshape(-1).astype(np.float64) for j in range(3)))
        set_(self, "_heights", heights)
        set_(self, "_origin", np.array([x0, y0]))
        surface = _sample_surface(V, self.faces, spacing=0.002)
        rng = np.random.default_rng(0)
        set_(self, "_samples", surface[rng.choice(len(surface), size=min(len(surface), 400), replace=False)])
        from scipy.spatial import cKDTree

        set_(self, "_surface", surface)
        set_(self, "_tree", cKDTree(surface))
        sym = self.symmetry
        if sym == "auto":
            sym = _detect_symmetry(filled, x0, y0)
        elif sym not in SYMMETRIES:
            raise InvalidInputError(f"unknown symmetry {sym!r}; valid: auto, {', '.join(SYMMETRIES)}")
        set_(self, "symmetry", sym)

    @classmethod
    def from_mesh(cls, vertices, faces, symmetry: str = "auto", name: str = "") -> "ObjectModel":
        """A model from a triangle mesh in the object frame (a trimesh's ``vertices, faces``)."""
        try:
            V, F = np.asarray(vertices), np.asarray(faces)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"model {name!r}: vertices and faces must be (N, 3) arrays: {exc}") from None
        return cls(V, F, symmetry=symmetry, name=name)

    @classmethod
    def from_pieces(cls, pieces: Sequence, symmetry: str = "auto", name: str = "") -> "ObjectModel":
        """A model from convex pieces, each an (N, 3) point set in the object frame (hulled)."""
        from scipy.spatial import ConvexHull

        from scipy.spatial import QhullError

        Vs, Fs, n = [], [], 0
        for i, p in enumerate(pieces):
            try:
                p = np.asarray(p, float)
            except (TypeError, ValueError) as exc:
                raise InvalidInputError(f"piece {i} must be an (N >= 4, 3) real point array: {exc}") from None
            if p.ndim != 2 or p.shape[1] != 3 or len(p) < 4:
                raise InvalidInputError(f"piece {i} must be an (N >= 4, 3) point array, got shape {p.shape}")
            if not np.isfinite(p).all():
                raise InvalidInputError(f"piece {i} has non-finite points")
            try:
                hull = ConvexHull(p)
            except QhullError as exc:
                raise PoseError(f"piece {i} has no volume (coplanar or repeated points): {str(exc).splitlines()[0]}") from None
            Vs.append(p)
            Fs.append(hull.simplices + n)
            n += len(p)
        if not Vs:
            raise PoseError("from_pieces needs at least one convex piece")
        return cls(np.vstack(Vs), np.vstack(Fs), symmetry=symmetry, name=name)

    @property
    def period(self) -> float:
        """Yaw period [rad] of the symmetry (0 for ``"free"``)."""
        return symmetry_period(self.symmetry)

    def footprint_distance(self, xy, h) -> np.ndarray:
        """Signed horizontal distance [m] of object-frame points ``xy`` (N, 2) at heights
        ``h`` (N,) to the model's cross-section there (negative inside)."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        h = np.asarray(h, float).reshape(-1)
        k = np.clip(np.searchsorted(self._heights, h), 0, len(self._heights) - 1)
        return self._lookup(xy, k)[:, 0]

    def _lookup(self, q: np.ndarray, k: np.ndarray, grad: bool = True) -> np.ndarray:
        """(N, 3) [sdf, d/dx, d/dy] (``grad``) or (N, 1) [sdf] at object-frame points q (N, 2)
        in slices k (N,), bilinear; outside the grid, the edge value plus the distance to it."""
        S, ny, nx, _ = self._grid.shape
        fx = (q[:, 0] - self._origin[0]) * (1.0 / _CELL)
        fy = (q[:, 1] - self._origin[1]) * (1.0 / _CELL)
        cx = np.minimum(np.maximum(fx, 0.0), nx - 1.001)
        cy = np.minimum(np.maximum(fy, 0.0), ny - 1.001)
        ix = cx.astype(np.int64)
        iy = cy.astype(np.int64)
        tx = cx - ix
        ty = cy - iy
        base = (k * ny + iy) * nx + ix
        w00 = (1 - tx) * (1 - ty)
        w01 = tx * (1 - ty)
        w10 = (1 - tx) * ty
        w11 = tx * ty
        idx = (base, base + 1, base + nx, base + nx + 1)
        chans = self._flat if grad else self._flat[:1]
        out = np.empty((len(q), len(chans)))
        for j, ch in enumerate(chans):
            out[:, j] = (w00 * ch.take(idx[0]) + w01 * ch.take(idx[1]) + w10 * ch.take(idx[2])
                         + w11 * ch.take(idx[3]))
        ex, ey = fx - cx, fy - cy
        if ex.any() or ey.any():
            out[:, 0] += np.hypot(ex, ey) * _CELL
        return out


def _sample_surface(V: np.ndarray, F: np.ndarray, spacing: float) -> np.ndarray:
    """Points on the triangles, about one per ``spacing``² of area (deterministic), plus the
    vertices."""
    tri = V[F]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    n = int(min(60000, max(200, area.sum() / spacing**2)))
    rng = np.random.default_rng(0)
    idx = rng.choice(len(F), size=n, p=area / area.sum()) if area.sum() > 0 else np.zeros(0, int)
    a, b = rng.random((2, n))
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    t = tri[idx]
    pts = t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])
    return np.vstack([pts, V])


def _detect_symmetry(filled: list, x0: float, y0: float) -> str:
    """The largest symmetry about the object's vertical axis that its shape keeps at a
    camera's resolution: after the turn, the footprint (all cross-sections together) lies
    within 3 mm of itself and under 3 % of the solid more than 3 mm outside it (a mug's
    handle breaks it, a box's corners do for less than 90°, a pen's clip does not)."""
    import cv2

    cx, cy = -x0 / _CELL, -y0 / _CELL
    layers = [occ for occ in filled if occ.any()]
    union = np.maximum.reduce(layers)
    outside = [cv2.distanceTransform(1 - occ, cv2.DIST_L2, 5) for occ in layers]
    union_out = cv2.distanceTransform(1 - union, cv2.DIST_L2, 5)
    total = sum(int(occ.sum()) for occ in layers)
    tol = 0.003 / _CELL

    def keeps(angle_deg: float) -> bool:
        M = cv2.getRotationMatrix2D((cx, cy), angle_deg, 1.0)
        rot = cv2.warpAffine(union, M, union.shape[::-1], flags=cv2.INTER_NEAREST)
        if rot.sum() < 0.9 * union.sum() or float(union_out[rot > 0].max(initial=0.0)) > tol:
            return False
        stray = 0
        for occ, dist in zip(layers, outside):
            r = cv2.warpAffine(occ, M, occ.shape[::-1], flags=cv2.INTER_NEAREST)
            stray += int(np.count_nonzero(dist[r > 0] > tol))
        return stray < 0.03 * total

    if keeps(37.0) and keeps(71.0):
        return "free"
    if keeps(90.0):
        return "90"
    if keeps(180.0):
        return "180"
    return "none"


# ----------------------------------------------------------------------------- support plane


@dataclass(frozen=True)
class SupportPlane:
    """The horizontal surface an object rests on: world height [m] of its top, and the
    spread [m] of the readings it came from (its std as an uncertainty)."""

    height: float
    spread: float = 0.002
    n_points: int = 0

    def __post_init__(self) -> None:
        _v.real("height", self.height)
        _v.real("spread", self.spread, lo=0.0)


def _valid_depth(depth: np.ndarray) -> np.ndarray:
    return np.isfinite(depth) & (depth > 0.0) & (depth <= MAX_VALID_DEPTH)


def _rays(frame: CameraFrame, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N, 3) world directions of pixel centres (u, v), scaled so that camera z = 1."""
    (fx, s, cx), (_, fy, cy), _ = frame.K
    y = (v - cy) / fy
    x = (u - cx - s * y) / fx
    cam = np.stack([x, y, np.ones_like(x)], axis=1)
    return cam @ frame.T_world_camera[:3, :3].T


def estimate_support(frames: Sequence[CameraFrame] | CameraFrame, *, ring: int = 3,
                     max_drop: float = 0.3) -> SupportPlane | None:
    """The table top around the target, from the depth just outside its masks.

    The ring of pixels 1–``ring`` px outside each target mask that lie lower than the
    target's own points is, seen from above, the surface next to the object (degradations
    touch only target pixels); the 75th percentile of their world heights, within
    ``max_drop`` [m] below the target (not the floor past the table's edge), is its top.
    None when no frame shows enough of it.
    """
    import cv2

    frames = [frames] if isinstance(frames, CameraFrame) else list(frames)
    heights = []
    for f in frames:
        if not isinstance(f, CameraFrame):
            raise InvalidTypeError(f"frames must be CameraFrames, got {type(f).__name__}")
        mask = f.mask
        if np.count_nonzero(mask) < _MIN_PIXELS:
            continue
        k = 2 * ring + 1
        band = cv2.dilate(mask.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool) & ~mask
        ok = _valid_depth(f.depth)
        band &= ok & (f.depth < 3.0)
        inner = mask & ok
        if np.count_nonzero(band) < 4 or np.count_nonzero(inner) < 2:
            continue
        T = f.T_world_camera

        def world_z(sel):
            v, u = np.nonzero(sel)
            d = f.depth[v, u].astype(np.float64)
            return (_rays(f, u.astype(float), v.astype(float)) * d[:, None])[:, 2] + T[2, 3]

        zb, zt = world_z(band), world_z(inner)
        mid = float(np.median(zt))
        low = zb[(zb < mid) & (zb > mid - max_drop)]
        if low.size >= 3:
            heights.append(low)
    if not heights:
        return None
    z = np.concatenate(heights)
    top = float(np.percentile(z, 75))
    near = z[np.abs(z - top) < 0.02]
    return SupportPlane(top, float(np.std(near)) if near.size > 1 else 0.002, int(z.size))


# ----------------------------------------------------------------------------- measurement


@dataclass(frozen=True, eq=False)
class PoseMeasurement:
    """One pose measurement of a known object (treat as read-only).

    Attributes:
        position: world position [m] of the object frame's origin (its base), (3,) float64.
        yaw: [rad] about the world vertical, in [-period/2, period/2) of the model's
            symmetry (0 for a model free about the vertical).
        covariance: (4, 4) over (x, y, z, yaw) [m², rad²].
        residual: RMS of the fit's constraint violations [m] (0: every ray agrees).
        coverage: fraction of the model's expected silhouette that the masks show, in [0, 1].
        valid: the fit converged on enough pixels; False measurements carry no pose.
        n_pixels: target pixels used.
        view: the view name (or ``"fused"`` for several frames), time: capture time [s].
        symmetry: the model's symmetry.
        reason: why the measurement is invalid ("" when valid).
    """

    position: np.ndarray | None
    yaw: float
    covariance: np.ndarray | None
    residual: float
    coverage: float
    valid: bool
    n_pixels: int = 0
    view: str | int = ""
    time: float = 0.0
    symmetry: str = "none"
    reason: str = ""

    def pose(self) -> np.ndarray:
        """4×4 world pose of the object frame (upright, at ``position``, turned by ``yaw``)."""
        if not self.valid:
            raise PoseError(f"an invalid measurement has no pose ({self.reason})")
        T = np.eye(4)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:3, 3] = self.position
        return T

    def with_position(self, position) -> "PoseMeasurement":
        """A copy at another position (e.g. with the localisation jitter of DESIGN §5)."""
        import dataclasses

        if position is None:
            return dataclasses.replace(self, position=None, valid=False, reason="position removed")
        return dataclasses.replace(self, position=_v.point3("position", position))

    @staticmethod
    def invalid(reason: str, view="", time: float = 0.0, symmetry: str = "none", n_pixels: int = 0):
        return PoseMeasurement(None, 0.0, None, float("inf"), 0.0, False, n_pixels, view, time, symmetry, reason)


# ------------------------------------------------------------------------------------- fit


@dataclass
class _Constraints:
    """Per (ray, slice) crossings of one or several frames at the support height."""

    W: np.ndarray  # (N, 2) world xy of the crossing
    k: np.ndarray  # (N,) slice index
    ray: np.ndarray  # (N,) ray id (hit entries only meaningful)
    hit: np.ndarray  # (N,) bool: a target ray's crossing (else a free-space crossing)
    delta: np.ndarray  # (N,) [m] half a pixel's footprint at the crossing
    n_hit_rays: int
    surf_W: np.ndarray  # (M, 2) target depth points' world xy
    surf_k: np.ndarray  # (M,)
    surf_delta: np.ndarray


def _view_constraints(f: CameraFrame, model: ObjectModel, z0: float, centre: np.ndarray,
                      ray_offset: int, use_depth: bool):
    """Crossings of one frame's rays with the model's slices, for an object base at height
    ``z0`` near the world xy ``centre`` (which bounds the rays considered)."""
    import cv2

    mask = f.mask
    ok = _valid_depth(f.depth)
    T = f.T_world_camera
    cam = T[:3, 3]
    R = T[:3, :3]
    fx = float(f.K[0, 0])
    H, W = mask.shape
    heights = model._heights
    zs = z0 + heights
    reach = model.radius + 0.05
    # pixels near the target: the mask, and a band around it that shows what lies behind
    m8 = mask.astype(np.uint8)
    near = cv2.dilate(m8, np.ones((5, 5), np.uint8)).astype(bool)
    edge = near & ~cv2.erode(m8, np.ones((3, 3), np.uint8)).astype(bool)
    interior = mask & ~edge
    vv, uu = np.nonzero(interior)
    if vv.size > 40:  # the interior only needs to be covered: a sample is enough
        step = int(math.ceil(vv.size / 40))
        vv, uu = vv[::step], uu[::step]
    ev, eu = np.nonzero(edge)
    v = np.concatenate([vv, ev]).astype(float)
    u = np.concatenate([uu, eu]).astype(float)
    is_mask = mask[v.astype(int), u.astype(int)]
    d_obs = np.where(ok[v.astype(int), u.astype(int)], f.depth[v.astype(int), u.astype(int)], 0.0).astype(float)
    bg = ~is_mask & (d_obs > 0)  # background pixels with a return; no return: says nothing
    keep = is_mask | bg
    u, v, is_mask, d_obs = u[keep], v[keep], is_mask[keep], d_obs[keep]
    if u.size == 0:
        return None
    dirs = _rays(f, u, v)  # camera z = 1 per unit
    # each ray sampled where it passes through the cylinder of the model's reach around
    # ``centre`` and the model's height band: slices alone miss a level ray passing between them
    c2 = cam[:2] - centre
    dxy = dirs[:, :2]
    A = (dxy**2).sum(axis=1)
    B = 2 * (dxy @ c2)
    Cc = c2 @ c2 - reach**2
    disc = B * B - 4 * A * Cc
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.maximum(disc, 0.0))
        t0 = np.where(A > 1e-12, (-B - sq) / (2 * A), 0.02)
        t1 = np.where(A > 1e-12, (-B + sq) / (2 * A), 10.0)
        tz0 = (z0 - cam[2]) / dirs[:, 2]
        tz1 = (z0 + model.height - cam[2]) / dirs[:, 2]
    tz_lo = np.where(np.isfinite(tz0), np.minimum(tz0, tz1), -np.inf)
    tz_hi = np.where(np.isfinite(tz0), np.maximum(tz0, tz1), np.inf)
    level = np.abs(dirs[:, 2]) < 1e-9
    inside_band = (cam[2] >= z0) & (cam[2] <= z0 + model.height)
    tz_lo = np.where(level, np.where(inside_band, -np.inf, np.inf), tz_lo)
    tz_hi = np.where(level, np.where(inside_band, np.inf, -np.inf), tz_hi)
    lo = np.maximum(np.maximum(t0, tz_lo), 0.02)
    hi = np.minimum(t1, tz_hi)
    ok_ray = (disc > 0) & (hi > lo)
    if not ok_ray.any():
        return None
    norm = np.linalg.norm(dirs, axis=1)
    n_s = np.clip(np.ceil((hi - lo) * norm / _RAY_STEP).astype(int) + 1, 2, _MAX_SAMPLES)
    n_s = np.where(ok_ray, n_s, 0)
    r_idx = np.repeat(np.arange(u.size), n_s)
    frac = (np.arange(r_idx.size) - np.repeat(np.cumsum(n_s) - n_s, n_s)) / np.maximum(np.repeat(n_s, n_s) - 1, 1)
    t = lo[r_idx] + frac * (hi[r_idx] - lo[r_idx])
    P = cam + dirs[r_idx] * t[:, None]
    k_idx = np.clip(np.rint((P[:, 2] - z0) / max(model.height, 1e-6) * (len(heights) - 1)).astype(np.int64),
                    0, len(heights) - 1)
    # free space: a background ray's sample in front of what the pixel shows
    margin = 0.01
    free = ~is_mask[r_idx] & (t < d_obs[r_idx] - margin)
    hit = is_mask[r_idx]
    sel = free | hit
    r_idx, k_idx, t, P, hit = r_idx[sel], k_idx[sel], t[sel], P[sel], hit[sel]
    delta = 0.5 * t / fx
    Wxy = P[:, :2]
    surf = np.zeros((0, 3))
    if use_depth:
        sm = is_mask & (d_obs > 0)
        P = cam + dirs[sm] * d_obs[sm, None]
        P[:, 2] -= z0
        inb = (P[:, 2] > -0.01) & (P[:, 2] < model.height + 0.01)
        inb &= np.hypot(P[:, 0] - centre[0], P[:, 1] - centre[1]) < reach
        surf = P[inb]
    n_target = int(np.count_nonzero(is_mask))
    return (Wxy, k_idx, r_idx + ray_offset, hit, delta, u.size, surf, n_target)


def _depth_is_clean(f: CameraFrame) -> bool:
    """Neighbouring target depths differ by under 1 cm (robust std): depth noise of 5 %
    of the range or more (every degraded level) makes a view's depth unusable for the fit."""
    d = np.where(f.mask & _valid_depth(f.depth), f.depth.astype(np.float64), np.nan)
    diffs = np.concatenate([(d[:, 1:] - d[:, :-1]).ravel(), (d[1:, :] - d[:-1, :]).ravel()])
    diffs = diffs[np.isfinite(diffs)]
    if diffs.size < 6:
        return False
    return 1.4826 * float(np.median(np.abs(diffs))) / math.sqrt(2.0) < 0.01


_ROBUST_SCALE = 0.02
"""[m] constraint violations beyond this weigh less (Cauchy): a stray segment or a wrong
background reading cannot drag the fit."""
_MIN_PIXELS = 3
_GOOD_FIT = 0.001
"""[m] RMS constraint violation of a fit that ends the search over starts: wrong minima of
a bottle or a screwdriver seen alone score 2–3 mm, the truth under 1 mm."""
_GOOD_PRIOR_FIT = 0.003
"""[m] ... and of a fit from the prior (last step's estimate) that needs no search."""
_RAY_STEP = 0.01
"""[m] spacing of the samples along a ray inside the model's reach."""
_MAX_SAMPLES = 24


class _Fit:
    """The stacked constraints of one call and their residuals at a pose (x, y, yaw).

    Entries are samples along pixel rays: first those of target rays (grouped by ray: the
    ray's nearest approach must be half a pixel inside the model), then free-space samples
    (each half a pixel outside); then the target's clean depth points (on the surface)."""

    def __init__(self, parts, model: ObjectModel, free_yaw: bool):
        self.model = model
        self.free_yaw = free_yaw
        W, k, ray, hit, delta = (np.concatenate([p[i] for p in parts]) for i in range(5))
        order = np.flatnonzero(hit)
        self._set(np.concatenate([order, np.flatnonzero(~hit)]), W, k, delta, ray, order.size)
        # target depth points (x, y, height above the support): they lie on the surface
        self.sP = np.concatenate([p[6] for p in parts]) if parts else np.zeros((0, 3))

    def _set(self, idx, W, k, delta, ray, n_hit):
        self.W, self.k, self.delta = W[idx], k[idx], delta[idx]
        self.ray = ray[idx[:n_hit]]
        self.n_hit = n_hit
        # target-ray entries grouped by ray (they come sorted by ray id)
        if n_hit:
            self.starts = np.flatnonzero(np.r_[True, self.ray[1:] != self.ray[:-1]])
            self.group = np.repeat(np.arange(self.starts.size), np.diff(np.r_[self.starts, n_hit]))
        else:
            self.starts = self.group = np.zeros(0, np.int64)
        # residual sign per entry: target rays want s ≤ −δ, free samples s ≥ δ
        self.sign = np.r_[np.ones(n_hit), -np.ones(len(self.k) - n_hit)]

    @property
    def n_terms(self) -> int:
        return self.starts.size + (len(self.k) - self.n_hit) + len(self.sP)

    def pruned(self, x, band: float = 0.02) -> "_Fit":
        """Drop the samples that stay inactive unless the pose moves by more than ``band``
        [m]: free-space samples far outside the model; of a target ray, all but the samples
        near its nearest approach to the model."""
        import copy

        s = self._sdf(x)
        nh = self.n_hit
        keep = np.empty(len(s), bool)
        if nh:
            mins = np.minimum.reduceat(s[:nh], self.starts)
            keep[:nh] = s[:nh] < mins[self.group] + band
        keep[nh:] = s[nh:] < self.delta[nh:] + band
        idx = np.flatnonzero(keep)
        out = copy.copy(self)
        out._set(idx, self.W, self.k, self.delta, np.r_[self.ray, np.zeros(len(s) - nh, np.int64)],
                 int(np.count_nonzero(keep[:nh])))
        return out

    def _q(self, W, x):
        c, s = math.cos(x[2]), math.sin(x[2])
        a0, a1 = W[:, 0] - x[0], W[:, 1] - x[1]
        return c * a0 + s * a1, -s * a0 + c * a1, c, s

    def _sdf(self, x):
        q0, q1, _, _ = self._q(self.W, x)
        return self.model._lookup(np.column_stack([q0, q1]), self.k, grad=False)[:, 0]

    def residuals(self, x, jac: bool = False):
        q0, q1, c, s = self._q(self.W, x)
        g = self.model._lookup(np.column_stack([q0, q1]), self.k, grad=jac)
        sd = g[:, 0]
        r = self.sign * sd + self.delta
        nh = self.n_hit
        if nh:
            mins = np.minimum.reduceat(sd[:nh], self.starts)
            first = np.flatnonzero(sd[:nh] == mins[self.group])
            # the first entry that attains its ray's minimum stands for the ray
            gf = self.group[first]
            pick = first[np.concatenate([[True], gf[1:] != gf[:-1]])]
            rows = np.concatenate([pick, np.arange(nh, len(sd))])
        else:
            rows = np.arange(len(sd))
        r = np.maximum(r[rows], 0.0)
        if jac:
            gx, gy = g[rows, 1], g[rows, 2]
            # ∂q/∂px = (−c, s), ∂q/∂py = (−s, −c), ∂q/∂yaw = (q1, −q0)
            sg = (self.sign[rows] * (r > 0))[:, None]
            J = sg * np.column_stack([-gx * c + gy * s, -gx * s - gy * c, gx * q1[rows] - gy * q0[rows]])
        if len(self.sP):
            p0, p1, _, _ = self._q(self.sP, x)
            q3 = np.column_stack([p0, p1, self.sP[:, 2]])
            dist, nn = self.model._tree.query(q3)
            r = np.concatenate([r, dist])
            if jac:
                n = (q3[:, :2] - self.model._surface[nn, :2]) / np.maximum(dist, 1e-9)[:, None]
                gx, gy = n[:, 0], n[:, 1]
                J = np.vstack([J, np.column_stack([-gx * c + gy * s, -gx * s - gy * c, gx * p1 - gy * p0])])
        # Cauchy weights: sqrt(w) scales both residual and Jacobian
        w = 1.0 / np.sqrt(1.0 + (r / _ROBUST_SCALE) ** 2)
        if not jac:
            return r * w
        J = J * w[:, None]
        return r * w, (J[:, :2] if self.free_yaw else J)

    def solve(self, x0, iters: int = 10):
        x = np.array(x0, float)
        r, J = self.residuals(x, jac=True)
        cost = float(r @ r)
        lam = 1e-3
        scale = np.array([1.0, 1.0, max(self.model.radius, 0.02)])[: J.shape[1]]
        for _ in range(iters):
            Js = J / scale  # yaw in metres of arc at the rim: a balanced problem
            A = Js.T @ Js
            g = Js.T @ r
            improved = False
            for _ in range(6):
                dx = -np.linalg.solve(A + lam * (np.diag(np.diag(A)) + 1e-9 * np.eye(len(g))), g) / scale
                xn = x.copy()
                xn[: len(dx)] += dx
                rn, Jn = self.residuals(xn, jac=True)
                cn = float(rn @ rn)
                if cn < cost:
                    improved = True
                    break
                lam *= 8.0
            if not improved:
                break
            x, cost, r, J = xn, cn, rn, Jn
            lam = max(lam / 4.0, 1e-6)
            if np.abs(dx[:2]).max() < 2e-4 and (len(dx) < 3 or abs(dx[2]) < 2e-3):
                break
        return x, cost

    def information(self, x) -> np.ndarray:
        """Fisher information of (x, y, yaw) from the constraints near their boundary, each
        read to a pixel's footprint."""
        if len(self.k) == 0:
            return np.zeros((3, 3))
        q0, q1, c, s = self._q(self.W, x)
        g = self.model._lookup(np.column_stack([q0, q1]), self.k)
        sd, gx, gy = g[:, 0], g[:, 1], g[:, 2]
        J = np.column_stack([-gx * c + gy * s, -gx * s - gy * c, gx * q1 - gy * q0])
        near = np.abs(sd) < 3 * self.delta
        Jw = J[near] / (2 * self.delta[near])[:, None]
        # samples along one ray and neighbouring rays are not independent: the information of
        # a view grows with its perimeter, not with every sample
        return (Jw.T @ Jw) / max(1.0, math.sqrt(len(self.model._heights)))


def _start_centre(frames, model: ObjectModel, z0: float) -> np.ndarray | None:
    """World xy (median) where the target pixels' rays cross a horizontal plane through the
    object: its mid-height seen from above, its base from a camera between base and
    mid-height, its top for a ray looking up from below the top."""
    pts = []
    zc = z0 + 0.5 * model.height
    for f in frames:
        v, u = np.nonzero(f.mask)
        if u.size == 0:
            continue
        d = _rays(f, u.astype(float), v.astype(float))
        cam = f.T_world_camera[:3, 3]
        if cam[2] > zc:
            plane = np.full(len(d), zc)
        elif cam[2] > z0:
            plane = np.where(d[:, 2] < 0, z0, z0 + model.height)
        else:
            plane = np.full(len(d), z0 + model.height)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (plane - cam[2]) / d[:, 2]
        ok = np.isfinite(t) & (t > 0) & (t < 5.0)
        if ok.any():
            pts.append(cam[:2] + t[ok, None] * d[ok, :2])
    if not pts:
        return None
    return np.median(np.concatenate(pts), axis=0)


def _depth_centre(frames, model: ObjectModel, z0: float) -> np.ndarray | None:
    """World xy of the median target depth point, pushed half the model's radius away from
    the camera (the visible surface is the near side); None without target depth."""
    pts = []
    for f in frames:
        v, u = np.nonzero(f.mask & _valid_depth(f.depth))
        if u.size < 3:
            continue
        cam = f.T_world_camera[:3, 3]
        P = cam + _rays(f, u.astype(float), v.astype(float)) * f.depth[v, u, None].astype(np.float64)
        p = np.median(P[:, :2], axis=0)
        away = p - cam[:2]
        pts.append(p + 0.5 * model.radius * away / max(1e-9, float(np.linalg.norm(away))))
    return np.median(np.array(pts), axis=0) if pts else None


def _coverage(frames, model: ObjectModel, T: np.ndarray) -> float:
    """Fraction of the model's surface samples, placed at ``T``, that fall on target pixels
    among those that fall on the images."""
    P = model._samples @ T[:3, :3].T + T[:3, 3]
    seen = inside = 0
    for f in frames:
        Tc = f.T_world_camera
        pc = (P - Tc[:3, 3]) @ Tc[:3, :3]
        front = pc[:, 2] > 1e-3
        uvw = pc[front] @ f.K.T
        u = np.round(uvw[:, 0] / uvw[:, 2]).astype(int)
        v = np.round(uvw[:, 1] / uvw[:, 2]).astype(int)
        on = (u >= 0) & (u < f.width) & (v >= 0) & (v < f.height)
        seen += int(on.sum())
        inside += int(np.count_nonzero(f.mask[v[on], u[on]]))
    return inside / seen if seen else 0.0


def _wrap(yaw: float, period: float) -> float:
    if period == 0.0:
        return 0.0
    return (yaw + 0.5 * period) % period - 0.5 * period


def estimate_pose(frames, model: ObjectModel, support: SupportPlane | float | None = None,
                  prior=None, *, use_depth: str = "auto") -> PoseMeasurement:
    """Pose of ``model``, resting upright on ``support``, from one or several views.

    Args:
        frames: a :class:`~perception.frame.CameraFrame` or a sequence of them (calibrated
            views of the same instant; their masks are the target's pixels).
        model: the object's :class:`ObjectModel`.
        support: the plane it rests on (:class:`SupportPlane` or its height [m]); None: read
            from the frames (:func:`estimate_support`).
        prior: a previous pose to start from: a :class:`PoseMeasurement`, a 4×4 pose or
            ``(x, y, yaw)``; None: a search over yaws from the masks' centre.
        use_depth: ``"auto"`` (a view's target depth joins the fit when it is clean),
            ``"always"`` or ``"never"``.

    Returns:
        A :class:`PoseMeasurement`; ``valid`` is False (with ``reason``) when no frame has
        at least 4 target pixels, no support plane is known, or the fit fails. It never
        raises on what a camera sees; it raises a :class:`~perception.errors.PerceptionError`
        on bad arguments.
    """
    frames = [frames] if isinstance(frames, CameraFrame) else frames
    if isinstance(frames, (str, bytes)) or not isinstance(frames, Sequence):
        raise InvalidTypeError(f"frames must be a CameraFrame or a sequence of them, got {type(frames).__name__}")
    frames = list(frames)
    for f in frames:
        if not isinstance(f, CameraFrame):
            raise InvalidTypeError(f"frames must be CameraFrames, got {type(f).__name__}")
    if not isinstance(model, ObjectModel):
        raise InvalidTypeError(f"model must be an ObjectModel, got {type(model).__name__}")
    if use_depth not in ("auto", "always", "never"):
        raise InvalidInputError(f"use_depth must be 'auto', 'always' or 'never', got {use_depth!r}")
    view = frames[0].view if len(frames) == 1 else "fused"
    time = max((f.time for f in frames), default=0.0)
    sym = model.symmetry
    period = model.period
    seen = [f for f in frames if np.count_nonzero(f.mask) >= _MIN_PIXELS]
    n_pix = int(sum(np.count_nonzero(f.mask) for f in seen))
    if not seen:
        return PoseMeasurement.invalid(f"no view has {_MIN_PIXELS} target pixels", view, time, sym, n_pix)
    if support is None:
        support = estimate_support(seen)
        if support is None:
            return PoseMeasurement.invalid("no support plane seen around the target", view, time, sym, n_pix)
    elif not isinstance(support, SupportPlane):
        support = SupportPlane(_v.real("support", support))
    z0 = support.height

    x_prior = None
    if prior is not None:
        if isinstance(prior, PoseMeasurement):
            x_prior = None if not prior.valid else (prior.position[0], prior.position[1], prior.yaw)
        else:
            try:
                pa = np.asarray(prior, float)
            except (TypeError, ValueError):
                raise InvalidTypeError(
                    f"prior must be a PoseMeasurement, a 4x4 pose or (x, y, yaw) of reals, got {prior!r}") from None
            if pa.shape == (4, 4):
                x_prior = (pa[0, 3], pa[1, 3], math.atan2(pa[1, 0], pa[0, 0]))
            elif pa.shape == (3,):
                x_prior = tuple(pa)
            else:
                raise InvalidInputError(f"prior must be a PoseMeasurement, a 4x4 pose or (x, y, yaw), got shape {pa.shape}")
            if not np.isfinite(x_prior).all():
                raise InvalidInputError("prior must be finite")
    clean = {id(f): (use_depth == "always") or (use_depth == "auto" and _depth_is_clean(f)) for f in seen}

    def build(c):
        parts, offset = [], 0
        for f in seen:
            p = _view_constraints(f, model, z0, c, offset, clean[id(f)])
            if p is None:
                continue
            offset += p[5]
            parts.append(p)
        fit = _Fit(parts, model, period == 0.0) if parts else None
        return fit if fit is not None and fit.starts.size >= _MIN_PIXELS else None

    def fit_from(c, yaws):
        """Solve from each of ``yaws`` at centre ``c`` (the start's cost says little: an
        elongated footprint's flip scores well until solved); (x, rms, fit) or None."""
        fit = build(c)
        if fit is None:
            return None
        cand = [np.array([c[0], c[1], y]) for y in yaws]
        best = None
        for x0 in cand:
            sub = fit.pruned(x0)
            x, cost = sub.solve(x0)
            if best is None or cost < best[1]:
                best = (x, cost, sub, x0)
        x, cost, fit, x0 = best
        if np.hypot(*(x[:2] - x0[:2])) > 0.025:
            # the fit left the neighbourhood its samples were kept for: once more around it
            fit2 = build(x[:2])
            if fit2 is not None:
                fit = fit2.pruned(x)
                x, cost = fit.solve(x)
        return x, math.sqrt(cost / max(1, fit.n_terms)), fit

    full = period or 2 * math.pi
    n_yaw = {"none": 8, "180": 4, "90": 2, "free": 1}[sym]
    grid = [i * full / n_yaw for i in range(n_yaw)]
    depth_c = _depth_centre(seen, model, z0)
    any_clean = any(clean.values())

    def plausible(r) -> bool:
        """A fit agrees with the target's depth: within the model's reach of the clean depth's
        centre, or within 40 % of the median range of noisy depth (a level ray's crossing
        with the support plane can put a far view's fit metres away along the ray)."""
        if r is None or depth_c is None:
            return r is not None
        far = float(np.hypot(*(r[0][:2] - depth_c)))
        if any_clean:
            return far < model.radius + 0.03
        cam = seen[0].T_world_camera[:3, 3]
        rng = float(np.hypot(*(depth_c - cam[:2])))
        return far < max(0.1, 0.4 * rng)

    result = None
    if x_prior is not None:
        result = fit_from(np.array(x_prior[:2], float), [x_prior[2]])
        if result is not None and result[1] > _GOOD_PRIOR_FIT and sym in ("none", "180"):
            # the end-for-end flip of an elongated footprint is the usual wrong minimum
            flip = fit_from(np.array(x_prior[:2], float), [x_prior[2] + 0.5 * full])
            if flip is not None and flip[1] < result[1]:
                result = flip
        if result is not None and not plausible(result):
            result = None
    if result is None or result[1] > (_GOOD_FIT if x_prior is None else _GOOD_PRIOR_FIT):
        # no prior, or it led nowhere good: start from where the masks' depth and rays put it
        centres = (depth_c, _start_centre(seen, model, z0)) if any_clean else (_start_centre(seen, model, z0), depth_c)
        for c in centres:
            if c is None:
                continue
            r = fit_from(c, grid)
            if r is None or not plausible(r):
                continue
            if result is None or r[1] < result[1]:
                result = r
            if result[1] <= _GOOD_FIT:
                break
    if result is None:
        return PoseMeasurement.invalid("too few target rays cross the object's height", view, time, sym, n_pix)
    x, residual, fit = result
    if not np.isfinite(x).all():
        return PoseMeasurement.invalid("the fit diverged", view, time, sym, n_pix)
    info = fit.information(x)
    cov = np.zeros((4, 4))
    try:
        dims = 2 if period == 0.0 else 3
        cov3 = np.linalg.inv(info[:dims, :dims] + np.eye(dims) * 1e-2)
    except np.linalg.LinAlgError:
        cov3 = np.eye(3) * 1.0
    cov[:2, :2] = cov3[:2, :2]
    if period != 0.0:
        cov[3, 3] = cov3[2, 2]
        cov[:2, 3] = cov[3, :2] = cov3[:2, 2]
    else:
        cov[3, 3] = 0.0
    cov[2, 2] = support.spread ** 2 + 1e-6
    yaw = _wrap(float(x[2]), period)
    position = np.array([x[0], x[1], z0])
    T = np.eye(4)
    T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    T[:3, 3] = position
    coverage = _coverage(seen, model, T)
    return PoseMeasurement(position, yaw, cov, residual, coverage, True, n_pix, view, time, sym)
