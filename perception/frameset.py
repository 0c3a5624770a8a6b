"""Recorded camera frames with the true object pose: real renders for tests and evaluation.

A :class:`FrameSet` holds degraded :class:`~perception.frame.CameraFrame` observations of one
target object each, as a policy saw them, with the truth a test needs: the 4x4 pose of the
object frame in the world (z up, z = 0 the object's resting face), the table-top height, the
object's mesh and bounding box in its object frame, and which degradation operators fired
(:class:`~perception.degrade.DegradationInfo`). The simulator writes them (``devigrasp
frames``); this module reads them with numpy alone, so the perception package is tested on
real renders without importing a simulator::

    from perception.frameset import FrameSet

    fs = FrameSet.load("tests/data/frames.npz")
    for rec in fs.select(category="mug", level="hard", view="wrist"):
        rec.frame, rec.T_world_object, fs.meshes[rec.object]

The file is one ``np.savez_compressed`` archive (:data:`FORMAT_VERSION`): per-record arrays
stacked along the first axis (masks bit-packed, depth as float16 by default), strings as
unicode arrays, meshes concatenated with per-object vertex and face counts. No pickles.
"""

from __future__ import annotations

import json
import os
import uuid
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from . import _validate as _v
from .degrade import DegradationInfo
from .errors import InvalidInputError, InvalidTypeError, PerceptionError
from .frame import CameraFrame, _real_matrix

__all__ = ["FORMAT", "FORMAT_VERSION", "DEPTH_DTYPES", "FrameRecord", "FrameSet"]

#: Value of the archive's ``format`` key.
FORMAT = "devigrasp-frameset"
#: Version of the archive layout; :meth:`FrameSet.load` refuses any other.
FORMAT_VERSION = 1
#: Depth storage types :meth:`FrameSet.save` accepts. float16 keeps ~1 mm at 1-2 m (its
#: spacing is 2**-10 of the value's power of two), well under the benchmark's depth noise.
DEPTH_DTYPES = ("float16", "float32")

_RECORD_KEYS = {
    # key: (dtype kind(s), trailing shape; None = from image_shape)
    "mask_bits": ("u", None),
    "depth": ("f", None),
    "K": ("f", (3, 3)),
    "T_world_camera": ("f", (4, 4)),
    "T_world_object": ("f", (4, 4)),
    "view": ("U", ()),
    "time": ("f", ()),
    "object": ("U", ()),
    "category": ("U", ()),
    "level": ("U", ()),
    "seed": ("i", ()),
    "step": ("i", ()),
    "table_height": ("f", ()),
    "deg_dropout": ("b", ()),
    "deg_occlusion": ("b", ()),
    "deg_occlusion_rect": ("i", (4,)),
    "deg_noisy_pixels": ("i", ()),
    "deg_removed_pixels": ("i", ()),
}
_OTHER_KEYS = ("format", "version", "image_shape", "meta_json", "mesh_names", "mesh_vertex_counts",
               "mesh_face_counts", "mesh_vertices", "mesh_faces", "size_names", "sizes")


def _rigid(name: str, T) -> np.ndarray:
    """``T`` as a float64 4x4 rigid transform (as ``CameraFrame`` checks its pose), or the error."""
    T = _real_matrix(name, T, (4, 4))
    R = T[:3, :3]
    if T[3, 0] != 0 or T[3, 1] != 0 or T[3, 2] != 0 or T[3, 3] != 1 or np.abs(R.T @ R - np.eye(3)).max() > 1e-5 \
            or np.linalg.det(R) < 0:
        raise InvalidInputError(f"{name} must be a rigid transform: a rotation block and last row [0, 0, 0, 1]")
    return T


def _name(field_name: str, value) -> str:
    if not isinstance(value, str) or not value:
        raise InvalidTypeError(f"{field_name} must be a non-empty str, got {value!r}")
    return value


