"""The library objects' shapes from their recipes: visual meshes and convex collision parts
(``objects`` says what each category is made of and how it collides)."""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np
import scipy.spatial
import trimesh


class ObjectError(ValueError):
    """A bad object name, split, recipe or user file. The message lists the valid choices."""


VISUAL_SECTIONS = 32
"""Angular sections of revolved meshes (visual and ``object_mesh``)."""
COLLISION_SECTORS = 16
"""Angular sectors of the analytic convex split of revolved shapes."""
_HANDLE_BARS = 8
_BAR_OVERLAP_M = 0.0005
HULL_MARGIN_M = 0.001
"""PyBullet's collision margin on mesh hulls; library hulls are shrunk by it (see ``_shrunk``)."""


def _ring(r: float, z: float, n: int = COLLISION_SECTORS) -> np.ndarray:
    a = np.arange(n) * (2 * math.pi / n)
    return np.column_stack([r * np.cos(a), r * np.sin(a), np.full(n, z)])


def _revolve(profile: Sequence[Sequence[float]]) -> trimesh.Trimesh:
    """Revolve a closed, counter-clockwise (r, z) profile that starts and ends on the axis."""
    return trimesh.creation.revolve(np.asarray(profile, dtype=float), sections=VISUAL_SECTIONS)


def _frustum_parts(curve: Sequence[Sequence[float]]) -> list[np.ndarray]:
    """Convex slices of a solid of revolution whose outer curve rises monotonically in z."""
    return [np.vstack([_ring(r0, z0), _ring(r1, z1)])
            for (r0, z0), (r1, z1) in zip(curve[:-1], curve[1:]) if z1 > z0]


