"""Degraded-vision target estimation: degradations, descriptors, Target Hold Memory,
recovery and estimator baselines.

numpy, opencv, filterpy and scipy only: no simulator, no torch. A robot uses it like this::

    from perception import CameraFrame, Degrader, make_estimator

    est = make_estimator("thm")                      # or "raw", "ema", "kalman"
    frames = [CameraFrame(mask, depth, K, T_world_camera, view="forward", time=t), ...]
    estimate = est.update(frames, t)                 # world-frame TargetEstimate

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
    make_estimator,
)
from .frame import MAX_VALID_DEPTH, CameraFrame, backproject, default_intrinsics, look_at, point_visibility
from .memory import Hypothesis, RecoveryOutput, TargetHoldMemory, TargetRecovery
from .frameset import FrameRecord, FrameSet

__all__ = [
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
