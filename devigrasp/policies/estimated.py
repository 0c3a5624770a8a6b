"""A privileged learned policy deployed on a classical estimator's object pose.

``EstimatedPosePolicy(inner, estimator)`` is what ``devigrasp bench --policy teacher-<estimator>``
runs (``teacher-thm``, ``teacher-kalman``…): the teacher network, whose only privileged inputs
are the object's pose and the table's height, sees instead what the named estimator of the
classical policy makes of the degraded views. It measures how much of the teacher survives
without its privileged pose, the teacher–student gap with the perception pipeline held fixed.

How the estimate is made: a ``ClassicalGraspPolicy(estimator)`` runs alongside on every
observation and its commands are discarded. Its object estimate (``object_world``: the
``perception`` estimator's fusion of the views' model pose fits, on the table top seen around
the object) replaces
``obs.object_pose_world``, and the estimate's base height replaces ``obs.table_height``. The
table's front face (``obs.table_front_x``, read by a teacher trained with ``table_face``) is
withheld. Nothing else of the observation is privileged for the teacher (``learning.features``).

Two rules, both the classical policy's own:

- **Hold the estimate while the hand works.** Once the teacher's gate is open (or its jaws
  latched), the pose it sees is held until the estimate moves more than the classical
  ``replan_distance`` (3 cm) from it; the classical policy re-plans on the same test. A
  degraded estimate jitters by about a centimetre from step to step, and the teacher's
  "arrived" tests (the goal within 1 mm of the pointed pre-grasp) never pass on a target that
  moves under them.
- **No estimate yet, no teacher.** Until the estimator has seen the target once, the classical
  policy's own command drives (it stops, looks, and backs off to bring a target into view).
  ``classical_steps`` counts those steps.

A pointer student may also hand its free arm to the estimator
(``learning.student.StudentConfig.free_arm``): while its gate is shut and its jaws open, the
hand's goal follows the classical policy's command (always, or until its gate first opens).

The pointer student (``learning.policies.PointerStudentPolicy``, ``devigrasp bench --policy
student`` with a pointer checkpoint) runs behind the same wrapper with ``hold="always"``: the
estimate is held until it moves 3 cm whatever the hand does, so that the candidates it sees do
not depend on who drives (its DAgger rollouts record them while the expert drives). Before a
first estimate its visual memory still sees every step (``observe``).

The teacher runs with ``hold_open``: its jaws stay as open as at the pre-grasp until its close
rule shuts them. Its own command closes them gradually on the way in, which on an estimate a
centimetre off lands a jaw on a small object's top.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np

from .classical import CLASSICAL_ESTIMATORS, ClassicalGraspPolicy

ESTIMATED_TEACHER_ESTIMATORS = tuple(e for e in CLASSICAL_ESTIMATORS if e not in ("oracle", "tma"))
"""The estimators a ``teacher-<estimator>`` policy can run on (``oracle``'s pose is the true one)."""


class EstimatedPosePolicy:
    """``reset(obs, grasps, object_size, com=None)`` and ``act(obs)`` like the policies it
    wraps; ``inner`` is a ``learning.policies.TeacherPolicy`` (anything with ``reset``,
    ``act`` and an ``engaged`` flag: the hand committed to a candidate or the jaws latched)."""

    HOLDS = ("engaged", "always")

    def __init__(self, inner, estimator: str = "thm", urdf_path=None, hold: str = "engaged", name=None,
                 config=None):
        if estimator not in ESTIMATED_TEACHER_ESTIMATORS:
            raise ValueError(f"unknown estimator {estimator!r} for a policy on estimated poses; "
                             f"valid: {', '.join(ESTIMATED_TEACHER_ESTIMATORS)}")
        if hold not in self.HOLDS:
            raise ValueError(f"unknown hold {hold!r}; valid: {', '.join(self.HOLDS)}")
        self.inner = inner
        if hasattr(inner, "hold_open"):
            inner.hold_open = True
        self.estimator = ClassicalGraspPolicy(estimator, config, urdf_path=urdf_path)
        self.hold = hold
        self.estimator_name = f"teacher-{estimator}"
        self.name = name or self.estimator_name
        self.held = None
        self.classical_steps = 0
        self.engaged_once = False
        self.estimated = False
        """The last ``act`` ran the inner policy on an estimate (False: the estimator's own
        command drove, no estimate yet)."""
        self.estimator_command = None
        """The classical policy's command of the last ``act`` (a DAgger label, ``labeler: thm``)."""

    @property
    def log(self) -> list[str]:
        """The estimator's last lines, then the teacher's (a record keeps the tail)."""
        lines = [f"estimator: {line}" for line in self.estimator.log[-5:]]
        if self.classical_steps:
            lines.append(f"{self.classical_steps} steps before a first estimate, driven by the classical policy")
        return lines + list(self.inner.log)

    def reset(self, obs, grasps, object_size, com=None) -> None:
        self.inner.reset(obs, grasps, object_size, com=com)
        self.estimator.reset(obs, grasps, object_size, com=com)
        self.held = None
        self.classical_steps = 0
        self.estimated = False
        self.engaged_once = False

    def act(self, obs) -> np.ndarray:
        a = self.estimator_command = self.estimator.act(obs)
        T = self.estimator.object_world
        self.estimated = T is not None
        if T is None:
            self.classical_steps += 1
            if hasattr(self.inner, "observe"):
                self.inner.observe(obs)
            return a
        held = self.held
        free = self.hold == "engaged" and not self.inner.engaged
        if held is None or free or np.linalg.norm(T[:3, 3] - held[:3, 3]) > self.estimator.cfg.replan_distance:
            self.held = held = np.array(T, float)
        u = self.inner.act(with_pose(obs, held))
        # the inner policy's free_arm (learning.student.StudentConfig.free_arm; a teacher: "inner")
        free_arm = getattr(self.inner, "free_arm", "inner")
        self.engaged_once = self.engaged_once or self.inner.engaged
        if not self.inner.engaged and (free_arm == "estimator" or (free_arm == "approach" and not self.engaged_once)):
            u = np.array(u, float)
            u[:6] = a[:6]
        return u


def with_pose(obs, T_world_object: np.ndarray):
    """``obs`` with the object's pose and the table's height (its base) replaced, and the
    table's privileged front face (``TeacherConfig.table_face``) unknown."""
    changes = {"object_pose_world": T_world_object, "table_height": float(T_world_object[2, 3]),
               "table_front_x": float("nan")}
    if dataclasses.is_dataclass(obs):
        return dataclasses.replace(obs, **changes)
    out = copy.copy(obs)
    for key, value in changes.items():
        setattr(out, key, value)
    return out
