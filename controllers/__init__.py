"""Whole-body control for the Unitree B1 + Z1 on Placo and Pinocchio.

Imports no simulator: a bridge (``devigrasp.sim.bridge`` for PyBullet) fills a ``RobotState``
and applies the ``Actuation`` a controller returns.

- ``RobotModel`` (model.py): placo/Pinocchio model from the prepared URDF; the arm-base frame.
- ``RobotState`` (state.py): preallocated state the bridge writes.
- ``GaitConfig``, ``GaitScheduler``, ``FootholdPlanner``, ``swing_point`` (gait.py): trot/stand
  scheduling, Raibert footholds on a terrain height map, swing trajectories.
- ``WholeBodyQP``, ``WholeBodyController``, ``SafeHold`` (wbc.py): the placo ``DynamicsSolver``
  QP, the 100 Hz controller (``arm="qp"`` or ``arm="dls"``), the safe fallback.
- ``ArmKinematics``, ``DLSArmIK`` (dls.py): damped-least-squares arm IK (λ = 0.05).
- ``GripperController`` (gripper.py): bounded-force closing and hold detection.
- ``Command``, ``Actuation`` (command.py); errors rooted at ``ControllerError`` (errors.py).

``controllers.interface`` re-exports what a policy needs.
"""

from .command import Actuation, Command, CommandAccumulator
from .dls import ArmKinematics, DLSArmIK
from .errors import (
    ConfigError,
    ControllerError,
    FrameNotFound,
    NonFiniteState,
    QPFailure,
    TorqueLimitExceeded,
)
from .gait import FootholdPlanner, GaitConfig, GaitScheduler, flat_ground, swing_point
from .gripper import GripperConfig, GripperController, tip_aperture
from .model import RobotModel, RobotSpec, matrix_to_rpy, quat_to_matrix, rpy_to_matrix
from .state import RobotState
from .wbc import SafeHold, WBCConfig, WholeBodyController, WholeBodyQP

__all__ = [
    "Actuation", "ArmKinematics", "Command", "CommandAccumulator", "ConfigError", "ControllerError", "DLSArmIK",
    "FootholdPlanner", "FrameNotFound", "GaitConfig", "GaitScheduler", "GripperConfig",
    "GripperController", "NonFiniteState", "QPFailure", "RobotModel", "RobotSpec", "RobotState",
    "SafeHold", "TorqueLimitExceeded", "WBCConfig", "WholeBodyController", "WholeBodyQP",
    "flat_ground", "matrix_to_rpy", "quat_to_matrix", "rpy_to_matrix", "swing_point",
]
