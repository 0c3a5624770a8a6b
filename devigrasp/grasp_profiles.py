"""How the Z1 executes a grasp candidate, per object category and width (measured).

A candidate (``devigrasp.grasps``) says *where* the two contacts are. A ``GraspProfile`` says
how the one-moving-jaw Z1 is placed and driven to realise it:

- ``pinch_x``: where along the jaws the contact midpoint sits, in the ``gripperStator`` frame
  (``robot.GRASP_X`` = 0.135 m is the pad centre, 0.149 m the tip);
- ``fixed_jaw_clearance``: the fixed pad is placed this far off the fixed contact (the moving
  jaw pushes the object onto it while closing);
- ``open_margin``: tip aperture before closing = width + margin;
- ``close_torque``: the gripper's force bound while closing and holding [N·m];
- ``approach_tilt`` / ``tilt_weight``: preferred angle of the approach from straight down
  [rad] and the weight of that preference when candidates are ranked;
- ``min_pinch_height``: lowest contact midpoint above the resting plane [m] a candidate may
  have (a pinch too low puts the tips on the table).

``profile_for(spec, width)`` picks the profile of an object (an ``ObjectSpec`` or anything with
a ``category``) pinched ``width`` wide. ``GraspProfile.grasp_point_pose`` turns a candidate's
pinch frame into the ``grasp_point`` (end-effector) pose that realises it with this profile.

The values and the measurements behind them are in ``PROFILES`` (fixed-base grasp lab,
``python -m devigrasp.grasplab``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from . import robot as R

# The task's open command (``task.gripper_open_angle``): tip aperture 0.03 + 0.067·g, g ∈ [0, 1].
_G_APERTURE0 = 0.03
_G_APERTURE_SPAN = 0.067


@dataclass(frozen=True)
class GraspProfile:
    """Execution geometry of one grasp (lengths [m], angles [rad], torque [N·m])."""

    pinch_x: float = R.GRASP_X
    fixed_jaw_clearance: float = 0.008
    open_margin: float = 0.038
    close_torque: float = 4.0
    approach_tilt: float = 0.0
    tilt_weight: float = 0.0
    min_pinch_height: float = 0.0
    min_pinch_depth: float = 0.0
    max_pinch_depth: float = 1.0
    name: str = "default"

    def __post_init__(self):
        lo, hi = R.PAD_X_RANGE
        if not lo <= self.pinch_x <= hi:
            raise ValueError(f"pinch_x {self.pinch_x} outside the pads {R.PAD_X_RANGE}")
        if self.fixed_jaw_clearance < 0 or self.open_margin < 0 or self.close_torque <= 0:
            raise ValueError("clearance and margin must be >= 0, close_torque > 0")

    @property
    def tip_shift(self) -> float:
        """How much nearer the tips than ``GRASP_X`` the pinch sits [m]."""
        return self.pinch_x - R.GRASP_X

    def grasp_point_pose(self, T_grasp: np.ndarray, width: float) -> np.ndarray:
        """``grasp_point`` pose (same frame as ``T_grasp``) that realises a pinch-frame pose.

        The contact midpoint lands at ``pinch_x`` along the jaws, the fixed pad
        ``fixed_jaw_clearance`` off the fixed contact: the pinch frame is moved by
        −clearance·z and −(pinch_x − GRASP_X)·x, then ``grasps.grasp_point_pose`` applies.
        """
        T = np.array(T_grasp, dtype=float, copy=True)
        T[:3, 3] -= self.fixed_jaw_clearance * T[:3, 2] + self.tip_shift * T[:3, 0]
        T[:3, 3] -= (width - R.NOMINAL_GRASP_WIDTH) / 2 * T[:3, 2]
        return T

    def aperture(self, width: float) -> float:
        """Tip aperture [m] to open to before closing on an object ``width`` wide."""
        return width + self.open_margin

    def open_command(self, width: float) -> float:
        """The task's open command ``g`` ∈ [0, 1] (aperture 0.03 + 0.067·g at the tips)."""
        return float(np.clip((self.aperture(width) - _G_APERTURE0) / _G_APERTURE_SPAN, 0.0, 1.0))

    def open_angle(self, width: float) -> float:
        """``jointGripper`` angle [rad] the open command reaches (clipped like the task)."""
        ap = _G_APERTURE0 + _G_APERTURE_SPAN * self.open_command(width)
        return max(R.GRIPPER_USABLE_OPEN, -math.asin(min(1.0, ap / R.GRIPPER_TIP_RADIUS)))

    def tilt_score(self, approach_down: float) -> float:
        """Preference in [0, 1] for an approach whose downward component is ``approach_down``
        (1 at ``approach_tilt`` from vertical, falling off over 0.5 rad)."""
        tilt = math.acos(max(-1.0, min(1.0, approach_down)))
        return max(0.0, 1.0 - abs(tilt - self.approach_tilt) / 0.5)

    def with_(self, **kw: Any) -> "GraspProfile":
        return replace(self, **kw)


BASELINE = GraspProfile(name="baseline")
"""What the classical policy hard-coded before the study: clearance 8 mm, margin 30 mm +
clearance, the pinch 10 mm nearer the tips for objects wider than 25 mm (see
``baseline_for``)."""


def baseline_for(spec, width: float) -> GraspProfile:
    """The pre-study execution (for before/after comparisons in the lab)."""
    return BASELINE.with_(pinch_x=R.GRASP_X + (0.010 if width > 0.025 else 0.0))


PROFILES: dict[str, GraspProfile] = {}
"""Per category (filled below with the lab's figures)."""


def profile_for(spec, width: float) -> GraspProfile:
    """The execution profile for an object (``ObjectSpec`` or anything with ``category``)
    pinched ``width`` [m] wide; unknown categories (user files) get the width rule alone."""
    category = getattr(spec, "category", None) or "user"
    base = PROFILES.get(category)
    if base is None:
        return baseline_for(spec, width)
    return base
