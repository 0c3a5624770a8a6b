"""Grasping the target: antipodal candidates (``candidates``, their pinch-frame conventions
and ``GraspSet`` in ``grasp_set``) cached per object (``cache``; ``python -m devigrasp.grasps``),
how the Z1 executes each category (``profiles``) and the fixed-base grasp lab that measures it
(``lab``; ``python -m devigrasp.grasps.lab``)."""

from .cache import grasps_for  # noqa: F401
from .grasp_set import GraspError, GraspSet, NoGraspFound, grasp_point_pose, pose_matrix  # noqa: F401
