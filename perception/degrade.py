"""The four controlled degradation operators of DeViGrasp-Bench (paper Table 1, DESIGN §5).

Per view per step a :class:`Degrader` applies, to the target mask and its segmented depth,

- **depth noise**: Gaussian noise on the *valid* target depth pixels (mask True and
  0 < depth <= MAX_VALID_DEPTH); see :class:`DegradationLevel` for the unit;
- **mask dropout**: with probability ``dropout_p`` the whole target mask and its segmented
  depth are removed;
- **occlusion**: with probability ``occlusion_p`` a rectangle whose sides are
  ``occlusion_size`` x the mask's bounding box, placed uniformly inside that bounding box, is
  removed from mask and depth;

and, separately, **jitter** (:meth:`Degrader.jitter`): per-axis Gaussian noise of std
``jitter_std`` [m], clipped per axis to ``±jitter_clip`` [m], on an estimated 3-D position.

Removed pixels get ``mask = False`` and ``depth = INVALID_DEPTH`` (0.0). Pixels outside the
input target mask are never changed by any operator.

Randomness is counter-based: each operator's draws come from a Philox stream whose key is
(seed, step) and whose counter's high words are (view id, operator id). So a run is
reproducible from its seed, any (step, view) can be replayed alone and in any order, and
switching one operator off (``operators=...`` or a zero parameter) leaves every other
operator's draws unchanged. Re-keying costs ~2 µs, far less than building a Generator from a
SeedSequence (~12 µs) and the reason each operator can have its own stream within the 50 µs per-view budget.
"""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass
from typing import Iterable, Mapping

import cv2
import numpy as np

from . import _validate as _v
from .errors import InvalidInputError, InvalidTypeError

__all__ = [
    "DEPTH_UNITS",
    "INVALID_DEPTH",
    "LEVELS",
    "OPERATORS",
    "VIEW_IDS",
    "DegradationInfo",
    "DegradationLevel",
    "Degrader",
    "LEVEL_KEYS",
    "get_level",
    "level_name",
    "parse_level",
    "view_id",
]

#: Depth value written into removed pixels (dropout, occlusion). 0.0 reads as "no return".
INVALID_DEPTH = 0.0

#: How ``DegradationLevel.depth_std`` is read (see the class docstring).
DEPTH_UNITS = ("relative", "m", "normalized")

#: Operator names and their fixed stream ids (part of the reproducibility contract).
OPERATORS: Mapping[str, int] = {"depth_noise": 1, "dropout": 2, "occlusion": 3, "jitter": 4}

#: Fixed stream ids of the named views; other names hash with CRC-32 (stable across runs).
VIEW_IDS: Mapping[str, int] = {"forward": 0, "wrist": 1, "estimate": 2}

_U64 = (1 << 64) - 1


def view_id(view: str | int) -> int:
    """Stream id of a view: ``VIEW_IDS`` for known names, CRC-32 for other names, ints as is."""
    if isinstance(view, str):
        known = VIEW_IDS.get(view)
        return known if known is not None else zlib.crc32(view.encode("utf-8")) + 16
    if isinstance(view, (int, np.integer)) and not isinstance(view, bool) and view >= 0:
        return int(view)
    raise InvalidTypeError(f"view must be a name (str) or a non-negative int, got {view!r}")


