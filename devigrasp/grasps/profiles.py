"""How the Z1 executes a grasp candidate, per object category and width (measured).

A candidate (``devigrasp.grasps.candidates``) says *where* the two contacts are. A ``GraspProfile`` says
how the one-moving-jaw Z1 is placed and driven to realise it:

- ``pinch_x``: where along the jaws the contact midpoint sits, in the ``gripperStator`` frame
  (``robot.GRASP_X`` = 0.135 m is the pad centre, 0.149 m the tip);
- ``fixed_jaw_clearance``: the fixed pad is placed this far off the fixed contact (the moving
  jaw pushes the object onto it while closing);
- ``open_margin``: tip aperture before closing = width + margin;
- ``close_torque``: the gripper's force bound while closing and holding [N·m] (the task's
  close command ``g`` = −torque / 4 N·m, ``controllers.command.close_command``);
- ``approach_tilt`` / ``tilt_weight``: preferred angle of the approach from straight down
  [rad] and the weight of that preference when candidates are ranked;
- ``min_pinch_height``: lowest contact midpoint above the resting plane [m] a candidate may
  have (a pinch too low puts the tips on the table).

``profile_for(spec, width)`` picks the profile of an object (an ``ObjectSpec`` or anything with
a ``category``) pinched ``width`` wide. ``GraspProfile.grasp_point_pose`` turns a candidate's
pinch frame into the ``grasp_point`` (end-effector) pose that realises it with this profile.

The values are in ``PROFILES``, measured in the fixed-base grasp lab (``python -m
devigrasp.grasps.lab``; the trials behind them: ``docs/results/archive/grasp-and-world-defaults.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..sim import robot as R

# The task's open command (``task.gripper_open_angle``): tip aperture 0.03 + 0.067·g, g ∈ [0, 1].
_G_APERTURE0 = 0.03
PLAN_WEIGHTS = (0.3, 0.4, 0.2, 0.1)
"""Weights of a candidate's quality, top-down approach, clearance and nearness in a plan's
score: the classical policy's (``ClassicalConfig.w_quality`` …) and the grasp lab's."""

_G_APERTURE_SPAN = 0.067


PIVOT_X = R.GRIPPER_PIVOT_X
"""x of the moving jaw's pivot in the gripperStator frame [m] (its z is 0)."""
PAD_OFFSET = -R.FIXED_PAD_Z
"""The pad surfaces lie this far below the pivot axis [m] (both at z = −9 mm when closed)."""
FIRST_CONTACT_REACH = 0.087
"""[m] along the moving jaw from its pivot, the farthest a flat object's top edge may meet it
for the jaw to close onto the object's side (lab: a 50 mm box held from 20 mm below its top at
pinch_x 0.145, 9/10, and failed from 5-15 mm, 8/24, where the jaw tip landed on the top face;
a 60 mm box from 25 mm, 7/8). The geometric tip is at 0.100 m; the rounded tip and the jaw's
recess cost the rest."""


def max_top_x(width: float, clearance: float) -> float:
    """Largest gripperStator x [m] at which the object's top edge on the moving jaw's side may
    sit so that the closing jaw meets that edge with its pad, not the object's top face with its
    tip: the edge at z = FIXED_PAD_Z + clearance + width is within FIRST_CONTACT_REACH of the
    pivot along the jaw (the jaw line passes PAD_OFFSET from the pivot)."""
    z = R.FIXED_PAD_Z + clearance + width
    r2 = FIRST_CONTACT_REACH ** 2 + PAD_OFFSET ** 2 - z * z
    return PIVOT_X + math.sqrt(r2) if r2 > 0 else PIVOT_X


def candidate_geometry(T_grasp: np.ndarray, size) -> tuple[float, float, float]:
    """(height, depth, down) of a pinch-frame pose in the object frame (z up, resting on z=0):
    the contact midpoint's height above the resting plane, how far the object's bounding box
    extends from it back toward the palm (along −x), and the approach's downward component."""
    T = np.asarray(T_grasp, float)
    o, x = T[:3, 3], T[:3, 0]
    half = np.asarray(size, float) / 2
    lo = np.array([-half[0], -half[1], 0.0])
    hi = np.array([half[0], half[1], 2 * half[2]])
    d = -x
    t = np.inf
    for k in range(3):
        if abs(d[k]) > 1e-9:
            t = min(t, max((lo[k] - o[k]) / d[k], (hi[k] - o[k]) / d[k]))
    return float(o[2]), float(max(0.0, t)), float(-x[2])


