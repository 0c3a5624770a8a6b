"""The controller interface a policy uses, in one import.

::

    from controllers.interface import Command, make_controller

    ctrl = make_controller(urdf_path, arm="qp")      # "qp": whole-body EE task; "dls": DLS IK arm
    ctrl.reset(state)                                # state: controllers.RobotState
    ctrl.set_command(Command(ee_pos=(0.45, 0, 0.0), ee_rpy=(0, 0.6, 0), gripper_closed=False,
                             v=0.1, omega=0.0))      # EE goal in the arm-base frame
    act = ctrl.step(state)                           # 100 Hz; act.tau, act.gripper_target
    ctrl.gripper_holding

The arm-base frame: origin at the Z1 mount (``link00``), z up, x along the trunk's heading
(yaw-aligned with the trunk, roll and pitch gravity-aligned); see ``controllers.model``.
"""

from __future__ import annotations

from ..command import Actuation, Command, CommandAccumulator
from ..errors import ControllerError, NonFiniteState, QPFailure, TorqueLimitExceeded
from ..gait import GaitConfig
from ..model import RobotModel, RobotSpec
from ..state import RobotState
from ..wbc import SafeHold, WBCConfig, WholeBodyController

ARM_CONTROLLERS = ("qp", "dls")


def make_controller(urdf_path, arm: str = "qp", **kwargs) -> WholeBodyController:
    """A ``WholeBodyController`` for the robot in ``urdf_path`` with the chosen arm controller."""
    return WholeBodyController(RobotModel(urdf_path), arm=arm, **kwargs)


__all__ = [
    "ARM_CONTROLLERS", "Actuation", "Command", "CommandAccumulator", "ControllerError", "GaitConfig", "NonFiniteState",
    "QPFailure", "RobotModel", "RobotSpec", "RobotState", "SafeHold", "TorqueLimitExceeded",
    "WBCConfig", "WholeBodyController", "make_controller",
]
