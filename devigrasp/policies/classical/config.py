"""Settings of the classical grasp policy: its phases, estimators and ``ClassicalConfig``.

Each value says what it is and the one reason it has that value; the measurements behind the
values are in ``docs/results/archive/classical-policy-tuning.md`` and the commit history.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from controllers.command import V_MAX

from ...grasps.profiles import PLAN_WEIGHTS

CLASSICAL_ESTIMATORS = ("oracle", "raw", "ema", "kalman", "thm", "tma")

JAWS_SHUT = 0.02
"""[rad] ``|jointGripper|`` below this: the jaws are shut on nothing (CLOSE, and a drop in the lift)."""

ESTIMATOR_OPTIONS = {
    "ema": {"alpha": 0.3, "moving_alpha": 0.6},
    "kalman": {"r0": 0.045, "accel_std": 0.002, "moving_accel_std": 0.3},
    "thm": {"inertia": 30.0, "moving_inertia": 3.0, "moving_velocity_gain": 0.3},
}
"""Estimator settings for a static table-top target. EMA keeps the paper's VBC+EMA α = 0.3.
The pose fits are millimetre-exact before the jitter, so what is left to average is the
jitter: Kalman's R₀ (0.045 m) is the per-axis jitter of ``difficult``, its acceleration noise
small; THM's recovery inertia 30 (``perception`` defaults to 3) averages the persistent
hypothesis over ~30 measurements, which trails a moving table by decimetres. THM takes no
recovery velocity (``velocity_gain``): at ``hard`` the velocity its jitter fakes carries a
held estimate of a still target away. On a target the policy sees moving (``TargetMotion``)
each estimator turns agile instead: THM's inertia the paper's 3, Kalman's acceleration noise
0.3 m/s² (a turning table accelerates), EMA's α 0.6."""


class Phase(str, enum.Enum):
    APPROACH = "approach"
    ALIGN = "align"
    PREGRASP = "pregrasp"
    GRASP = "grasp"
    CLOSE = "close"
    LIFT = "lift"
    HOLD = "hold"
    WAIT = "wait"
    RETREAT = "retreat"


