"""The classical grasp policy: a phase machine (``policy``) over the target estimate
(``target``), the table's face (``table_face``), candidate planning and reach (``planning``)
and the lift path (``lift``); its settings in ``config``."""

from .config import CLASSICAL_ESTIMATORS, ESTIMATOR_OPTIONS, JAWS_SHUT, ClassicalConfig, Phase  # noqa: F401
from .policy import ClassicalGraspPolicy  # noqa: F401
