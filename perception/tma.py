"""Temporal Memory Attention over pose measurements, run by ONNX Runtime (no torch).

A learned fusion of the last ``B`` per-view :class:`~perception.pose.PoseMeasurement` s and of
the estimates of classical estimators run on them (:class:`Hypotheses`: THM's held and
recovered hypotheses, a Kalman filter's): :class:`SlotBuffer` keeps the measurements (numpy)
and turns them and the hypotheses into the per-token features of :data:`FEATURES`; a network
trained in ``learning.tma_fusion`` and exported to ONNX attends over the filled tokens and
answers the object's position, yaw and their log-variances.
:class:`TmaEstimator` is that network behind the :class:`~perception.estimators.Estimator`
interface (``make_estimator("tma", model=PATH)``); it needs ``onnxruntime``
(``pip install -e ".[onnx]"``) and nothing else beyond numpy. Training builds its inputs with
the same :class:`SlotBuffer`, so the features a robot computes are the ones it was trained on.

Frames: positions are taken relative to the newest slot's position (the *anchor*), rotated
into the current arm-base yaw when the model uses ego-motion (``set_ego``), else the world's
axes; the network's position is an offset from the anchor in that frame.
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np

from .errors import InvalidInputError, PerceptionError
from .estimators import Estimator, TargetEstimate
from .object_model import symmetry_period
from .pose import PoseMeasurement

__all__ = ["FEATURES", "ONNX_FORMAT", "TMA_AVAILABLE", "INSTALL_HINT", "Hypotheses", "SlotBuffer", "TmaEstimator",
           "feature_names", "read_sidecar"]

INSTALL_HINT = 'pip install -e ".[onnx]"'
"""How to get the ONNX Runtime backend of the ``tma`` estimator."""

def _onnxruntime_installed() -> bool:
    try:
        return importlib.util.find_spec("onnxruntime") is not None
    except (ImportError, ValueError):  # blocked in sys.modules, or a broken install
        return False


TMA_AVAILABLE = _onnxruntime_installed()
"""onnxruntime is installed (checked without importing it)."""

ONNX_FORMAT = "devigrasp-tma-onnx/v1"
"""``format`` of the JSON sidecar (``MODEL.onnx.json``) that says how to feed an exported model."""

DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "assets" / "models" / "tma" / "tma.onnx"

FEATURES = (
    "dx", "dy", "dz",                 # slot position − anchor, in the frame [m]
    "rx", "ry", "rz",                 # slot position − arm base now, in the frame [m] (0 without ego)
    "yaw_cos", "yaw_sin",             # k·(yaw − frame yaw), k = 2π / symmetry period (0 for free)
    "log_var_x", "log_var_y", "log_var_z", "log_var_yaw",   # log of the covariance diagonal
    "residual_mm", "coverage", "log_pixels",
    "age",                            # high-level steps since the measurement
    "ego_dx", "ego_dy", "ego_dyaw",   # arm base then − arm base now, in the frame [m, rad] (0 without ego)
    "moving", "has_yaw",              # the caller's set_moving; the object has a yaw to fuse
)
"""Per-slot features before the view one-hot (``view_<name>``) that :func:`feature_names` appends."""

_VAR_FLOOR, _VAR_CEIL = 1e-8, 1e2
_RESIDUAL_CAP_MM = 100.0


def feature_names(views, hypotheses=()) -> list[str]:
    """The full feature list of a model over ``views`` and ``hypotheses`` (estimator names)."""
    return list(FEATURES) + [f"view_{v}" for v in views] + [f"hyp_{h}" for h in hypotheses]


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _yaw_of(T: np.ndarray) -> float:
    return math.atan2(T[1, 0], T[0, 0])


class SlotBuffer:
    """The last ``slots`` valid pose measurements of every view, newest first, and the tokens
    of the hypotheses (other estimators' estimates) that ride beside them.

    Args:
        slots: B, how many measurements the memory keeps (≥ 1).
        views: view names; a measurement's view must be one of them.
        hypotheses: H names of the estimators whose estimates are extra tokens (``features``'
            last H rows), in this order.
    """

    def __init__(self, slots: int, views, hypotheses=()) -> None:
        if not isinstance(slots, (int, np.integer)) or slots < 1:
            raise InvalidInputError(f"slots must be an integer >= 1, got {slots!r}")
        views = tuple(str(v) for v in views)
        if not views or len(set(views)) != len(views):
            raise InvalidInputError(f"views must be distinct names, got {views!r}")
        self.hypotheses = tuple(str(h) for h in hypotheses)
        self.slots, self.views = int(slots), views
        self.tokens = self.slots + len(self.hypotheses)
        self.n_features = len(FEATURES) + len(views) + len(self.hypotheses)
        self.reset()

    def reset(self) -> None:
        B = self.slots
        self._n = 0
        self._pos = np.zeros((B, 3))
        self._yaw = np.zeros(B)
        self._logvar = np.zeros((B, 4))
        self._fit = np.zeros((B, 3))  # residual [mm], coverage, log pixels
        self._step = np.zeros(B, dtype=np.int64)
        self._view = np.zeros(B, dtype=np.int64)
        self._ego = np.full((B, 4), np.nan)  # arm-base x, y, z, yaw at the measurement

    def __len__(self) -> int:
        return self._n

    def view_index(self, view) -> int:
        try:
            return self.views.index(str(view))
        except ValueError:
            raise InvalidInputError(f"measurement of view {view!r}; this memory knows views {list(self.views)}") from None

    def push(self, step: int, view: int, position, yaw: float, covariance, residual: float, coverage: float,
             pixels: int, arm_base_world=None) -> None:
        """Add one valid measurement taken at high-level ``step`` (the oldest slot drops out)."""
        p = np.asarray(position, dtype=float).reshape(-1)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise InvalidInputError(f"position must be 3 finite numbers [m], got {position!r}")
        if not math.isfinite(yaw):
            raise InvalidInputError(f"yaw must be finite [rad], got {yaw!r}")
        if not 0 <= view < len(self.views):
            raise InvalidInputError(f"view index {view} out of range for views {list(self.views)}")
        cov = np.full((4, 4), np.nan) if covariance is None else np.asarray(covariance, dtype=float)
        if cov.shape != (4, 4):
            raise InvalidInputError(f"covariance must be 4x4 over (x, y, z, yaw), got shape {cov.shape}")
        var = np.nan_to_num(np.diag(cov), nan=_VAR_CEIL, posinf=_VAR_CEIL)
        # newest first: shift the others one slot back
        for arr in (self._pos, self._yaw, self._logvar, self._fit, self._step, self._view, self._ego):
            arr[1:] = arr[:-1].copy()
        self._pos[0] = p
        self._yaw[0] = float(yaw)
        self._logvar[0] = np.log(np.clip(var, _VAR_FLOOR, _VAR_CEIL))
        res_mm = 1e3 * float(residual) if math.isfinite(residual) else _RESIDUAL_CAP_MM
        self._fit[0] = (min(res_mm, _RESIDUAL_CAP_MM), float(np.clip(coverage, 0.0, 1.0)), math.log1p(max(pixels, 0)))
        self._step[0] = int(step)
        self._view[0] = int(view)
        if arm_base_world is None:
            self._ego[0] = np.nan
        else:
            T = np.asarray(arm_base_world, dtype=float)
            self._ego[0] = (*T[:3, 3], _yaw_of(T))
        self._n = min(self._n + 1, self.slots)

    def push_measurement(self, step: int, m: PoseMeasurement, arm_base_world=None) -> None:
        """:meth:`push` of a valid :class:`PoseMeasurement` (an invalid one is ignored)."""
        if not m.valid or m.position is None:
            return
        self.push(step, self.view_index(m.view), m.position, m.yaw, m.covariance, m.residual, m.coverage,
                  m.n_pixels, arm_base_world)

    def newest_step(self) -> int | None:
        return int(self._step[0]) if self._n else None

    def features(self, step: int, period: float, moving: bool = False, arm_base_world=None, estimates=None):
        """Inputs of the network at high-level ``step``.

        Args:
            period: the object's yaw symmetry period [rad] (0: free about the vertical).
            moving: the caller's ``set_moving``.
            arm_base_world: the arm-base pose now (4×4), for a model with ego-motion; None:
                world axes and no ego features.
            estimates: one :class:`~perception.estimators.TargetEstimate` (or None) per
                hypothesis, this step's.

        Returns:
            ``(features (B + H, F) float32, mask (B + H,) float32, anchor (3,) [m], frame_yaw [rad])``;
            empty slots, and hypotheses without a valid estimate, have mask 0 and zero features.
        """
        B, n = self.slots, self._n
        feat = np.zeros((self.tokens, self.n_features), dtype=np.float32)
        mask = np.zeros(self.tokens, dtype=np.float32)
        if n == 0:
            return feat, mask, np.zeros(3), 0.0
        ego = arm_base_world is not None
        if ego:
            T = np.asarray(arm_base_world, dtype=float)
            if T.shape != (4, 4) or not np.isfinite(T).all():
                raise InvalidInputError(f"arm_base_world must be a finite 4x4 pose, got shape {T.shape}")
            frame_yaw, origin = _yaw_of(T), T[:3, 3]
        else:
            frame_yaw, origin = 0.0, None
        c, s = math.cos(frame_yaw), math.sin(frame_yaw)
        Rt = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world → frame
        anchor = self._pos[0].copy()
        pos = self._pos[:n]
        f = feat[:n]
        f[:, 0:3] = (pos - anchor) @ Rt.T
        if ego:
            f[:, 3:6] = (pos - origin) @ Rt.T
        if period > 0:
            k = 2 * math.pi / period
            a = k * (self._yaw[:n] - frame_yaw)
            f[:, 6], f[:, 7] = np.cos(a), np.sin(a)
        f[:, 8:12] = self._logvar[:n]
        f[:, 12:15] = self._fit[:n]
        f[:, 15] = step - self._step[:n]
        if ego:
            then = self._ego[:n]
            known = np.isfinite(then[:, 0])
            d = np.where(known[:, None], then[:, :3] - origin, 0.0) @ Rt.T
            f[:, 16:19] = np.column_stack([d[:, :2], [(_wrap(y - frame_yaw) if k_ else 0.0)
                                                      for y, k_ in zip(then[:, 3], known)]])
        f[:, 19] = float(bool(moving))
        f[:, 20] = float(period > 0)
        f[np.arange(n), len(FEATURES) + self._view[:n]] = 1.0
        mask[:n] = 1.0
        estimates = list(estimates or [])
        if len(estimates) != len(self.hypotheses):
            raise InvalidInputError(f"need one estimate per hypothesis {list(self.hypotheses)}, got {len(estimates)}")
        for j, est in enumerate(estimates):
            if est is None or not est.valid or est.position is None:
                continue
            r = B + j
            p = np.asarray(est.position, float)
            feat[r, 0:3] = (p - anchor) @ Rt.T
            if ego:
                feat[r, 3:6] = (p - origin) @ Rt.T
            if period > 0 and est.yaw is not None:
                a = 2 * math.pi / period * (est.yaw - frame_yaw)
                feat[r, 6], feat[r, 7] = math.cos(a), math.sin(a)
                if math.isfinite(est.yaw_std):
                    feat[r, 11] = math.log(min(max(est.yaw_std ** 2, _VAR_FLOOR), _VAR_CEIL))
            feat[r, 13] = float(np.clip(est.confidence, 0.0, 1.0))  # the coverage column: its confidence
            feat[r, 15] = est.age
            feat[r, 19] = float(bool(moving))
            feat[r, 20] = float(period > 0)
            feat[r, len(FEATURES) + len(self.views) + j] = 1.0
            mask[r] = 1.0
        return feat, mask, anchor, frame_yaw


class Hypotheses:
    """Estimators run beside the memory on the same measurements; their estimates are the
    network's hypothesis tokens (the paper's held and recovered target hypotheses: THM's).

    Args:
        spec: ``{estimator name: its keyword options}`` (``make_estimator``) in token order, or
            ``[[name, options], …]`` (what a model's sidecar holds: JSON keeps a list's order).
    """

    def __init__(self, spec=None) -> None:
        from .estimators import make_estimator

        spec = dict(spec.items() if isinstance(spec, dict) else (spec or []))
        if "tma" in spec:
            raise InvalidInputError("a TMA model cannot take itself as a hypothesis")
        self.names = tuple(spec)
        self.estimators = [make_estimator(name, **dict(opts or {})) for name, opts in spec.items()]

    def reset(self) -> None:
        for e in self.estimators:
            e.reset()

    def update(self, observations, time: float, moving: bool) -> list:
        """Each estimator's :class:`~perception.estimators.TargetEstimate` of this step."""
        out = []
        for e in self.estimators:
            e.set_moving(moving)
            out.append(e.update(observations, time))
        return out


def to_world(offset, yaw_cs, anchor, frame_yaw: float, period: float) -> tuple[np.ndarray, float]:
    """The network's outputs as a world position [m] and a yaw [rad] modulo ``period``."""
    c, s = math.cos(frame_yaw), math.sin(frame_yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    position = np.asarray(anchor, float) + R @ np.asarray(offset, float)
    if period <= 0:
        return position, 0.0
    k = 2 * math.pi / period
    yaw = math.atan2(float(yaw_cs[1]), float(yaw_cs[0])) / k + frame_yaw
    yaw = (yaw + period / 2) % period - period / 2
    return position, yaw


def read_sidecar(model) -> tuple[Path, dict]:
    """``(MODEL.onnx, its JSON sidecar)``, checked; clear errors for a missing or foreign file."""
    path = Path(model).expanduser()
    if path.suffix != ".onnx":
        raise InvalidInputError(f"model must be an .onnx file (with MODEL.onnx.json beside it), got {path}")
    side = path.with_name(path.name + ".json")
    if not path.is_file() or not side.is_file():
        raise InvalidInputError(
            f"no TMA model at {path} (it needs {path.name} and {side.name}); train and export one with "
            "devigrasp train tma --config configs/learning/tma_cpu.json --out DIR")
    doc = json.loads(side.read_text())
    if doc.get("format") != ONNX_FORMAT:
        raise InvalidInputError(f"{side} has format {doc.get('format')!r}, not {ONNX_FORMAT!r}")
    for key in ("slots", "views", "features", "ego"):
        if key not in doc:
            raise InvalidInputError(f"{side} lacks {key!r}")
    hyp = [h[0] for h in doc.get("hypotheses", [])]
    if list(doc["features"]) != feature_names(doc["views"], hyp):
        raise InvalidInputError(f"{side} lists features {doc['features']}; this runtime computes "
                                f"{feature_names(doc['views'], hyp)}")
    return path, doc


def _session(path: Path, threads: int):
    try:
        import onnxruntime as ort
    except ImportError as exc:
        raise PerceptionError(f"the tma estimator needs onnxruntime: {INSTALL_HINT} ({exc})") from exc
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])