@dataclass(frozen=True)
class DegradationLevel:
    """One row of the paper's Table 1, validated at construction.

    Attributes:
        depth_std: std of the Gaussian depth noise, in ``depth_unit`` (>= 0).
        dropout_p: probability per view per step that the whole target mask is removed.
        occlusion_p: probability per view per step that an occluding rectangle is applied.
        occlusion_size: rectangle side as a fraction of the mask's bounding-box side, in [0, 1].
        jitter_std: per-axis std of the 3-D position jitter [m] (>= 0).
        jitter_clip: per-axis bound of the jitter [m] (>= 0).
        depth_unit: how ``depth_std`` is read; one of ``DEPTH_UNITS``:

            - ``"relative"`` (default): σ_z = depth_std · z, a fraction of each pixel's depth.
            - ``"m"``: σ_z = depth_std metres.
            - ``"normalized"``: σ_z = depth_std · (depth_range[1] − depth_range[0]), i.e. σ in
              units of the normalized depth used by the descriptor.

            The paper does not state the unit. Read as metres, Table 1's 0.30–0.45 exceed the
            wrist camera's ~0.3 m working distance, so noise would routinely flip depths
            negative; read as normalized depth over a 3 m range they would be ~1 m. As a
            fraction of depth the values are scale-free, the same for both cameras, and
            follow how stereo/ToF noise grows with range -- hence the default. Pass another
            unit to reproduce a different reading.
        depth_range: (near, far) [m]. Noisy depths are clipped to [near, MAX_VALID_DEPTH] so
            noise never turns a valid pixel invalid; ``far - near`` scales ``"normalized"``.
    """

    depth_std: float = 0.0
    dropout_p: float = 0.0
    occlusion_p: float = 0.0
    occlusion_size: float = 0.0
    jitter_std: float = 0.0
    jitter_clip: float = 0.0
    depth_unit: str = "relative"
    depth_range: tuple[float, float] = (0.05, 3.0)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "depth_std", _v.real("depth_std", self.depth_std, lo=0.0))
        set_(self, "dropout_p", _v.real("dropout_p", self.dropout_p, lo=0.0, hi=1.0))
        set_(self, "occlusion_p", _v.real("occlusion_p", self.occlusion_p, lo=0.0, hi=1.0))
        set_(self, "occlusion_size", _v.real("occlusion_size", self.occlusion_size, lo=0.0, hi=1.0))
        set_(self, "jitter_std", _v.real("jitter_std", self.jitter_std, lo=0.0))
        set_(self, "jitter_clip", _v.real("jitter_clip", self.jitter_clip, lo=0.0))
        if self.depth_unit not in DEPTH_UNITS:
            raise InvalidInputError(f"depth_unit must be one of {DEPTH_UNITS}, got {self.depth_unit!r}")
        try:
            near, far = self.depth_range
        except (TypeError, ValueError) as exc:
            raise InvalidTypeError(f"depth_range must be (near, far), got {self.depth_range!r}") from exc
        near = _v.real("depth_range[0]", near, lo=0.0)
        far = _v.real("depth_range[1]", far)
        if not far > near:
            raise InvalidInputError(f"depth_range must have far > near, got {(near, far)}")
        set_(self, "depth_range", (near, far))

    def to_dict(self) -> dict:
        """Plain JSON-serialisable dict (store it next to the results it produced)."""
        d = dataclasses.asdict(self)
        d["depth_range"] = list(self.depth_range)
        return d


#: Paper Table 1, plus ``"none"`` (no degradation).
LEVELS: Mapping[str, DegradationLevel] = {
    "none": DegradationLevel(),
    "easy": DegradationLevel(0.05, 0.10, 0.10, 0.25, 0.01, 0.03),
    "medium": DegradationLevel(0.15, 0.20, 0.20, 0.40, 0.02, 0.05),
    "difficult": DegradationLevel(0.30, 0.35, 0.30, 0.50, 0.04, 0.07),
    "hard": DegradationLevel(0.45, 0.50, 0.40, 0.60, 0.06, 0.09),
}


#: Short keys of a custom level string (``parse_level``) -> ``DegradationLevel`` fields.
LEVEL_KEYS: Mapping[str, str] = {
    "depth": "depth_std", "dropout": "dropout_p", "occ_p": "occlusion_p", "occ_s": "occlusion_size",
    "jitter": "jitter_std", "clip": "jitter_clip",
}


