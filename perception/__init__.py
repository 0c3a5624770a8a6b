"""Degraded-vision target estimation: degradations, descriptors, Target Hold Memory,
recovery and estimator baselines.

numpy, opencv, filterpy and scipy only: no simulator, no torch.
"""
