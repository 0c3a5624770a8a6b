"""DeViGrasp: quadruped mobile grasping under degraded vision.

The PyBullet world (Unitree B1 + Z1, terrains, table, objects, cameras), the
DeViGrasp-Bench task and its command line. The only package that imports
``pybullet``.
"""

__version__ = "0.1.0"
