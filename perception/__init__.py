"""Degraded-vision target estimation: degradations, descriptors, Target Hold Memory,
recovery and estimator baselines.

numpy, opencv, filterpy and scipy only: no simulator, no torch. A robot uses it like this::

    from perception import CameraFrame, Degrader, make_estimator

    est = make_estimator("thm")                      # or "raw", "ema", "kalman" ("tma": perception.tma)
    frames = [CameraFrame(mask, depth, K, T_world_camera, view="forward", time=t), ...]
    estimate = est.update(frames, t)                 # world-frame TargetEstimate

A robot that knows the object's mesh feeds pose measurements instead (position and yaw)::

    from perception import ObjectModel, estimate_pose

    model = ObjectModel.from_mesh(vertices, faces)   # symmetry detected
    m = estimate_pose(frame, model, prior=estimate_of_last_step)   # PoseMeasurement
    estimate = est.update([m], t)                    # estimate.yaw modulo the symmetry

See ``examples/perception_on_your_robot.py``, ``python -m perception.evaluate`` and
``python -m perception.bench``.
"""

from .degrade import (
    DEPTH_UNITS,
    INVALID_DEPTH,
    LEVELS,
    OPERATORS,
    DegradationInfo,
    DegradationLevel,
    Degrader,
    get_level,
)
from .descriptor import DescriptorConfig, ReliabilityTerms, ViewObservation, describe_view
from .errors import InvalidInputError, InvalidTypeError, PerceptionError
from .estimators import (
    CHI2_3DOF_95,
    CHI2_3DOF_99,
    ESTIMATORS,
    EmaEstimator,
    Estimator,
    KalmanEstimator,
    RawEstimator,
    TargetEstimate,
    ThmEstimator,
    YawTrack,
    make_estimator,
    pose_observation,
)
from .frame import MAX_VALID_DEPTH, CameraFrame, backproject, default_intrinsics, look_at, point_visibility
from .memory import Hypothesis, RecoveryOutput, TargetHoldMemory, TargetRecovery
from .frameset import FrameRecord, FrameSet
from . import tma as _tma
from .estimators import MISSING_BACKENDS as _MISSING_BACKENDS
from .pose import (
    SYMMETRIES,
    ObjectModel,
    PoseError,
    PoseMeasurement,
    SupportPlane,
    estimate_pose,
    estimate_support,
    pose_error,
)

# the learned fusion runs where onnxruntime does (the ``onnx`` extra)
if _tma.TMA_AVAILABLE:
    ESTIMATORS["tma"] = _tma.TmaEstimator
else:
    _MISSING_BACKENDS["tma"] = f"onnxruntime ({_tma.INSTALL_HINT})"

__all__ = [
    "SYMMETRIES",
    "ObjectModel",
    "PoseError",
    "PoseMeasurement",
    "SupportPlane",
    "YawTrack",
    "estimate_pose",
    "estimate_support",
    "pose_error",
    "pose_observation",
    "CHI2_3DOF_95",
    "CHI2_3DOF_99",
    "DEPTH_UNITS",
    "ESTIMATORS",
    "INVALID_DEPTH",
    "LEVELS",
    "MAX_VALID_DEPTH",
    "OPERATORS",
    "CameraFrame",
    "DegradationInfo",
    "DegradationLevel",
    "Degrader",
    "DescriptorConfig",
    "EmaEstimator",
    "Estimator",
    "Hypothesis",
    "InvalidInputError",
    "InvalidTypeError",
    "KalmanEstimator",
    "PerceptionError",
    "RawEstimator",
    "RecoveryOutput",
    "ReliabilityTerms",
    "TargetEstimate",
    "TargetHoldMemory",
    "TargetRecovery",
    "ThmEstimator",
    "ViewObservation",
    "backproject",
    "default_intrinsics",
    "describe_view",
    "get_level",
    "look_at",
    "make_estimator",
    "point_visibility",
    "FrameRecord",
    "FrameSet",
]
