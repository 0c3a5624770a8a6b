"""``gymnasium.make("devigrasp.env:devigrasp/DeViGrasp-v0")``, the id with its module, as
older code wrote it; ``import devigrasp`` registers the plain ``devigrasp/DeViGrasp-v0``. The
environment lives in ``devigrasp.task.env``."""

from .task.env import DeViGraspEnv, register  # noqa: F401
