"""Grasping the target: antipodal candidates and their cache (``candidates``; ``python -m
devigrasp.grasps``), how the Z1 executes each category (``profiles``) and the fixed-base
grasp lab that measures it (``lab``; ``python -m devigrasp.grasps.lab``)."""
