"""Measurement sequences: per-step, per-view pose measurements with the truth, as one ``.npz``.

What a learned fusion (``perception.tma``) is trained on: every high-level step of recorded
episodes, each view's :class:`~perception.pose.PoseMeasurement` (or its absence), what the
degradation did to that view, the arm-base pose (ego-motion), the true object pose (the
label) and what the recording estimator answered. ``devigrasp record-measurements`` writes
it; this module reads it without the simulator.

Schema (``SCHEMA``; ``N`` steps of all episodes end to end, ``V`` views, ``E`` episodes):

======================  ==================  =================================================
key                     shape, dtype        meaning
======================  ==================  =================================================
``views``               (V,) str            view names; ``view`` id = index here
``meas_valid``          (N, V) bool         the view gave a valid measurement this step
``meas_position``       (N, V, 3) float32   world position [m] of the object base (NaN: none)
``meas_yaw``            (N, V) float32      yaw [rad] modulo the symmetry (NaN: none)
``meas_cov``            (N, V, 4, 4) f32    covariance over (x, y, z, yaw) [m², rad²] (NaN)
``meas_residual``       (N, V) float32      RMS fit residual [m] (inf: none)
``meas_coverage``       (N, V) float32      silhouette coverage in [0, 1]
``meas_pixels``         (N, V) int32        target pixels used
``deg_dropout``         (N, V) bool         the mask dropout fired (privileged)
``deg_occlusion``       (N, V) bool         an occluder was drawn (privileged)
``deg_removed``         (N, V) int32        target pixels removed (privileged)
``deg_noisy``           (N, V) int32        target depth pixels given noise (privileged)
``step``                (N,) int32          high-level step of the episode (0 = reset)
``time``                (N,) float64        capture time [s]
``arm_base_world``      (N, 4, 4) float64   arm-base pose in the world (odometry)
``base_velocity``       (N, 2) float32      forward speed [m/s], yaw rate [rad/s]
``moving``              (N,) bool           the policy called the target moving (set_moving)
``object_position``     (N, 3) float64      true object base position [m] (label)
``object_yaw``          (N,) float64        true yaw [rad] about the vertical (label)
``est_valid``           (N,) bool           the recording estimator's estimate was valid
``est_position``        (N, 3) float32      its position [m] (NaN when None)
``est_yaw``             (N,) float32        its yaw [rad] (NaN when None)
``episode``             (N,) int32          episode index of the step
``ep_offset``           (E + 1,) int64      episode e is rows ep_offset[e]:ep_offset[e+1]
``ep_seed``             (E,) int64          episode seed
``ep_level``            (E,) str            degradation level
``ep_motion``           (E,) str            table motion: static, dq1, dq2
``ep_object``           (E,) str            object name
``ep_category``         (E,) str            object category
``ep_symmetry``         (E,) str            the model's symmetry (``perception.SYMMETRIES``)
``ep_success``          (E,) bool           the episode succeeded
``meta``                () str              JSON: command, estimator, terrain, schema version
======================  ==================  =================================================
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InvalidInputError

__all__ = ["SCHEMA", "SCHEMA_VERSION", "MeasurementSequences"]

SCHEMA_VERSION = 1

#: key → (shape with N/V/E/number entries, dtype kind) of a measurement-sequence file.
SCHEMA: dict[str, tuple[tuple, str]] = {
    "views": (("V",), "U"),
    "meas_valid": (("N", "V"), "b"),
    "meas_position": (("N", "V", 3), "f"),
    "meas_yaw": (("N", "V"), "f"),
    "meas_cov": (("N", "V", 4, 4), "f"),
    "meas_residual": (("N", "V"), "f"),
    "meas_coverage": (("N", "V"), "f"),
    "meas_pixels": (("N", "V"), "i"),
    "deg_dropout": (("N", "V"), "b"),
    "deg_occlusion": (("N", "V"), "b"),
    "deg_removed": (("N", "V"), "i"),
    "deg_noisy": (("N", "V"), "i"),
    "step": (("N",), "i"),
    "time": (("N",), "f"),
    "arm_base_world": (("N", 4, 4), "f"),
    "base_velocity": (("N", 2), "f"),
    "moving": (("N",), "b"),
    "object_position": (("N", 3), "f"),
    "object_yaw": (("N",), "f"),
    "est_valid": (("N",), "b"),
    "est_position": (("N", 3), "f"),
    "est_yaw": (("N",), "f"),
    "episode": (("N",), "i"),
    "ep_offset": (("E+1",), "i"),
    "ep_seed": (("E",), "i"),
    "ep_level": (("E",), "U"),
    "ep_motion": (("E",), "U"),
    "ep_object": (("E",), "U"),
    "ep_category": (("E",), "U"),
    "ep_symmetry": (("E",), "U"),
    "ep_success": (("E",), "b"),
    "meta": ((), "U"),
}


@dataclass(eq=False)
class MeasurementSequences:
    """The arrays of :data:`SCHEMA` (``arrays``), checked against it at construction."""

    arrays: dict

    def __post_init__(self) -> None:
        a = self.arrays
        missing = sorted(set(SCHEMA) - set(a))
        if missing:
            raise InvalidInputError(f"measurement sequences lack {missing}; the schema is perception.sequences.SCHEMA")
        n, v, e = len(a["step"]), len(a["views"]), len(a["ep_seed"])
        dims = {"N": n, "V": v, "E": e, "E+1": e + 1}
        for key, (shape, kind) in SCHEMA.items():
            arr = np.asarray(a[key])
            want = tuple(dims.get(d, d) for d in shape)
            if arr.shape != want:
                raise InvalidInputError(f"{key} has shape {arr.shape}, the schema wants {want} (N={n}, V={v}, E={e})")
            ok = arr.dtype.kind == kind or (kind == "i" and arr.dtype.kind == "u") or (kind == "U" and arr.dtype.kind == "O")
            if not ok:
                raise InvalidInputError(f"{key} has dtype {arr.dtype}, the schema wants kind {kind!r}")
        off = np.asarray(a["ep_offset"])
        if off[0] != 0 or off[-1] != n or np.any(np.diff(off) < 0):
            raise InvalidInputError(f"ep_offset must rise from 0 to N={n}, got {off.tolist()}")

    def __len__(self) -> int:
        return len(self.arrays["step"])

    @property
    def views(self) -> list[str]:
        return [str(x) for x in self.arrays["views"]]

    @property
    def n_episodes(self) -> int:
        return len(self.arrays["ep_seed"])

    @property
    def meta(self) -> dict:
        return json.loads(str(self.arrays["meta"]))

    def episode(self, e: int) -> dict:
        """Step arrays of episode ``e`` (views, per-episode fields as scalars)."""
        if not 0 <= e < self.n_episodes:
            raise InvalidInputError(f"episode {e} out of range: the file holds {self.n_episodes}")
        a = self.arrays
        lo, hi = int(a["ep_offset"][e]), int(a["ep_offset"][e + 1])
        out = {k: a[k][lo:hi] for k, (shape, _) in SCHEMA.items() if shape and shape[0] == "N"}
        for k, (shape, _) in SCHEMA.items():
            if shape == ("E",):
                out[k[3:]] = a[k][e].item()
        out["views"] = self.views
        return out

    def save(self, path) -> Path:
        """Write a compressed ``.npz``; returns its path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **{k: np.asarray(v) for k, v in self.arrays.items()})
        return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")

    @classmethod
    def load(cls, path) -> "MeasurementSequences":
        path = Path(path)
        if not path.is_file():
            raise InvalidInputError(f"no measurement-sequence file at {path} (write one with devigrasp record-measurements)")
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.get("meta", "{}")))
        if meta.get("schema_version") != SCHEMA_VERSION:
            raise InvalidInputError(f"{path}: schema version {meta.get('schema_version')!r}, this reader wants {SCHEMA_VERSION}")
        return cls(arrays)
