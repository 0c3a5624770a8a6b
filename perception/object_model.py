"""A known rigid object as the pose fit sees it: ``ObjectModel`` (footprint distance fields at a
few heights, surface samples, its symmetry about the vertical) and the pose error modulo
that symmetry."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .errors import InvalidInputError, PerceptionError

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
    _flat: np.ndarray = field(init=False, repr=False)
    _flat_sdf: np.ndarray = field(init=False, repr=False)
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
        # (cells, 3) rows [sdf, d/dx, d/dy] for the gradient; the sdf alone for the distance
        set_(self, "_flat", np.ascontiguousarray(grid.reshape(-1, 3), dtype=np.float64))
        set_(self, "_flat_sdf", np.ascontiguousarray(self._flat[:, 0]))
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
        return self._sdf_at(self._cells(xy[:, 0], xy[:, 1], k))

    def _slice_base(self, k: np.ndarray) -> np.ndarray:
        """Flat index of the first cell of each point's slice k (for ``_cells``)."""
        _, ny, nx, _ = self._grid.shape
        return np.asarray(k, np.int64) * (ny * nx)

    def _cells(self, qx: np.ndarray, qy: np.ndarray, k: np.ndarray, kbase: np.ndarray | None = None):
        """The four grid cells around object-frame points (qx, qy) in slices k (``kbase``:
        their ``_slice_base``, if known), their bilinear weights, and the distance [m] of each
        point outside the grid (None when all are in)."""
        _, ny, nx, _ = self._grid.shape
        fx = (qx - self._origin[0]) * (1.0 / _CELL)
        fy = (qy - self._origin[1]) * (1.0 / _CELL)
        cx = np.minimum(np.maximum(fx, 0.0), nx - 1.001)
        cy = np.minimum(np.maximum(fy, 0.0), ny - 1.001)
        ix = cx.astype(np.int64)
        iy = cy.astype(np.int64)
        tx = cx - ix
        ty = cy - iy
        base = (self._slice_base(k) if kbase is None else kbase) + iy * nx + ix
        ux, uy = 1 - tx, 1 - ty
        w = (ux * uy, tx * uy, ux * ty, tx * ty)
        idx = (base, base + 1, base + nx, base + nx + 1)
        ex, ey = fx - cx, fy - cy
        outside = np.hypot(ex, ey) * _CELL if (ex.any() or ey.any()) else None
        return idx, w, outside

    def _sdf_at(self, cells) -> np.ndarray:
        """(N,) signed distance at the points of ``_cells``."""
        idx, w, outside = cells
        ch = self._flat_sdf
        out = w[0] * ch.take(idx[0]) + w[1] * ch.take(idx[1]) + w[2] * ch.take(idx[2]) + w[3] * ch.take(idx[3])
        if outside is not None:
            out += outside
        return out

    def _grad_at(self, cells, rows) -> np.ndarray:
        """(R, 3) bilinear [sdf, d/dx, d/dy] at ``rows`` of the points of ``_cells``, without
        the outside term: for the gradient columns (one gather reads a cell's three channels)."""
        idx, w, _ = cells
        t = self._flat
        i0, i1, i2, i3 = (i[rows] for i in idx)
        w0, w1, w2, w3 = (x[rows][:, None] for x in w)
        return w0 * t.take(i0, axis=0) + w1 * t.take(i1, axis=0) + w2 * t.take(i2, axis=0) + w3 * t.take(i3, axis=0)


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
