"""Policies that drive the DeViGrasp task: the classical grasp policy and, with the
``learning`` extra, the learned teacher and student."""

from .classical import CLASSICAL_ESTIMATORS, ClassicalConfig, ClassicalGraspPolicy, Phase  # noqa: F401
