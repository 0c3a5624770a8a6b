"""Camera frames and back-projection of the target to a 3-D point (DESIGN §4).

Conventions: OpenCV camera frame (x right, y down, z forward); ``depth`` is that z in metres;
pixel (u, v) = (column, row) with integer pixel centres; ``K`` the 3x3 pinhole matrix;
``T_world_camera`` the 4x4 pose mapping camera-frame points to the world.

A depth pixel is *valid* when it is finite and 0 < z <= :data:`MAX_VALID_DEPTH`; NaN, ±inf,
0 and negative values are all accepted as "no depth". Degradations write
:data:`~perception.degrade.INVALID_DEPTH` (0.0) into the pixels they remove.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _validate as _v
from ._validate import MAX_VALID_DEPTH
from .errors import InvalidInputError, InvalidTypeError

__all__ = [
    "DEFAULT_HEIGHT",
    "DEFAULT_HFOV_DEG",
    "DEFAULT_WIDTH",
    "MAX_VALID_DEPTH",
    "CameraFrame",
    "MaskStats",
    "backproject",
    "default_intrinsics",
    "look_at",
    "mask_stats",
    "point_visibility",
]

DEFAULT_WIDTH = 96
DEFAULT_HEIGHT = 54
DEFAULT_HFOV_DEG = 69.0


def default_intrinsics(
    width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT, hfov_deg: float = DEFAULT_HFOV_DEG
) -> np.ndarray:
    """Pinhole ``K`` with square pixels, principal point at the image centre.

    ``fx = fy = (W / 2) / tan(hfov / 2)``, ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2``.
    """
    width = _v.integer("width", width, lo=1)
    height = _v.integer("height", height, lo=1)
    hfov = _v.real("hfov_deg", hfov_deg, lo=1e-3, hi=179.0)
    f = (width / 2.0) / math.tan(math.radians(hfov) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_world_camera`` of an OpenCV camera at ``eye`` looking at ``target`` (world up ``up``)."""
    eye = _v.point3("eye", eye)
    target = _v.point3("target", target)
    up = _v.point3("up", up)
    z = target - eye
    n = np.linalg.norm(z)
    if n < 1e-12:
        raise InvalidInputError("look_at: eye and target coincide")
    z = z / n
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking along up: pick any perpendicular
        x = np.cross(z, np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def _real_matrix(name: str, value, shape: tuple[int, int]) -> np.ndarray:
    """``value`` as a finite real float64 array of ``shape``, or the matching error."""
    if not isinstance(value, np.ndarray):
        try:
            value = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InvalidTypeError(f"{name} must be a {shape[0]}x{shape[1]} numeric array, got {value!r}") from exc
    if value.shape != shape:
        raise InvalidInputError(f"{name} must have shape {shape}, got {value.shape}")
    if not np.issubdtype(value.dtype, np.number) or np.issubdtype(value.dtype, np.complexfloating):
        raise InvalidTypeError(f"{name} must be real, got dtype {value.dtype}")
    value = value.astype(np.float64, copy=False)
    if not np.isfinite(value).all():
        raise InvalidInputError(f"{name} must be finite, got {value.tolist()}")
    return value


def _check_K(K) -> np.ndarray:
    K = _real_matrix("K", K, (3, 3))
    if not (K[0, 0] > 0 and K[1, 1] > 0) or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise InvalidInputError(
            f"K must be an upper-triangular pinhole matrix [[fx,s,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0, got {K.tolist()}"
        )
    return K


def _check_T(T) -> np.ndarray:
    T = _real_matrix("T_world_camera", T, (4, 4))
    R = T[:3, :3]
    if T[3, 0] != 0 or T[3, 1] != 0 or T[3, 2] != 0 or T[3, 3] != 1 or np.abs(R.T @ R - np.eye(3)).max() > 1e-5:
        raise InvalidInputError(
            "T_world_camera must be a rigid transform: orthonormal rotation block and last row [0, 0, 0, 1]"
        )
    return T


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """One segmented mask-depth observation of the target from one camera.

    Attributes:
        mask: (H, W) bool target mask (integer arrays are accepted: non-zero = target).
        depth: (H, W) float depth [m] (float32 preferred); invalid pixels NaN/inf/<= 0.
        K: 3x3 pinhole intrinsics [px].
        T_world_camera: 4x4 pose, camera-frame points -> world.
        view: camera name (``"forward"``, ``"wrist"``, ...) or id.
        time: capture time [s].

    Validated at construction; raises :class:`~perception.errors.InvalidTypeError` or
    :class:`~perception.errors.InvalidInputError` naming the field.
    """

    mask: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_world_camera: np.ndarray
    view: str | int = "forward"
    time: float = 0.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        mask = _v.mask_array(self.mask)
        set_(self, "mask", mask)
        set_(self, "depth", _v.depth_array(self.depth, mask.shape))
        set_(self, "K", _check_K(self.K))
        set_(self, "T_world_camera", _check_T(self.T_world_camera))
        if not isinstance(self.view, str):
            if isinstance(self.view, bool) or not isinstance(self.view, (int, np.integer)) or self.view < 0:
                raise InvalidTypeError(f"view must be a name (str) or a non-negative int, got {self.view!r}")
        set_(self, "time", _v.real("time", self.time))

    @property
    def width(self) -> int:
        return int(self.mask.shape[1])

    @property
    def height(self) -> int:
        return int(self.mask.shape[0])

    def with_images(self, mask: np.ndarray, depth: np.ndarray) -> "CameraFrame":
        """The same camera and time with a new mask and depth (e.g. after degradation).

        Only the new images are validated (the camera already was), keeping this cheap.
        """
        mask = _v.mask_array(mask)
        depth = _v.depth_array(depth, mask.shape)
        return self._with_checked_images(mask, depth)

    def _with_checked_images(self, mask: np.ndarray, depth: np.ndarray) -> "CameraFrame":
        new = object.__new__(CameraFrame)
        set_ = object.__setattr__
        set_(new, "mask", mask)
        set_(new, "depth", depth)
        set_(new, "K", self.K)
        set_(new, "T_world_camera", self.T_world_camera)
        set_(new, "view", self.view)
        set_(new, "time", self.time)
        return new


@dataclass(slots=True)
class MaskStats:
    """Statistics of the target pixels of one frame (shared by backproject and describe).

    Attributes:
        n_mask: target pixels.
        n_valid: target pixels with valid depth.
        u, v: centroid [px] of the valid-depth target pixels (NaN-free; 0 when n_valid == 0).
        depth_median, depth_mean, depth_std: over the valid-depth target pixels [m] (0 if none).
    """

    n_mask: int
    n_valid: int
    u: float = 0.0
    v: float = 0.0
    depth_median: float = 0.0
    depth_mean: float = 0.0
    depth_std: float = 0.0


def mask_stats(frame: CameraFrame) -> MaskStats:
    """Count, centroid and depth statistics of the valid-depth target pixels of ``frame``."""
    mask = frame.mask
    idx = mask.reshape(-1).nonzero()[0]
    n_mask = int(idx.size)
    if n_mask == 0:
        return MaskStats(0, 0)
    z = frame.depth.reshape(-1)[idx]
    if z.min() > 0 and z.max() <= MAX_VALID_DEPTH:  # fast path: all valid (False if any NaN)
        n_valid = n_mask
    else:
        ok = (z > 0) & (z <= MAX_VALID_DEPTH)  # False for NaN, inf, 0, negatives
        n_valid = int(np.count_nonzero(ok))
        if n_valid == 0:
            return MaskStats(n_mask, 0)
        idx, z = idx[ok], z[ok]
    z = z.astype(np.float64)
    W = mask.shape[1]
    inv_n = 1.0 / n_valid
    sx = int((idx % W).sum())
    sy = (int(idx.sum()) - sx) // W
    mean = float(z.sum()) * inv_n
    var = max(float(z @ z) * inv_n - mean * mean, 0.0)
    k = n_valid // 2
    if n_valid % 2:
        med = float(np.partition(z, k)[k])
    else:
        part = np.partition(z, (k - 1, k))
        med = 0.5 * (float(part[k - 1]) + float(part[k]))
    return MaskStats(n_mask, n_valid, sx * inv_n, sy * inv_n, med, mean, math.sqrt(var))


def point_from_stats(frame: CameraFrame, stats: MaskStats, surface_offset: float = 0.0) -> np.ndarray | None:
    """World point at the stats' centroid ray and median depth (+ offset along the ray)."""
    if stats.n_valid == 0:
        return None
    (fx, s, cx), (_, fy, cy), _ = frame.K.tolist()
    y = (stats.v - cy) / fy
    x = (stats.u - cx - s * y) / fx
    z = stats.depth_median
    if surface_offset:
        z += surface_offset / math.sqrt(x * x + y * y + 1.0)
    x *= z
    y *= z
    (a, b, c, tx), (d, e, f, ty), (g, h, i, tz), _ = frame.T_world_camera.tolist()
    px = a * x + b * y + c * z + tx
    py = d * x + e * y + f * z + ty
    pz = g * x + h * y + i * z + tz
    if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
        return None
    return np.array((px, py, pz))


def backproject(
    frame: CameraFrame, *, min_pixels: int = 3, surface_offset: float = 0.0
) -> np.ndarray | None:
    """The target's 3-D world point [m] seen in ``frame``, or None.

    The point lies on the ray through the centroid of the valid-depth target pixels, at
    their **median** depth (robust to noise spikes and to a partly occluded silhouette),
    mapped to the world by ``T_world_camera``.

    Args:
        frame: the observation.
        min_pixels: fewer valid-depth target pixels than this give None.
        surface_offset: distance [m] added along the ray, from the visible surface towards
            the object's centre (e.g. ~0.7 x the radius of a ball); 0 keeps the surface point.

    Returns:
        float64 array (3,) in the world frame, or None when the target is not measurable
        (empty mask, too few valid depths, or a non-finite result).
    """
    if not isinstance(frame, CameraFrame):
        raise InvalidTypeError(f"frame must be a CameraFrame, got {type(frame).__name__}")
    min_pixels = _v.integer("min_pixels", min_pixels, lo=1)
    surface_offset = _v.real("surface_offset", surface_offset)
    stats = mask_stats(frame)
    if stats.n_valid < min_pixels:
        return None
    return point_from_stats(frame, stats, surface_offset)


def point_visibility(frame: CameraFrame, point_world, *, margin: float = 0.05, window: int = 1) -> str:
    """Whether ``frame``'s camera could see the world point ``point_world`` [m].

    The point is projected with ``K`` and ``T_world_camera``; the valid depths in the
    ``(2·window + 1)²`` pixels around its pixel decide:

    - ``"outside"``: behind the camera or off the image;
    - ``"occluded"``: their median is more than ``margin`` nearer than the point (something,
      e.g. the robot's own gripper, stands in front of it);
    - ``"visible"``: the line of sight is clear; a target missing from the mask there is a
      real loss (dropped mask, or the target moved);
    - ``"unknown"``: no valid depth around the pixel.

    A tracker uses it to tell a target hidden for a known reason (held through the
    occlusion) from one that is simply gone.
    """
    if not isinstance(frame, CameraFrame):
        raise InvalidTypeError(f"frame must be a CameraFrame, got {type(frame).__name__}")
    p = _v.point3("point_world", point_world)
    margin = _v.real("margin", margin, lo=0.0)
    window = _v.integer("window", window, lo=0)
    T = frame.T_world_camera
    pc = T[:3, :3].T @ (p - T[:3, 3])
    if pc[2] <= 1e-6:
        return "outside"
    uvw = frame.K @ pc
    u, v = uvw[0] / uvw[2], uvw[1] / uvw[2]
    H, W = frame.depth.shape
    iu, iv = int(round(u)), int(round(v))
    if not (0 <= iu < W and 0 <= iv < H):
        return "outside"
    patch = frame.depth[max(0, iv - window): iv + window + 1, max(0, iu - window): iu + window + 1]
    z = patch[np.isfinite(patch) & (patch > 0) & (patch <= MAX_VALID_DEPTH)]
    if z.size == 0:
        return "unknown"
    return "occluded" if float(np.median(z)) < pc[2] - margin else "visible"


