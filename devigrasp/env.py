"""``gymnasium.make("devigrasp.env:devigrasp/DeViGrasp-v0")``: the import path the README
gives; the environment lives in ``devigrasp.task.env``."""

from .task.env import DeViGraspEnv, register  # noqa: F401
