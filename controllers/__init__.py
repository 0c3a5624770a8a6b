"""Whole-body control for the Unitree B1 + Z1 on Placo and Pinocchio.

Imports no simulator: the simulator bridge (``devigrasp.bridge``) fills a
controller state and applies the torques this package returns.
"""
