"""Small argument checks shared by the perception modules (private)."""

from __future__ import annotations

import math
import numbers

import numpy as np

from .errors import InvalidInputError, InvalidTypeError

#: Depths above this [m] are treated as invalid (sensor garbage), like NaN, inf and <= 0.
MAX_VALID_DEPTH = 1.0e4


def real(name: str, value, *, lo: float | None = None, hi: float | None = None) -> float:
    """Return ``value`` as a finite float in [lo, hi], else raise a typed error naming it."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InvalidTypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise InvalidInputError(f"{name} must be finite, got {x!r}")
    if lo is not None and x < lo:
        raise InvalidInputError(f"{name} must be >= {lo}, got {x!r}")
    if hi is not None and x > hi:
        raise InvalidInputError(f"{name} must be <= {hi}, got {x!r}")
    return x


def integer(name: str, value, *, lo: int | None = None) -> int:
    """Return ``value`` as an int >= lo (bools refused), else raise a typed error naming it."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InvalidTypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    x = int(value)
    if lo is not None and x < lo:
        raise InvalidInputError(f"{name} must be >= {lo}, got {x!r}")
    return x


def mask_array(mask, name: str = "mask") -> np.ndarray:
    """A 2-D boolean mask. Boolean arrays pass through; integer arrays mean ``!= 0``."""
    if not isinstance(mask, np.ndarray):
        raise InvalidTypeError(f"{name} must be a numpy array of shape (H, W), got {type(mask).__name__}")
    if mask.ndim != 2 or mask.shape[0] < 1 or mask.shape[1] < 1:
        raise InvalidInputError(f"{name} must have shape (H, W) with H, W >= 1, got shape {mask.shape}")
    if mask.dtype == np.bool_:
        return mask
    if np.issubdtype(mask.dtype, np.integer):
        return mask != 0
    raise InvalidTypeError(
        f"{name} must be boolean (or integer, non-zero = target), got dtype {mask.dtype}"
    )


def depth_array(depth, shape: tuple[int, int], name: str = "depth") -> np.ndarray:
    """A 2-D floating depth image [m] of the given shape (NaN/inf/<=0 allowed: invalid)."""
    if not isinstance(depth, np.ndarray):
        raise InvalidTypeError(f"{name} must be a numpy array of shape (H, W), got {type(depth).__name__}")
    if depth.dtype not in (np.float32, np.float64, np.float16):
        raise InvalidTypeError(
            f"{name} must be a floating array in metres (float32 preferred), got dtype {depth.dtype}; "
            "convert e.g. uint16 millimetres with depth.astype(np.float32) / 1000"
        )
    if depth.shape != shape:
        raise InvalidInputError(f"{name} shape {depth.shape} must equal the mask shape {shape}")
    return depth


def point3(name: str, value) -> np.ndarray:
    """A finite 3-vector as float64."""
    try:
        p = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"{name} must be a 3-vector of numbers, got {value!r}") from exc
    if p.shape != (3,):
        raise InvalidInputError(f"{name} must have shape (3,), got {p.shape}")
    if not np.isfinite(p).all():
        raise InvalidInputError(f"{name} must be finite, got {p}")
    return p
