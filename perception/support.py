"""The surface an object rests on, read from the depth just outside its target masks."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from . import _validate as _v
from .errors import InvalidTypeError
from .frame import MAX_VALID_DEPTH, CameraFrame

_MIN_PIXELS = 3
"""Target pixels a view needs to say anything about the object."""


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
