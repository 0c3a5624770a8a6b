"""The DeViGrasp-Bench task: reset, the 9-D command, success (``grasp_task``) and its
Gymnasium environment (``env``, imported on its own: it needs ``gymnasium``)."""

from .grasp_task import (  # noqa: F401
    ACTION_SCALE,
    FAILURE_REASONS,
    GraspTask,
    StepObservation,
    StepResult,
    TaskConfig,
    TaskError,
    denormalize_action,
    gripper_open_angle,
    normalize_action,
)