@dataclass(frozen=True, eq=False)
class FrameRecord:
    """One recorded view at one step, with the truth.

    Attributes:
        frame: the degraded observation (mask, depth [m], K, T_world_camera, view, time [s]).
        T_world_object: (4, 4) float64 true pose of the object frame in the world (z up, z = 0
            the object's resting face, origin at its bottom centre).
        object: object name (a key of :attr:`FrameSet.meshes` / :attr:`FrameSet.sizes`).
        category: object category (``"bowl"``, ``"ball"``, ``"box"``, ``"bottle"``,
            ``"mug"``, ``"tool"``, or ``"user"``).
        level: degradation level name the frame was degraded with (``"none"``, ``"hard"``...).
        seed: episode seed (replays the episode and its degradation draws).
        step: high-level step index in the episode (>= 0).
        table_height: world z [m] of the table top.
        degradation: which operators fired on this frame; ``degradation.dropout`` marks a
            target that was in view but whose mask was removed.
    """

    frame: CameraFrame
    T_world_object: np.ndarray
    object: str
    category: str
    level: str
    seed: int
    step: int
    table_height: float
    degradation: DegradationInfo = field(default_factory=DegradationInfo)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not isinstance(self.frame, CameraFrame):
            raise InvalidTypeError(f"frame must be a CameraFrame, got {type(self.frame).__name__}")
        set_(self, "T_world_object", _rigid("T_world_object", self.T_world_object))
        for f in ("object", "category", "level"):
            _name(f, getattr(self, f))
        set_(self, "seed", _v.integer("seed", self.seed, lo=0))
        set_(self, "step", _v.integer("step", self.step, lo=0))
        set_(self, "table_height", _v.real("table_height", self.table_height))
        if not isinstance(self.degradation, DegradationInfo):
            raise InvalidTypeError(f"degradation must be a DegradationInfo, got {type(self.degradation).__name__}")

    @property
    def view(self) -> str | int:
        """The frame's camera name."""
        return self.frame.view


