"""The pose fit of ``estimate_pose``: a known model's ``(x, y, yaw)`` on a support plane from
the pixel rays of one or several views.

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
from typing import NamedTuple

import numpy as np

from .frame import CameraFrame
from .object_model import ObjectModel
from .support import _rays, _valid_depth


class _ViewRays(NamedTuple):
    """One frame's samples along its pixel rays, for an object base at a support height."""

    W: np.ndarray  # (N, 2) world xy of each sample
    k: np.ndarray  # (N,) the model slice at its height
    ray: np.ndarray  # (N,) ray id, offset to be unique across the frames of one fit
    hit: np.ndarray  # (N,) bool: on a target ray (else a free-space sample)
    delta: np.ndarray  # (N,) [m] half a pixel's footprint at the sample
    n_rays: int  # rays of this frame (the next frame's ray ids start after them)
    surface: np.ndarray  # (M, 3) clean target depth points (x, y, height above the support)
    n_target: int  # target rays


def _view_constraints(f: CameraFrame, model: ObjectModel, z0: float, centre: np.ndarray,
                      ray_offset: int, use_depth: bool):
    """Samples along one frame's pixel rays where they pass within the model's reach of the
    world xy ``centre``, for an object base at height ``z0``."""
    import cv2

    mask = f.mask
    ok = _valid_depth(f.depth)
    cam = f.T_world_camera[:3, 3]
    fx = float(f.K[0, 0])
    heights = model._heights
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
    return _ViewRays(Wxy, k_idx, r_idx + ray_offset, hit, delta, u.size, surf, n_target)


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
_GOOD_FIT = 0.001
"""[m] RMS constraint violation of a fit that ends the search over starts: the true pose
fits under it, the wrong minima of a footprint seen from one view fit a few times worse."""
_GOOD_PRIOR_FIT = 0.003
"""[m] ... and of a fit from the prior (last step's estimate) that needs no flip; twice this
and the search starts over (a poorer fit still measures, with a lower reliability)."""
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
        W, k, ray, hit, delta = (np.concatenate([getattr(p, name) for p in parts])
                                 for name in ("W", "k", "ray", "hit", "delta"))
        order = np.flatnonzero(hit)
        self._set(np.concatenate([order, np.flatnonzero(~hit)]), W, k, delta, ray, order.size)
        # target depth points (x, y, height above the support): they lie on the surface
        self.sP = np.concatenate([p.surface for p in parts]) if parts else np.zeros((0, 3))
        self._sPc = (np.ascontiguousarray(self.sP[:, 0]), np.ascontiguousarray(self.sP[:, 1]))

    def _set(self, idx, W, k, delta, ray, n_hit):
        self.W, self.k, self.delta = W[idx], k[idx], delta[idx]
        self._kbase = self.model._slice_base(self.k)
        self._Wc = (np.ascontiguousarray(self.W[:, 0]), np.ascontiguousarray(self.W[:, 1]))
        self._last = None  # (x, r, J) where the last solve ended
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
        """Object-frame xy of world points, given as (x, y) columns, at the pose x."""
        c, s = math.cos(x[2]), math.sin(x[2])
        a0, a1 = W[0] - x[0], W[1] - x[1]
        return c * a0 + s * a1, -s * a0 + c * a1, c, s

    def _sdf(self, x):
        q0, q1, _, _ = self._q(self._Wc, x)
        return self.model._sdf_at(self.model._cells(q0, q1, self.k, self._kbase))

    def residuals(self, x, jac: bool = False):
        """Robust residuals at ``x`` (and their Jacobian with ``jac``)."""
        ev = self._evaluate(x)
        return (ev[0], self._jacobian(ev)) if jac else ev[0]

    def _evaluate(self, x):
        """The weighted residuals at ``x`` and what their Jacobian needs: a trial step of the
        solver that is rejected never pays for the gradient."""
        q0, q1, c, s = self._q(self._Wc, x)
        cells = self.model._cells(q0, q1, self.k, self._kbase)
        sd = self.model._sdf_at(cells)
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
        surf = None
        if len(self.sP):
            p0, p1, _, _ = self._q(self._sPc, x)
            q3 = np.column_stack([p0, p1, self.sP[:, 2]])
            dist, nn = self.model._tree.query(q3)
            surf = (p0, p1, q3, dist, nn)
            rr = np.concatenate([r, dist])
        else:
            rr = r
        # Cauchy weights: sqrt(w) scales both residual and Jacobian
        w = 1.0 / np.sqrt(1.0 + (rr / _ROBUST_SCALE) ** 2)
        return rr * w, (q0, q1, c, s, cells, rows, r, surf, w)

    def _jacobian(self, ev) -> np.ndarray:
        q0, q1, c, s, cells, rows, r, surf, w = ev[1]
        # the gradient only where a residual is read: one entry per target ray
        g = self.model._grad_at(cells, rows)
        gx, gy = g[:, 1], g[:, 2]
        # ∂q/∂px = (−c, s), ∂q/∂py = (−s, −c), ∂q/∂yaw = (q1, −q0)
        sg = (self.sign[rows] * (r > 0))[:, None]
        J = sg * np.column_stack([-gx * c + gy * s, -gx * s - gy * c, gx * q1[rows] - gy * q0[rows]])
        if surf is not None:
            p0, p1, q3, dist, nn = surf
            n = (q3[:, :2] - self.model._surface[nn, :2]) / np.maximum(dist, 1e-9)[:, None]
            gx, gy = n[:, 0], n[:, 1]
            J = np.vstack([J, np.column_stack([-gx * c + gy * s, -gx * s - gy * c, gx * p1 - gy * p0])])
        J = J * w[:, None]
        return J[:, :2] if self.free_yaw else J

    def solve(self, x0, iters: int = 10):
        x = np.array(x0, float)
        last = self._last
        if last is not None and np.array_equal(last[0], x):
            r, J = last[1], last[2]  # a second solve from where the first one ended
        else:
            r, J = self.residuals(x, jac=True)
        cost = float(r @ r)
        lam = 1e-3
        scale = np.array([1.0, 1.0, max(self.model.radius, 0.02)])[: J.shape[1]]
        eye = 1e-9 * np.eye(J.shape[1])
        for _ in range(iters):
            Js = J / scale  # yaw in metres of arc at the rim: a balanced problem
            A = Js.T @ Js
            g = Js.T @ r
            improved = False
            for _ in range(6):
                dx = -np.linalg.solve(A + lam * (np.diag(np.diag(A)) + eye), g) / scale
                xn = x.copy()
                xn[: len(dx)] += dx
                ev = self._evaluate(xn)
                rn = ev[0]
                cn = float(rn @ rn)
                if cn < cost:
                    improved = True
                    break
                lam *= 8.0
            if not improved:
                break
            x, cost, r, J = xn, cn, rn, self._jacobian(ev)
            lam = max(lam / 4.0, 1e-6)
            if np.abs(dx[:2]).max() < 2e-4 and (len(dx) < 3 or abs(dx[2]) < 2e-3):
                break
        self._last = (x, r, J)
        return x, cost

    def information(self, x) -> np.ndarray:
        """Fisher information of (x, y, yaw) from the constraints near their boundary, each
        read to a pixel's footprint."""
        if len(self.k) == 0:
            return np.zeros((3, 3))
        q0, q1, c, s = self._q(self._Wc, x)
        cells = self.model._cells(q0, q1, self.k, self._kbase)
        sd = self.model._sdf_at(cells)
        g = self.model._grad_at(cells, slice(None))
        gx, gy = g[:, 1], g[:, 2]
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