def parse_level(spec: str) -> DegradationLevel:
    """A custom level from ``"k=v,k=v,…"``, optionally after a named level to start from:
    ``"depth=0.3,dropout=0.35,occ_p=0.3,occ_s=0.5,jitter=0.04,clip=0.07"``, or
    ``"difficult,jitter=0"`` (``difficult`` without jitter). Keys: :data:`LEVEL_KEYS` (or the
    field names themselves); unnamed operators are off."""
    if not isinstance(spec, str) or not spec.strip():
        raise InvalidInputError(f"a custom level must be a non-empty 'k=v,…' string, got {spec!r}")
    parts = [p.strip() for p in spec.split(",") if p.strip()]
    base: dict = dataclasses.asdict(LEVELS["none"])
    if parts and "=" not in parts[0]:
        base = dataclasses.asdict(get_level(parts.pop(0)))
    fields = {f.name for f in dataclasses.fields(DegradationLevel)} - {"depth_unit", "depth_range"}
    for part in parts:
        key, sep, value = part.partition("=")
        key = key.strip().lower()
        name = LEVEL_KEYS.get(key, key)
        if not sep or name not in fields:
            raise InvalidInputError(
                f"bad custom level item {part!r} in {spec!r}: use k=v with k one of "
                f"{', '.join(LEVEL_KEYS)} (or {', '.join(sorted(fields))}), after an optional level "
                f"name ({', '.join(LEVELS)})")
        try:
            base[name] = float(value)
        except ValueError:
            raise InvalidInputError(f"custom level {spec!r}: {key} must be a number, got {value!r}") from None
    return DegradationLevel(**base)


def level_name(level: DegradationLevel) -> str:
    """The name of a level: its :data:`LEVELS` name, else its canonical ``k=v,…`` string
    (every short key, in :data:`LEVEL_KEYS` order) that :func:`parse_level` reads back."""
    for name, known in LEVELS.items():
        if known == level:
            return name
    return ",".join(f"{k}={getattr(level, f):g}" for k, f in LEVEL_KEYS.items())


def get_level(level: str | DegradationLevel) -> DegradationLevel:
    """A :class:`DegradationLevel` from itself, its name in :data:`LEVELS`, or a custom
    ``"k=v,…"`` string (:func:`parse_level`)."""
    if isinstance(level, DegradationLevel):
        return level
    if isinstance(level, str):
        if "=" in level:
            return parse_level(level)
        try:
            return LEVELS[level.lower()]
        except KeyError:
            raise InvalidInputError(
                f"unknown degradation level {level!r}; choose one of {', '.join(LEVELS)}, or a custom "
                f"'k=v,…' level with k one of {', '.join(LEVEL_KEYS)}") from None
    raise InvalidTypeError(f"level must be a DegradationLevel or a name in {list(LEVELS)}, got {level!r}")


@dataclass(slots=True)
class DegradationInfo:
    """What :meth:`Degrader.view` did to one view at one step.

    Attributes:
        dropout: the mask dropout fired (mask and segmented depth removed).
        occlusion: an occluding rectangle was applied (fired on a non-empty mask).
        occlusion_rect: ``(x, y, w, h)`` of the rectangle in pixels, or None.
        noisy_pixels: number of valid target depth pixels that received noise.
        removed_pixels: target pixels removed by dropout or occlusion.
    """

    dropout: bool = False
    occlusion: bool = False
    occlusion_rect: tuple[int, int, int, int] | None = None
    noisy_pixels: int = 0
    removed_pixels: int = 0