class FrameSet:
    """Recorded :class:`FrameRecord` s plus the meshes and sizes of their objects.

    Args:
        records: the frames, all of one image shape (H, W).
        meshes: object name -> ``(vertices (V, 3) float64 [m], faces (F, 3) int)`` in the
            object frame.
        sizes: object name -> (3,) bounding-box extent (x, y, z) [m] in the object frame.
        meta: JSON-serialisable provenance (the command that wrote it, its arguments...).

    Validated at construction: every record's object needs a size; meshes are optional.
    """

    def __init__(
        self,
        records=(),
        meshes: Mapping[str, tuple] | None = None,
        sizes: Mapping[str, Any] | None = None,
        meta: Mapping[str, Any] | None = None,
    ) -> None:
        self.records: list[FrameRecord] = list(records)
        for i, r in enumerate(self.records):
            if not isinstance(r, FrameRecord):
                raise InvalidTypeError(f"records[{i}] must be a FrameRecord, got {type(r).__name__}")
        self.meshes: dict[str, tuple[np.ndarray, np.ndarray]] = {
            _name("mesh name", k): _mesh(k, v) for k, v in (meshes or {}).items()}
        self.sizes: dict[str, np.ndarray] = {_name("size name", k): _size(k, v) for k, v in (sizes or {}).items()}
        self.meta: dict[str, Any] = dict(meta or {})
        try:
            json.dumps(self.meta)
        except (TypeError, ValueError) as exc:
            raise InvalidTypeError(f"meta must be JSON-serialisable: {exc}") from exc
        missing = sorted({r.object for r in self.records} - set(self.sizes))
        if missing:
            raise InvalidInputError(f"sizes lacks the recorded objects {missing}; it has {sorted(self.sizes)}")
        shapes = {r.frame.mask.shape for r in self.records}
        if len(shapes) > 1:
            raise InvalidInputError(f"all frames must have one image shape, got {sorted(shapes)}")

    # -- access ------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.records)

    def __iter__(self) -> Iterator[FrameRecord]:
        return iter(self.records)

    def __getitem__(self, i: int) -> FrameRecord:
        return self.records[i]

    def __repr__(self) -> str:
        return (f"FrameSet({len(self.records)} records, objects={sorted(self.sizes)}, "
                f"levels={self.values('level')})")

    @property
    def image_shape(self) -> tuple[int, int] | None:
        """(H, W) of every frame, or None for an empty set."""
        return tuple(self.records[0].frame.mask.shape) if self.records else None

    def values(self, attribute: str) -> list:
        """Sorted distinct values of a record attribute (``"level"``, ``"category"``, ``"view"``...)."""
        return sorted({getattr(r, attribute) for r in self.records}, key=str)

    def select(
        self,
        category: str | None = None,
        level: str | None = None,
        view: str | None = None,
        object: str | None = None,  # noqa: A002  (the record's field name)
        *,
        dropped: bool | None = None,
    ) -> list[FrameRecord]:
        """The records matching every given filter (None = any), in recording order.

        ``dropped=True`` keeps the frames whose mask the dropout removed, ``False`` the others.
        A value that no record has raises :class:`InvalidInputError` listing those present
        (a typo would otherwise select nothing and a test would pass vacuously).
        """
        wanted = {"category": category, "level": level, "view": view, "object": object}
        for key, value in wanted.items():
            if value is not None:
                present = self.values(key)
                if value not in present:
                    raise InvalidInputError(f"no record has {key} {value!r}; present: {present}")
        if dropped is not None and not isinstance(dropped, (bool, np.bool_)):
            raise InvalidTypeError(f"dropped must be True, False or None, got {dropped!r}")
        return [r for r in self.records
                if all(v is None or getattr(r, k) == v for k, v in wanted.items())
                and (dropped is None or r.degradation.dropout == bool(dropped))]

    def counts(self, *attributes: str) -> dict:
        """Number of records per value (tuple of values for several attributes)."""
        out: dict = {}
        for r in self.records:
            key = tuple(getattr(r, a) for a in attributes)
            key = key[0] if len(key) == 1 else key
            out[key] = out.get(key, 0) + 1
        return dict(sorted(out.items(), key=lambda kv: str(kv[0])))

    # -- file --------------------------------------------------------------------------
    def to_arrays(self, depth_dtype: str = "float16") -> dict[str, np.ndarray]:
        """The archive's arrays (what :meth:`save` writes)."""
        if depth_dtype not in DEPTH_DTYPES:
            raise InvalidInputError(f"depth_dtype must be one of {DEPTH_DTYPES}, got {depth_dtype!r}")
        recs = self.records
        H, W = self.image_shape or (0, 0)
        n = len(recs)
        arrays: dict[str, np.ndarray] = {
            "format": np.array(FORMAT),
            "version": np.array(FORMAT_VERSION, dtype=np.int64),
            "image_shape": np.array((H, W), dtype=np.int64),
            "meta_json": np.array(json.dumps(self.meta, sort_keys=True)),
        }
        masks = np.zeros((n, H * W), dtype=bool)
        depth = np.zeros((n, H, W), dtype=depth_dtype)
        for i, r in enumerate(recs):
            masks[i] = r.frame.mask.reshape(-1)
            with np.errstate(over="ignore"):  # depths past float16's 65504 read as inf: invalid either way
                depth[i] = r.frame.depth
        rect = [r.degradation.occlusion_rect or (-1, -1, -1, -1) for r in recs]
        arrays.update({
            "mask_bits": np.packbits(masks, axis=1),
            "depth": depth,
            "K": np.array([r.frame.K for r in recs], dtype=np.float64).reshape(n, 3, 3),
            "T_world_camera": np.array([r.frame.T_world_camera for r in recs], dtype=np.float64).reshape(n, 4, 4),
            "T_world_object": np.array([r.T_world_object for r in recs], dtype=np.float64).reshape(n, 4, 4),
            "view": _strings([str(r.frame.view) for r in recs]),
            "time": np.array([r.frame.time for r in recs], dtype=np.float64),
            "object": _strings([r.object for r in recs]),
            "category": _strings([r.category for r in recs]),
            "level": _strings([r.level for r in recs]),
            "seed": np.array([r.seed for r in recs], dtype=np.int64),
            "step": np.array([r.step for r in recs], dtype=np.int64),
            "table_height": np.array([r.table_height for r in recs], dtype=np.float64),
            "deg_dropout": np.array([r.degradation.dropout for r in recs], dtype=bool),
            "deg_occlusion": np.array([r.degradation.occlusion for r in recs], dtype=bool),
            "deg_occlusion_rect": np.array(rect, dtype=np.int32).reshape(n, 4),
            "deg_noisy_pixels": np.array([r.degradation.noisy_pixels for r in recs], dtype=np.int32),
            "deg_removed_pixels": np.array([r.degradation.removed_pixels for r in recs], dtype=np.int32),
        })
        names = sorted(self.meshes)
        arrays.update({
            "mesh_names": _strings(names),
            "mesh_vertex_counts": np.array([len(self.meshes[k][0]) for k in names], dtype=np.int64),
            "mesh_face_counts": np.array([len(self.meshes[k][1]) for k in names], dtype=np.int64),
            "mesh_vertices": np.concatenate([self.meshes[k][0] for k in names] or [np.zeros((0, 3))]),
            "mesh_faces": np.concatenate([self.meshes[k][1] for k in names] or [np.zeros((0, 3))]).astype(np.int32),
        })
        names = sorted(self.sizes)
        arrays["size_names"] = _strings(names)
        arrays["sizes"] = np.array([self.sizes[k] for k in names], dtype=np.float64).reshape(-1, 3)
        return arrays

    def save(self, path: str | os.PathLike, *, depth_dtype: str = "float16") -> Path:
        """Write the set to one compressed ``.npz`` at ``path`` (exactly that name).

        The archive is written to a temporary file beside ``path`` and moved into place, so
        ``path`` is either the old file or the complete new one, never half written.
        Returns the path.
        """
        path = Path(path)
        arrays = self.to_arrays(depth_dtype)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.parent / f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"
        try:
            with open(tmp, "xb") as f:  # the user's umask applies (mkstemp would make it 0600)
                np.savez_compressed(f, **arrays)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            raise
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "FrameSet":
        """Read a set written by :meth:`save`.

        Raises:
            FileNotFoundError: no file at ``path``.
            InvalidInputError: not a frame-set archive, another format version, a missing
                key, arrays whose shapes or types disagree, or a corrupt/truncated file; the
                message names the file and the problem.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no frame set at {path}")
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (zipfile.BadZipFile, zlib.error, EOFError, ValueError) as exc:
            raise InvalidInputError(f"{path}: not a readable .npz archive (corrupt or truncated?): {exc}") from exc
        try:
            return cls.from_arrays(data)
        except PerceptionError as exc:
            raise InvalidInputError(f"{path}: {exc}") from exc

    @classmethod
    def from_arrays(cls, data: Mapping[str, np.ndarray]) -> "FrameSet":
        """The set from the archive's arrays (see :meth:`to_arrays`), validated."""
        if "format" not in data or data["format"].shape != () or str(data["format"]) != FORMAT:
            raise InvalidInputError(f"not a frame set: key 'format' must be {FORMAT!r}")
        if "version" not in data:
            raise InvalidInputError("missing key 'version'")
        version = data["version"]
        if version.shape != () or version.dtype.kind not in "iu" or int(version) != FORMAT_VERSION:
            raise InvalidInputError(f"format version {version.tolist()!r} is not supported; this reader "
                                    f"reads version {FORMAT_VERSION} (re-record the set with this version)")
        missing = [k for k in (*_OTHER_KEYS, *_RECORD_KEYS) if k not in data]
        if missing:
            raise InvalidInputError(f"missing keys {missing}")
        shape = data["image_shape"]
        if shape.shape != (2,) or shape.dtype.kind not in "iu" or (shape < 0).any():
            raise InvalidInputError(f"image_shape must be (H, W), got {shape.tolist()}")
        H, W = (int(s) for s in shape)
        n = len(data["view"]) if data["view"].ndim == 1 else -1
        if n < 0:
            raise InvalidInputError(f"view must be a 1-D array, got shape {data['view'].shape}")
        trailing = {"mask_bits": ((H * W + 7) // 8,), "depth": (H, W)}
        for key, (kinds, tail) in _RECORD_KEYS.items():
            a = data[key]
            tail = trailing[key] if tail is None else tail
            if a.shape != (n, *tail):
                raise InvalidInputError(f"{key} has shape {a.shape}, expected {(n, *tail)} for {n} records")
            if a.dtype.kind not in kinds and not (kinds == "i" and a.dtype.kind == "u"):
                raise InvalidInputError(f"{key} has dtype {a.dtype}, expected kind {kinds!r}")
        if data["depth"].dtype not in (np.float16, np.float32, np.float64):
            raise InvalidInputError(f"depth has dtype {data['depth'].dtype}, expected float16/32/64")
        try:
            meta = json.loads(str(data["meta_json"]))
        except ValueError as exc:
            raise InvalidInputError(f"meta_json is not JSON: {exc}") from exc
        meshes = _read_meshes(data)
        size_names, sizes = data["size_names"], data["sizes"]
        if size_names.ndim != 1 or sizes.shape != (len(size_names), 3):
            raise InvalidInputError(f"sizes has shape {sizes.shape}, expected ({len(size_names)}, 3)")
        masks = np.unpackbits(data["mask_bits"], axis=1, count=H * W).astype(bool).reshape(n, H, W)
        depth = data["depth"]
        if depth.dtype == np.float16:
            depth = depth.astype(np.float32)
        records = []
        for i in range(n):
            rect = tuple(int(x) for x in data["deg_occlusion_rect"][i])
            info = DegradationInfo(
                dropout=bool(data["deg_dropout"][i]), occlusion=bool(data["deg_occlusion"][i]),
                occlusion_rect=None if rect[0] < 0 else rect,
                noisy_pixels=int(data["deg_noisy_pixels"][i]), removed_pixels=int(data["deg_removed_pixels"][i]))
            try:
                frame = CameraFrame(masks[i], depth[i], data["K"][i], data["T_world_camera"][i],
                                    view=str(data["view"][i]), time=float(data["time"][i]))
                records.append(FrameRecord(
                    frame, data["T_world_object"][i], str(data["object"][i]), str(data["category"][i]),
                    str(data["level"][i]), int(data["seed"][i]), int(data["step"][i]),
                    float(data["table_height"][i]), info))
            except PerceptionError as exc:
                raise InvalidInputError(f"record {i}: {exc}") from exc
        return cls(records, meshes, dict(zip((str(s) for s in size_names), sizes)), meta)


# -- helpers ---------------------------------------------------------------------------
def _strings(values: list[str]) -> np.ndarray:
    return np.array(values, dtype=str) if values else np.zeros(0, dtype="<U1")


def _mesh(name: str, mesh) -> tuple[np.ndarray, np.ndarray]:
    try:
        vertices, faces = mesh
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"meshes[{name!r}] must be (vertices, faces), got {type(mesh).__name__}") from exc
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or not np.isfinite(vertices).all():
        raise InvalidInputError(f"meshes[{name!r}] vertices must be finite (V, 3), got shape {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or (faces.size and faces.dtype.kind not in "iu"):
        raise InvalidInputError(f"meshes[{name!r}] faces must be integer (F, 3), got {faces.shape} {faces.dtype}")
    faces = faces.astype(np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise InvalidInputError(f"meshes[{name!r}] faces index vertices outside 0..{len(vertices) - 1}")
    return vertices, faces


def _size(name: str, size) -> np.ndarray:
    s = np.asarray(size, dtype=np.float64)
    if s.shape != (3,) or not np.isfinite(s).all() or (s < 0).any():
        raise InvalidInputError(f"sizes[{name!r}] must be 3 finite extents >= 0 [m], got {np.asarray(size).tolist()}")
    return s


def _read_meshes(data: Mapping[str, np.ndarray]) -> dict:
    names, nv, nf = data["mesh_names"], data["mesh_vertex_counts"], data["mesh_face_counts"]
    V, F = data["mesh_vertices"], data["mesh_faces"]
    m = len(names)
    if names.ndim != 1 or nv.shape != (m,) or nf.shape != (m,):
        raise InvalidInputError(f"mesh_names, mesh_vertex_counts and mesh_face_counts must be {m} long")
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 \
            or len(V) != int(nv.sum()) or len(F) != int(nf.sum()):
        raise InvalidInputError(f"mesh_vertices {V.shape} / mesh_faces {F.shape} do not add up to the "
                                f"counts ({int(nv.sum())}, {int(nf.sum())})")
    out = {}
    v0 = f0 = 0
    for name, a, b in zip(names, nv.tolist(), nf.tolist()):
        out[str(name)] = (V[v0:v0 + a].astype(np.float64), F[f0:f0 + b])
        v0, f0 = v0 + a, f0 + b
    return out

