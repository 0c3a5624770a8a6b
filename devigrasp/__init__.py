"""DeViGrasp: quadruped mobile grasping under degraded vision.

The PyBullet world (Unitree B1 + Z1, terrains, table, objects, cameras), the
DeViGrasp-Bench task and its command line. The only package that imports
``pybullet``.

``import devigrasp`` registers the Gymnasium environment ``ENV_ID`` by its entry point alone,
so ``gymnasium.make("devigrasp/DeViGrasp-v0")`` works and nothing heavy (PyBullet, the task)
loads before it is called.
"""

__version__ = "0.1.0"

ENV_ID = "devigrasp/DeViGrasp-v0"
"""The Gymnasium id of ``devigrasp.task.env.DeViGraspEnv``."""

ENV_ENTRY_POINT = "devigrasp.task.env:DeViGraspEnv"


def _register_env() -> None:
    """Register ``ENV_ID`` with Gymnasium (idempotent; nothing without Gymnasium)."""
    try:
        import gymnasium
    except ImportError:
        return
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point=ENV_ENTRY_POINT, max_episode_steps=None)


_register_env()