class Degrader:
    """Applies one :class:`DegradationLevel` reproducibly, per view per step.

    Args:
        level: a :class:`DegradationLevel` or its name in :data:`LEVELS`.
        seed: episode seed, a non-negative int (reduced modulo 2**64).
        operators: the operators to apply (names from :data:`OPERATORS`); default all. An
            operator left out draws nothing and changes nothing; the others' draws are
            unaffected.
    """

    def __init__(
        self,
        level: str | DegradationLevel = "none",
        seed: int = 0,
        *,
        operators: Iterable[str] | None = None,
    ) -> None:
        self.level = get_level(level)
        self.seed = _v.integer("seed", seed, lo=0) & _U64
        if operators is None:
            ops = frozenset(OPERATORS)
        else:
            if isinstance(operators, str):
                raise InvalidTypeError("operators must be an iterable of names, not a single string")
            ops = frozenset(operators)
            unknown = ops - set(OPERATORS)
            if unknown:
                raise InvalidInputError(f"unknown operators {sorted(unknown)}; choose from {list(OPERATORS)}")
        self.operators = ops
        self._bitgen = np.random.Philox(key=0)
        self._rng = np.random.Generator(self._bitgen)
        self._ctr = np.zeros(4, dtype=np.uint64)
        self._key = np.array([self.seed, 0], dtype=np.uint64)
        self._state = {
            "bit_generator": "Philox",
            "state": {"counter": self._ctr, "key": self._key},
            "buffer": np.zeros(4, dtype=np.uint64),
            "buffer_pos": 4,
            "has_uint32": 0,
            "uinteger": 0,
        }
        lv = self.level
        self._noise_on = "depth_noise" in ops and lv.depth_std > 0.0
        self._dropout_on = "dropout" in ops and lv.dropout_p > 0.0
        self._occl_on = "occlusion" in ops and lv.occlusion_p > 0.0 and lv.occlusion_size > 0.0
        self._jitter_on = "jitter" in ops and lv.jitter_std > 0.0 and lv.jitter_clip > 0.0
        near, far = lv.depth_range
        self._near = near
        if lv.depth_unit == "m":
            self._sigma_abs, self._sigma_rel = lv.depth_std, 0.0
        elif lv.depth_unit == "normalized":
            self._sigma_abs, self._sigma_rel = lv.depth_std * (far - near), 0.0
        else:
            self._sigma_abs, self._sigma_rel = 0.0, lv.depth_std

    def __repr__(self) -> str:
        return f"Degrader(level={self.level!r}, seed={self.seed}, operators={sorted(self.operators)})"

    # -- randomness ------------------------------------------------------------------
    def stream(self, step: int, view: str | int, operator: str) -> np.random.Generator:
        """The generator for (seed, step, view, operator), positioned at its start.

        The same Generator object is re-keyed on every call: draw from it before the next
        call. Exposed so tests (and users adding operators) can see the contract.
        """
        step = _v.integer("step", step, lo=0)
        try:
            op = OPERATORS[operator]
        except KeyError:
            raise InvalidInputError(f"unknown operator {operator!r}; choose from {list(OPERATORS)}") from None
        return self._keyed(step, view_id(view), op)

    def _keyed(self, step: int, vid: int, op: int) -> np.random.Generator:
        # Re-key the one Philox in place: key = (seed, step), counter = (0, 0, view, op).
        self._ctr[0] = 0
        self._ctr[1] = 0
        self._ctr[2] = vid & _U64
        self._ctr[3] = op
        self._key[1] = step & _U64
        self._bitgen.state = self._state
        return self._rng

    # -- operators -------------------------------------------------------------------
    def view(
        self, mask: np.ndarray, depth: np.ndarray, view: str | int, step: int
    ) -> tuple[np.ndarray, np.ndarray, DegradationInfo]:
        """Degrade one view at one step; inputs are not modified.

        Args:
            mask: (H, W) target mask, bool (or integer, non-zero = target).
            depth: (H, W) depth [m], float16/32/64; NaN, ±inf and <= 0 are invalid pixels.
            view: view name or id (keys the random streams).
            step: high-level step index >= 0 (keys the random streams).

        Returns:
            ``(mask, depth, info)``: new bool mask, new depth of the input dtype, and a
            :class:`DegradationInfo`.

        Raises:
            InvalidTypeError / InvalidInputError: bad dtype, shape, view or step.
        """
        mask = _v.mask_array(mask)
        depth = _v.depth_array(depth, mask.shape)
        if type(step) is not int or step < 0:
            step = _v.integer("step", step, lo=0)
        vid = view_id(view)
        out_mask = mask.copy()
        out_depth = depth.copy()
        if not (self._dropout_on or self._occl_on or self._noise_on):
            return out_mask, out_depth, DegradationInfo()
        idx = out_mask.reshape(-1).nonzero()[0]
        n_mask = int(idx.size)
        if n_mask == 0:
            return out_mask, out_depth, DegradationInfo()

        # Dropout first: when it fires the other operators would be overwritten anyway, so
        # they are skipped -- their draws live in their own streams, so nothing shifts.
        if self._dropout_on and self._keyed(step, vid, 2).random() < self.level.dropout_p:
            out_depth.reshape(-1)[idx] = INVALID_DEPTH
            out_mask[:] = False
            return out_mask, out_depth, DegradationInfo(dropout=True, removed_pixels=n_mask)

        noisy = 0
        if self._noise_on:
            flat = out_depth.reshape(-1)
            z = flat[idx].astype(np.float64)
            zmax = z.max()
            if not (z.min() > 0.0 and zmax <= _v.MAX_VALID_DEPTH):  # some invalid (or NaN)
                ok = (z > 0.0) & (z <= _v.MAX_VALID_DEPTH)
                idx, z = idx[ok], z[ok]
                zmax = z.max() if z.size else 0.0
            noisy = int(idx.size)
            if noisy:
                # One normal per valid target pixel in raster order, drawn before occlusion
                # removes any: a pixel's noise does not depend on the other operators.
                n = self._keyed(step, vid, 1).standard_normal(noisy)
                if self._sigma_rel:
                    n *= self._sigma_rel
                    n += 1.0
                    n *= z  # z * (1 + sigma_rel * n)
                else:
                    n *= self._sigma_abs
                    n += z
                np.maximum(n, self._near, out=n)
                if zmax * (1.0 + 9.0 * self._sigma_rel) + 9.0 * self._sigma_abs > _v.MAX_VALID_DEPTH:
                    np.minimum(n, _v.MAX_VALID_DEPTH, out=n)  # only for inputs near the limit
                flat[idx] = n

        occl = False
        rect = None
        removed = 0
        if self._occl_on:
            g = self._keyed(step, vid, 3)
            fire, ux, uy = g.random(3)
            if fire < self.level.occlusion_p:
                # Bounding box of the target mask.
                bx, by, bw, bh = cv2.boundingRect(out_mask.view(np.uint8))
                s = self.level.occlusion_size
                w = max(1, int(round(s * bw)))
                h = max(1, int(round(s * bh)))
                x0 = bx + min(int(ux * (bw - w + 1)), bw - w)
                y0 = by + min(int(uy * (bh - h + 1)), bh - h)
                sub = out_mask[y0 : y0 + h, x0 : x0 + w]
                removed = int(np.count_nonzero(sub))
                out_depth[y0 : y0 + h, x0 : x0 + w][sub] = INVALID_DEPTH
                sub[:] = False
                occl, rect = True, (x0, y0, w, h)
        return out_mask, out_depth, DegradationInfo(
            dropout=False, occlusion=occl, occlusion_rect=rect, noisy_pixels=noisy, removed_pixels=removed
        )

    def jitter(self, point, step: int, view: str | int = "estimate") -> np.ndarray | None:
        """Per-axis Gaussian jitter [m], clipped to ``±jitter_clip``, on a 3-D position.

        Args:
            point: finite 3-vector [m], or None (returned unchanged).
            step: high-level step index >= 0.
            view: which stream to use; ``"estimate"`` by default. Jitter each view's
                measured point with its own view name to perturb measurements independently.

        Returns:
            A new float64 array of shape (3,), or None when ``point`` is None.
        """
        if point is None:
            return None
        p = _v.point3("point", point)
        step = _v.integer("step", step, lo=0)
        vid = view_id(view)
        if not self._jitter_on:
            return p.copy()
        lv = self.level
        e = self._keyed(step, vid, 4).standard_normal(3) * lv.jitter_std
        return p + np.clip(e, -lv.jitter_clip, lv.jitter_clip)

    def frame(self, frame, step: int):
        """Degrade a :class:`~perception.frame.CameraFrame`; returns ``(frame, info)``."""
        from .frame import CameraFrame

        if not isinstance(frame, CameraFrame):
            raise InvalidTypeError(f"frame must be a CameraFrame, got {type(frame).__name__}")
        m, d, info = self.view(frame.mask, frame.depth, frame.view, step)
        return frame._with_checked_images(m, d), info  # view() returned checked arrays