def _vessel_walls(p: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Outer and inner wall curves (r, z) of an open vessel, bottom to rim."""
    R, rb, H, t, tb, m = (p["radius"], p["base_radius"], p["height"], p["wall"], p["bottom"], int(p["segments"]))
    if not (0 < t < rb and rb - t > 0 and 0 < tb < H and R > t and m >= 1):
        raise ObjectError(f"bad vessel recipe {dict(p)}: need 0 < wall < base_radius, 0 < bottom < height")
    if p.get("profile", "linear") == "ellipse":  # a quarter ellipse: flat bottom, vertical rim
        phi = np.linspace(0.0, math.pi / 2, m + 1)
        s_r, s_z = np.sin(phi), 1.0 - np.cos(phi)
    elif p.get("profile", "linear") == "linear":
        s_r = s_z = np.linspace(0.0, 1.0, m + 1)
    else:
        raise ObjectError(f"bad vessel profile {p.get('profile')!r}: valid profiles: ellipse, linear")
    outer = np.column_stack([rb + (R - rb) * s_r, H * s_z])
    inner = np.column_stack([rb - t + (R - rb) * s_r, tb + (H - tb) * s_z])
    return outer, inner


def _vessel(p: Mapping[str, Any]) -> tuple[trimesh.Trimesh, list[np.ndarray]]:
    outer, inner = _vessel_walls(p)
    profile = [(0.0, 0.0), *outer, *inner[::-1], (0.0, p["bottom"])]
    parts = [np.vstack([_ring(*outer[0]), _ring(*inner[0])])]  # bottom disk
    angles = np.arange(COLLISION_SECTORS + 1) * (2 * math.pi / COLLISION_SECTORS)
    for j in range(len(outer) - 1):
        quad = np.array([outer[j], outer[j + 1], inner[j + 1], inner[j]])
        for a0, a1 in zip(angles[:-1], angles[1:]):
            parts.append(np.vstack([np.column_stack([quad[:, 0] * math.cos(a), quad[:, 0] * math.sin(a), quad[:, 1]])
                                    for a in (a0, a1)]))
    return _revolve(profile), parts


def _bar(centres: np.ndarray, normals: np.ndarray, thickness: float, width: float) -> list[np.ndarray]:
    """Hull point sets of a bent bar through ``centres`` (xz plane), rectangular cross-section."""
    y = np.array([0.0, 1.0, 0.0])
    corners = [np.array([c + sn * thickness / 2 * n + sy * width / 2 * y for sn in (-1, 1) for sy in (-1, 1)])
               for c, n in zip(centres, normals)]
    parts = []
    for i in range(len(centres) - 1):
        d = centres[i + 1] - centres[i]
        d *= _BAR_OVERLAP_M / np.linalg.norm(d)  # overlap neighbours so the union has no coplanar faces
        parts.append(np.vstack([corners[i] - d, corners[i + 1] + d]))
    return parts


def _handle_parts(p: Mapping[str, Any]) -> list[np.ndarray]:
    h = p["handle"]
    R, rb, H, t = p["radius"], p["base_radius"], p["height"], p["wall"]
    z0, z1, th, w = h["z_low"], h["z_high"], h["thickness"], h["width"]
    x0 = min(rb + (R - rb) * z / H for z in (z0, z1)) - t / 2  # the bar's ends sit inside the wall
    a, b, zc = h["outer_x"] - th / 2 - x0, (z1 - z0) / 2, (z0 + z1) / 2
    if not (a > th and b > th and z0 - th / 2 > 0 and z1 + th / 2 < H):
        raise ObjectError(f"bad mug handle {dict(h)}: it must reach out past the wall and stay within the height")
    psi = np.linspace(-math.pi / 2, math.pi / 2, _HANDLE_BARS + 1)
    centres = np.column_stack([x0 + a * np.cos(psi), np.zeros_like(psi), zc + b * np.sin(psi)])
    normals = np.column_stack([np.cos(psi) / a, np.zeros_like(psi), np.sin(psi) / b])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return _bar(centres, normals, th, w)


def _union(meshes: Sequence[trimesh.Trimesh]) -> trimesh.Trimesh:
    return trimesh.boolean.union(list(meshes), engine="manifold")


def _hull(points: np.ndarray) -> trimesh.Trimesh:
    return trimesh.convex.convex_hull(points)


def _shrunk(points: np.ndarray, margin: float = HULL_MARGIN_M) -> np.ndarray:
    """Vertices of the hull of ``points`` with every face moved ``margin`` inwards.

    Bullet collides a convex hull grown by its collision margin; shrinking the hull first
    makes the collided surface the mesh's (edges rounded by the margin), so objects rest on
    their face instead of ``margin`` above it. A part thinner than two margins (a 2 mm lip
    chamfer) shrinks by half its centroid's depth instead.
    """
    hull = scipy.spatial.ConvexHull(points)
    planes = hull.equations.copy()  # n·x + d <= 0 inside, n outward unit
    inside = points[hull.vertices].mean(axis=0)
    depth = -float(np.max(planes[:, :3] @ inside + planes[:, 3]))
    planes[:, 3] += min(margin, 0.5 * depth)
    return scipy.spatial.HalfspaceIntersection(planes, inside).intersections


def _mug(p: Mapping[str, Any]) -> tuple[trimesh.Trimesh, list[np.ndarray]]:
    mesh, parts = _vessel({**p, "profile": "linear", "segments": 1})
    if p.get("handle"):
        handle = _handle_parts(p)
        mesh = _union([mesh, *(_hull(h) for h in handle)])
        parts += handle
    return mesh, parts


def _bottle_curve(p: Mapping[str, Any]) -> np.ndarray:
    R, H, zs, hs, rn = p["radius"], p["height"], p["shoulder_z"], p["shoulder_height"], p["neck_radius"]
    c, c2 = 0.004, 0.002  # bottom and lip chamfers [m]
    if not (c < zs and zs + hs < H - c2 and c2 < rn < R):
        raise ObjectError(f"bad bottle recipe {dict(p)}: need neck_radius < radius, shoulder below the top")
    phi = np.linspace(0.0, math.pi / 2, 5)
    shoulder = np.column_stack([rn + (R - rn) * np.cos(phi), zs + hs * np.sin(phi)])
    return np.array([(R - c, 0.0), (R, c), *shoulder, (rn, H - c2), (rn - c2, H)])


def _bottle(p: Mapping[str, Any]) -> tuple[trimesh.Trimesh, list[np.ndarray]]:
    curve = _bottle_curve(p)
    mesh = _revolve([(0.0, 0.0), *curve, (0.0, p["height"])])
    parts = _frustum_parts(curve)
    scale = np.array([1.0, float(p.get("scale_y", 1.0)), 1.0])
    mesh.apply_scale(scale)
    return mesh, [q * scale for q in parts]


def _ball(p: Mapping[str, Any]):
    r, sz = p["diameter"] / 2, float(p.get("scale_z", 1.0))
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=r)
    mesh.apply_scale([1.0, 1.0, sz])
    mesh.apply_translation([0.0, 0.0, r * sz])
    if sz == 1.0:
        return mesh, {"type": "sphere", "radius": r, "center": [0.0, 0.0, r]}
    return mesh, [mesh.vertices.copy()]  # a spheroid is convex: its own hull


def _box(p: Mapping[str, Any]):
    ext = [float(e) for e in p["extents"]]
    mesh = trimesh.creation.box(extents=ext)
    mesh.apply_translation([0.0, 0.0, ext[2] / 2])
    return mesh, {"type": "box", "half_extents": [e / 2 for e in ext], "center": [0.0, 0.0, ext[2] / 2]}


def _tool_parts(p: Mapping[str, Any]) -> list[np.ndarray]:
    parts = []
    for q in p["parts"]:
        x = np.array([q["x0"], q["x1"]], dtype=float)
        if q["shape"] == "prism":  # regular n-gon across its flats = width, a flat face down
            n = int(q["sides"])
            a = -math.pi / 2 + math.pi / n + np.arange(n) * (2 * math.pi / n)
            rc = q["width"] / (2 * math.cos(math.pi / n))
            yz = np.column_stack([rc * np.cos(a), q["width"] / 2 + rc * np.sin(a)])
        elif q["shape"] == "box":
            w, h = q["width"] / 2, q["height"]
            yz = np.array([(-w, 0.0), (w, 0.0), (w, h), (-w, h)])
        else:
            raise ObjectError(f"bad tool part shape {q['shape']!r}: valid shapes: prism, box")
        parts.append(np.array([(xi, y, z) for xi in x for y, z in yz]))
    allp = np.vstack(parts)
    shift = np.array([-(allp[:, 0].min() + allp[:, 0].max()) / 2, 0.0, 0.0])
    return [q + shift for q in parts]


def _tool(p: Mapping[str, Any]) -> tuple[trimesh.Trimesh, list[np.ndarray]]:
    parts = _tool_parts(p)
    return _union([_hull(q) for q in parts]), parts



_SIZE = {  # nominal (x, y, z) extents from a recipe, without building the mesh
    "bowl": lambda p: (2 * max(p["radius"], p["base_radius"]),) * 2 + (p["height"],),
    "mug": lambda p: ((max(p["radius"], p["base_radius"]) + (p["handle"]["outer_x"] if p.get("handle")
                       else max(p["radius"], p["base_radius"]))), 2 * max(p["radius"], p["base_radius"]),
                      p["height"]),
    "bottle": lambda p: (2 * p["radius"], 2 * p["radius"] * p.get("scale_y", 1.0), p["height"]),
    "ball": lambda p: (p["diameter"], p["diameter"], p["diameter"] * p.get("scale_z", 1.0)),
    "box": lambda p: tuple(p["extents"]),
    "tool": lambda p: tuple(np.ptp(np.vstack(_tool_parts(p)), axis=0)),
}
_BUILD = {"bowl": _vessel, "mug": _mug, "bottle": _bottle, "ball": _ball, "box": _box, "tool": _tool}