@dataclass(frozen=True)
class GraspProfile:
    """Execution geometry of one grasp (lengths [m], angles [rad], torque [N·m])."""

    pinch_x: float = R.GRASP_X
    """Preferred along-jaw position of the contact midpoint (gripperStator frame)."""
    fixed_jaw_clearance: float = 0.008
    open_margin: float = 0.038
    close_torque: float = 2.0
    """2 N·m on the legged robot (``controllers.gripper.GripperConfig.close_torque`` says why:
    4 N·m squeezed balls out of the compliant arm's jaws); the lab's studies below ran at 4."""
    approach_tilt: float = 0.0
    tilt_weight: float = 0.0
    min_pinch_height: float = 0.0
    edge_rule: bool = False
    """Slide the pinch toward the palm (down to ``min_pinch_x``) until the object's top edge
    is where the closing jaw meets it with its pad (``max_top_x``); candidates for which no
    position works rank after those for which one does."""
    min_pinch_x: float = 0.125
    tip_clearance: float = 0.004
    """[m] the jaw tips stay this high above the resting plane (``edge_rule``)."""
    min_pinch_depth: float = 0.0
    max_pinch_depth: float = 1.0
    name: str = "default"

    def __post_init__(self):
        lo, hi = R.PAD_X_RANGE
        if not lo <= self.pinch_x <= hi:
            raise ValueError(f"pinch_x {self.pinch_x} outside the pads {R.PAD_X_RANGE}")
        if self.fixed_jaw_clearance < 0 or self.open_margin < 0 or self.close_torque <= 0:
            raise ValueError("clearance and margin must be >= 0, close_torque > 0")

    def pinch_x_for(self, T_grasp: np.ndarray, width: float, size) -> tuple[float, bool]:
        """(pinch_x, feasible) for one candidate (pinch-frame pose in the object frame)."""
        height, depth, down = candidate_geometry(T_grasp, size)
        ok = height >= self.min_pinch_height and self.min_pinch_depth <= depth <= self.max_pinch_depth
        if not self.edge_rule:
            return self.pinch_x, ok
        x_edge = max_top_x(width, self.fixed_jaw_clearance) + depth  # deepest-allowed top edge
        x_tips = R.PAD_X_RANGE[1] + self.tip_clearance - height / max(down, 0.2)  # tips above the table
        x = min(self.pinch_x, x_edge)
        x = max(x, x_tips, self.min_pinch_x)
        return min(x, R.PAD_X_RANGE[1]), ok and x <= x_edge + 1e-9

    def grasp_point_pose(self, T_grasp: np.ndarray, width: float, pinch_x: float | None = None) -> np.ndarray:
        """``grasp_point`` pose (same frame as ``T_grasp``) that realises a pinch-frame pose.

        The contact midpoint lands at ``pinch_x`` along the jaws, the fixed pad
        ``fixed_jaw_clearance`` off the fixed contact: the pinch frame is moved by
        −clearance·z and −(pinch_x − GRASP_X)·x, then ``grasps.grasp_point_pose`` applies.
        """
        px = self.pinch_x if pinch_x is None else pinch_x
        T = np.array(T_grasp, dtype=float, copy=True)
        T[:3, 3] -= self.fixed_jaw_clearance * T[:3, 2] + (px - R.GRASP_X) * T[:3, 0]
        T[:3, 3] -= (width - R.NOMINAL_GRASP_WIDTH) / 2 * T[:3, 2]
        return T

    def execution_pose(self, T_grasp: np.ndarray, width: float, size) -> tuple[np.ndarray, bool]:
        """(``grasp_point`` pose in the candidate's frame, feasible) for a candidate given in
        the object frame; ``size`` is the object's bounding box (``ObjectSpec.size``)."""
        px, ok = self.pinch_x_for(T_grasp, width, size)
        return self.grasp_point_pose(T_grasp, width, px), ok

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


PROFILES: dict[str, GraspProfile] = {
    "ball": GraspProfile(
        pinch_x=0.142, fixed_jaw_clearance=0.003, name="ball",
        # 3 mm: a wider gap presses the ball into the table before the fixed pad touches it
    ),
    "box": GraspProfile(
        pinch_x=0.145, fixed_jaw_clearance=0.003, edge_rule=True, min_pinch_x=0.145,
        approach_tilt=0.0, tilt_weight=0.3, name="box",
        # the edge rule keeps the closing jaw's tip off the top face; tilted approaches close on nothing
    ),
    "bottle": GraspProfile(
        pinch_x=R.GRASP_X, fixed_jaw_clearance=0.003, min_pinch_depth=0.008, name="bottle",
        # a cap pinched just below its top slips off
    ),
    "bowl": GraspProfile(
        pinch_x=R.GRASP_X, fixed_jaw_clearance=0.003, name="bowl",
        # the rim, pinched 3 mm off the fixed jaw
    ),
    "mug": GraspProfile(
        pinch_x=R.GRASP_X, fixed_jaw_clearance=0.003, close_torque=3.0, name="mug",
        # 3 N·m: at 2 N·m the rim pinch turns out of the jaws in the lift's swing
    ),
    "tool": GraspProfile(
        pinch_x=R.GRASP_X, fixed_jaw_clearance=0.003, min_pinch_depth=0.006, name="tool",
        # a pinch on the head's or the brush's top edge slips
    ),
}
"""Per category, as measured in the grasp lab (``docs/results/archive/grasp-and-world-defaults.md``)."""


def profile_for(spec, width: float) -> GraspProfile:
    """The execution profile for an object (``ObjectSpec``, anything with ``category``, or a
    category name) pinched ``width`` [m] wide. Unknown categories (user files) get the width
    rule: the ball profile's placement (3 mm clearance, pinch 7 mm nearer the tips) for
    objects wider than 25 mm, the pad centre for narrower ones."""
    category = spec if isinstance(spec, str) else (getattr(spec, "category", None) or "user")
    prof = PROFILES.get(category)
    if prof is not None:
        return prof
    if width > 0.025:
        return PROFILES["ball"].with_(name="user-wide")
    return PROFILES["tool"].with_(min_pinch_depth=0.0, name="user")