@dataclass(frozen=True)
class ClassicalConfig:
    standoff: float = 0.45
    """Target distance ahead of the arm base at which the base stops [m]."""
    standoff_tolerance: float = 0.04
    edge_clearance: float = 0.12
    """[m] closest the arm base comes to the table's face (front feet ~8 cm off it)."""
    edge_tolerance: float = 0.015
    """[m] how near ``edge_clearance`` a re-approach stops when the table holds it back."""
    edge_band: tuple = (0.01, 0.10)
    """[m] below the object's base height: where the table's face is looked for."""
    heading_tolerance: float = 0.08
    """[rad]"""
    k_v: float = 1.2
    k_omega: float = 1.5
    intercept_speed: float = 0.2
    """[m/s] the walk's speed for the intercept lead (the gait makes 0.21 at full command)."""
    intercept_extra: float = 1.5
    """[s] added to the walk in the intercept lead: the align and the reach to the pre-grasp."""
    max_intercept_lead: float = 3.0
    """[s] the approach never aims further ahead of a moving target than this."""
    motion_lead: float = 0.3
    """[s] the hand's goal leads a moving target by this (the step's 0.16 s and the arm's lag)."""
    pace_gain: float = 0.5
    """[1/s] pull of the pacing base back to where the target stood at the plan."""
    pace_speed: float = 0.15
    """[m/s] forward/back speed limit of the base keeping pace with a moving target."""
    pregrasp_offset: float = 0.10
    """[m] back-off along the approach axis before the final advance."""
    stage_distance: float = 0.40
    """[m] APPROACH, ``oracle``, a still target: within this of the standoff the hand moves to the
    pre-grasp of the candidate planned from where the base will stop, held in the arm-base
    frame, so the pre-grasp starts a few centimetres from its goal rather than 0.2–0.45 m
    (0: off)."""
    stage_margin: float = 0.04
    """[m] the staged pre-grasp stands this much farther back along the approach axis."""
    stage_replan: int = 6
    """APPROACH: steps between the plans of the staged pre-grasp (each runs the IK)."""
    pregrasp_offset_min: float = 0.065
    """[m] the back-off used when ``pregrasp_offset`` is out of reach (the open jaws' tips
    still clear a ball's top by ~3 cm)."""
    pregrasp_offset_last: float = 0.035
    """[m] the last resort: a top-down pre-grasp just above a low far box reaches at 3.5 cm,
    not at 6.5 cm (joint 4 binds); the open jaws still straddle the object."""
    position_tolerance: float = 0.008
    """[m] the arm has reached a waypoint when the measured EE is this close."""
    rotation_tolerance: float = 0.12
    """[rad]"""
    lost_hold_steps: int = 6
    """Steps the hand stands still when the target is lost near the object, before it backs
    off to look (the hand itself may hide the target)."""
    search_clear_range: float = 1.2
    """[m] a target never seen yet: while the forward view shows nothing within this range
    higher than 15 cm under the arm base, the base walks ahead to look (a far target, beyond
    a ramp or stairs, is too small to segment); otherwise it backs off (a high table's object
    above the view)."""
    search_speed: float = V_MAX
    """[m/s] the walk ahead of ``search_clear_range``: the command's top speed, the approach's
    own (a far target first shows a pixel or two at ~2 m, so the walk to it is most of the
    search)."""
    converge_window: int = 5
    converge_std: float = 0.006
    """[m] ALIGN waits (standing) until the object estimate's std over the last
    ``converge_window`` steps is below this, or ``max_align_steps`` have passed."""
    max_align_steps: int = 18
    blocked_steps: int = 6
    """GRASP: the goal has sat on the grasp this many steps but the EE is not there: a jaw is
    on the object (estimate off) -> retreat and re-plan."""
    blocked_goal_gap: float = 0.005
    """[m] GRASP: the hand, farther from the grasp than ``_reached``'s loose tolerance (16 mm),
    came no nearer in 3 steps (by 2 mm) while the goal is this near it: blocked as well (the
    base creeps back while the arm presses on the object, which keeps ``blocked_steps``'
    1 mm goal test from counting)."""
    max_reach_steps: int = 40
    """Steps PREGRASP + GRASP may take before the candidate is given up."""
    close_steps: int = 3
    min_pinch_fraction: float = 0.35
    """CLOSE: jaws that stop at less than this fraction of the candidate's width hold a corner
    or an edge (the estimate was off by centimetres): open, give the candidate up, re-plan."""
    drop_steps: int = 2
    """LIFT/HOLD: the jaws fully closed (``JAWS_SHUT``) this many steps: the object has
    slipped out. Open, go back to the ready pose and re-plan from a fresh estimate."""
    follow_goal: bool = False
    """DAgger labelling (``devigrasp.training`` sets it): the lift continues from the remaining
    waypoint nearest the accumulated goal, which a learner may have moved ahead of the path.
    Off for the classical policy itself: skipping ahead by position drops the path's rotations."""
    lift_label_lookahead: int = 0
    """DAgger labelling: ``lift_aim`` names the lift waypoint this many past the one the
    policy moves toward (the last one at most); the policy's own command is unchanged, and a
    lift head trained on it aims ahead of the goal rather than ~1 mm ahead."""
    in_hand_distance: float = 0.06
    """[m] the hand (the EE frame) nearer the object's bounding box than this while the
    gripper holds something: the object is in the jaws (``_in_hand``; a held hammer, tea box,
    bowl or mug keeps the hand 4–8 cm from the box's origin)."""
    grasp_speed: float = 0.012
    """[m/step] the final advance along the approach axis: at the command's 2 cm/step the
    whole-body tracking swings the jaws sideways on the way down."""
    ready_position: tuple = (0.30, 0.0, 0.22)
    """[m] arm-base frame: where the gripper waits while the base approaches."""
    ready_rpy: tuple = (0.0, 1.2, 0.0)
    """[rad] pointing down and ahead: close to most top-down and tilted candidates; the
    pitch is the steepest the look-at ready pose uses (``_ready_pose``)."""
    min_ready_pitch: float = 0.3
    """[rad] the flattest the ready pose looks (at a high table's object)."""
    lift_height: float = 0.42
    lift_top: float = 0.60
    """[m] arm-base frame: the highest the lift pose goes (high enough that a tall mug
    gripped at its rim clears the task's 0.35 m)."""
    initial_lift: float = 0.03
    """[m] straight up (no rotation) before the lift swings to its final pose."""
    step_in: float = 0.06
    """[m] ALIGN: when the best candidate reaches only with the last-resort back-off
    (``pregrasp_offset_last``) and the table's face leaves this much room, the base steps this
    much closer first (once per episode): the short back-off pushes the object with the open
    jaws on the way in."""
    replan_distance: float = 0.03
    """[m] re-plan when the estimated object moves this much (twice this in GRASP)."""
    replan_yaw: float = 0.15
    """[rad] ... or (``oracle`` only) turns this much about the vertical, modulo a half turn
    (twice in GRASP): the open jaws can nudge and turn the object on the way to the pre-grasp."""
    max_estimate_age: int = 8
    """An estimate not refreshed by a measurement for more steps than this counts as lost
    (1.3 s): short holds are what THM and the filters are for; acting longer on a stale
    estimate would be charging on."""
    occluded_max_age: int = 24
    """PREGRASP/GRASP: an estimate older than ``max_estimate_age`` still counts, up to this age,
    while no camera has a clear line of sight to it (``perception.point_visibility``: something,
    here the robot's own jaws, stands nearer at its pixel, or it is off every image, or no
    depth there) two steps running: a thin tool under the pre-grasp drops behind the near jaw
    in the wrist view. A view that could see the point but has no target in it is a real loss
    (a dropped mask, a moved object): the usual limit."""
    occlusion_margin: float = 0.05
    """[m] how much nearer than the estimate the depth at its pixel must be to hide it."""
    support_window: int = 20
    """table-top readings in the median that sets the object's base height"""
    max_retries: int = 3
    estimate_clearance: dict = field(default_factory=lambda: {
        "bowl": 0.015, "box": 0.010, "mug": 0.010, "tool": 0.010, "bottle": 0.006, "ball": 0.003,
        "user": 0.008})
    """[m] fixed jaw to the object's face when the target is estimated (``GraspPlanner.profile``),
    per category: wider for rims that tolerate it, a ball's 3 mm (a longer push of the
    closing jaw rolls it away)."""
    estimate_margin: float = 0.010
    """[m] extra opening when the target is estimated."""
    estimate_uncertainty_full: float = 0.01
    """[m] estimate uncertainty (``estimate_uncertainty``) at which the clearance and opening
    are widened fully; a millimetre-exact fit (clean views) grasps with the true-pose profile."""
    max_back_tilt: float = 0.17
    """Largest component of the approach axis pointing back at the robot (sin 10°)."""
    w_quality: float = PLAN_WEIGHTS[0]
    w_top: float = PLAN_WEIGHTS[1]
    w_clear: float = PLAN_WEIGHTS[2]
    w_near: float = PLAN_WEIGHTS[3]
    """The plan's score weights of quality, top-down, clearance and nearness
    (``grasps.profiles.PLAN_WEIGHTS``, which the grasp lab scores with too)."""
    w_turn: float = 0.3
    """The hand turns at most 0.06 rad per step: a candidate rolled 180° about its approach
    axis costs 52 steps of turning, more than ``max_reach_steps``."""
    w_com: float = 0.4
    com_scale: float = 0.05
    """[m] the ``com`` term halves every ~3.5 cm of pinch-to-centre-of-mass distance."""