class TmaEstimator(Estimator):
    """The learned TMA fusion of pose measurements (``make_estimator("tma", model=PATH)``).

    Feed it :class:`~perception.pose.PoseMeasurement` s (one per view, None for a view that
    gave nothing); a model trained with ego-motion also needs :meth:`set_ego` with the
    arm-base pose each step before :meth:`update`. The estimate's ``yaw`` (modulo the object's
    symmetry) is the ``yaw_from`` hypothesis's while it has one, else the network's; ``confidence`` is ``s² / (s² + mean positional variance)``.

    Args:
        model: the exported ``.onnx`` (its ``.onnx.json`` sidecar beside it).
        max_age: steps since the newest measurement for which the estimate stays valid (None:
            always).
        confidence_scale: s [m].
        threads: ONNX Runtime intra-op threads (1: one core).
        yaw_from: the hypothesis whose yaw the estimate takes while it has one (None, or a
            model without it: the network's yaw head, its weaker output,
            ``docs/results/archive/tma-fusion``).
    """

    name = "tma"
    yaw_mode = "latest"

    def __init__(self, *, model=DEFAULT_MODEL, max_age: int | None = None, confidence_scale: float = 0.05,
                 threads: int = 1, yaw_from: str | None = "thm", **kw) -> None:
        self.model_path, self.spec = read_sidecar(model)
        self.session = _session(self.model_path, int(threads))
        names = [i.name for i in self.session.get_inputs()]
        if names != ["features", "mask"]:
            raise InvalidInputError(f"{self.model_path} takes inputs {names}, not ['features', 'mask']")
        self.hypotheses = Hypotheses(self.spec.get("hypotheses", {}))
        self.buffer = SlotBuffer(int(self.spec["slots"]), self.spec["views"], self.hypotheses.names)
        self.uses_ego = bool(self.spec["ego"])
        if yaw_from is not None and yaw_from not in self.hypotheses.names:
            yaw_from = None  # a model without that hypothesis answers its own yaw
        self.yaw_from = yaw_from
        self.max_age = max_age
        self.confidence_scale = float(confidence_scale)
        super().__init__(**kw)

    def _reset(self) -> None:
        self.buffer.reset()
        self.hypotheses.reset()
        self._hyp_estimates: list = []
        self._ego_pose = None
        self._period: float | None = None
        self._step_meas: list[PoseMeasurement] = []
        self._net_yaw: float | None = None
        self.last_outputs = None

    def set_ego(self, arm_base_world) -> None:
        """The arm-base pose in the world (4×4) at this step's capture (odometry)."""
        T = np.asarray(arm_base_world, dtype=float)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise InvalidInputError(f"arm_base_world must be a finite 4x4 pose, got shape {T.shape}")
        self._ego_pose = T

    def observe(self, item, time: float):
        if item is not None and not isinstance(item, PoseMeasurement):
            raise InvalidInputError(f"the tma estimator fuses PoseMeasurements (or None), got {type(item).__name__}")
        if item is not None:
            self._step_meas.append(item)
        return super().observe(item, time)

    def update(self, observations, time: float) -> TargetEstimate:
        self._hyp_estimates = self.hypotheses.update(observations, time, self.moving)
        self._step_meas, self._net_yaw = [], None
        est = super().update(observations, time)
        if est.position is None:
            return est
        held = None
        if self.yaw_from is not None:
            held = self._hyp_estimates[self.hypotheses.names.index(self.yaw_from)]
        if held is not None and held.valid and held.yaw is not None:
            est.yaw, est.yaw_std = held.yaw, held.yaw_std
        elif self._net_yaw is not None:
            est.yaw = self._net_yaw
            est.yaw_std = self._yaw_std
        return est

    def _update(self, obs, dt):
        if self.uses_ego and self._ego_pose is None:
            raise InvalidInputError("this TMA model takes ego-motion: call set_ego(T_world_arm_base) each step "
                                    "before update")
        ego = self._ego_pose if self.uses_ego else None
        for m in self._step_meas:
            if m.valid and m.position is not None:
                if self._period is None:
                    self._period = symmetry_period(m.symmetry)
                self.buffer.push_measurement(self._step, m, ego)
        if not len(self.buffer):
            return TargetEstimate(None, 0.0, False, 0, "none")
        period = self._period or 0.0
        feat, mask, anchor, frame_yaw = self.buffer.features(self._step, period, self.moving, ego,
                                                             self._hyp_estimates)
        pos, yaw_cs, log_var = self.session.run(None, {"features": feat[None], "mask": mask[None]})
        self.last_outputs = (pos[0], yaw_cs[0], log_var[0])
        position, yaw = to_world(pos[0], yaw_cs[0], anchor, frame_yaw, period)
        var = np.exp(log_var[0].astype(float))
        self._net_yaw = yaw
        k = 2 * math.pi / period if period > 0 else 1.0
        self._yaw_std = 0.0 if period <= 0 else float(math.sqrt(var[3])) / k
        age = int(self._step - self.buffer.newest_step())
        s2 = self.confidence_scale ** 2
        conf = float(s2 / (s2 + var[:3].mean()))
        valid = self.max_age is None or age <= self.max_age
        return TargetEstimate(position, conf, valid, age, "current" if age == 0 else "tma")
