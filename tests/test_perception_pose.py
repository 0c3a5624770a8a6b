"""perception.pose on real renders: the pose of a known upright object from the recorded
frames (tests/data/frames.npz), a hand-made mesh on a synthetic render, symmetric models,
dropped and empty views, bad inputs, and pose measurements fused by the estimators.

The error bounds below were *measured* on the shipped frame set (medians per category and
view, with a prior 2 cm / 10° off the truth and without a prior) and set with a modest
margin; a bound that fails means the estimator got worse (or the frame set changed: then
re-measure). ``python tests/test_perception_pose.py`` prints the measured tables.
Measured with estimate_pose as committed in 932c3cd (prior: try the yaw flip only when
the fit from the prior is poor).

Frames used from the recorded set: the object rests on the table (its origin at most 1 cm
above the table top and its vertical tilted by at most 5°: in the late frames of the
screwdriver's episode it lies tilted 45° after the gripper knocked it over, and a rolled
ball's "bottom centre" origin moves sideways, neither of which an upright-object fit can
or should match) and the target has at least 4 mask pixels.

Cells where the estimator is known to be genuinely bad are marked ``xfail(strict=True)``
with the reason (they start passing, and must be unmarked, once it is fixed).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from perception.errors import InvalidInputError, InvalidTypeError, PerceptionError
from perception.estimators import EmaEstimator, KalmanEstimator, RawEstimator, ThmEstimator
from perception.frame import CameraFrame, default_intrinsics, look_at
from perception.frameset import FrameSet
from perception.pose import (
    ObjectModel,
    PoseError,
    PoseMeasurement,
    SupportPlane,
    estimate_pose,
    estimate_support,
    pose_error,
    symmetry_period,
)

SHIPPED = Path(__file__).parent / "data" / "frames.npz"
CATEGORIES = ("bowl", "ball", "box", "bottle", "mug", "tool")
VIEWS = ("forward", "wrist")
MODES = ("prior", "noprior")
SEED = 0
LIFTED = 0.01  # [m] origin this far above the table top: held in the gripper
MAX_TILT_DEG = 5.0
PRIOR_OFFSET = 0.02  # [m]
PRIOR_YAW_DEG = 10.0
DT = 0.16  # [s] one high-level step of the recorded episodes

DETECTED_SYMMETRY = {
    "ball_050": "free", "ball_tennis_065": "free",
    "bowl_deep_130": "free", "bowl_soup_140": "free",
    "bottle_water_250": "free", "bottle_oval_250": "180",
    "box_block_060": "90", "box_cracker_180": "180",
    "cup_straight_090": "free", "mug_classic_090": "none",
    "tool_hammer_220": "none", "tool_screwdriver_220": "none",
}

def _xfail(reason: str):
    return pytest.mark.xfail(strict=True, raises=AssertionError, reason=reason)


def _cells(xfails, *axes):
    """Test parameters over the product of ``axes``, a strict xfail on the cells ``xfails`` names."""
    for cell in itertools.product(*axes):
        reason = xfails.get(cell)
        yield pytest.param(*cell, marks=_xfail(reason) if reason else (), id="-".join(cell))


# ---------------------------------------------------------------------------------- bounds
# (category, view) -> (median position error bound [mm], median yaw error bound [deg]);
# the measured medians (SEED 0; the range over SEEDs 0-5 where it differs) in the comments.
BOUNDS_NONE = {
    "prior": {
        ("ball", "forward"): (3.0, 0.0),    # 0.8 / 0
        ("ball", "wrist"): (2.0, 0.0),      # 0.5 / 0
        ("bottle", "forward"): (2.0, 3.0),  # 0.4 / 0
        ("bottle", "wrist"): (2.5, 10.0),   # 0.6 / 3.1 (3.1-5.8)
        ("bowl", "forward"): (6.0, 0.0),    # 3.5 (0.5-3.5: a one-pixel plateau at ~1 m) / 0
        ("bowl", "wrist"): (2.5, 0.0),      # 0.9 / 0
        ("box", "forward"): (3.0, 3.0),     # 0.8 / 0.7 (0.7-1.5)
        ("box", "wrist"): (2.5, 3.0),       # 0.9 / 1.0
        ("mug", "forward"): (8.0, 8.0),     # 1.1 (0.9-4.6: one-pixel plateau) / 2.2 (0.6-3.8)
        ("mug", "wrist"): (2.5, 2.0),       # 0.7 / 0
        ("tool", "forward"): (2.0, 2.0),    # 0.4 / 0.1
        ("tool", "wrist"): (5.0, 2.0),      # 1.0 (0.6-2.9) / 0.6
    },
    "noprior": {  # looser: a search over the start yaws from the mask's centre
        ("ball", "forward"): (3.0, 0.0),    # 0.9 / 0
        ("ball", "wrist"): (2.5, 0.0),      # 0.7 / 0
        ("bottle", "forward"): (3.0, 3.0),  # 0.4 / 0
        ("bottle", "wrist"): (4.0, 15.0),   # 1.0 / 7.9
        ("bowl", "forward"): (6.0, 0.0),    # 3.8 (0.4-3.8: the one-pixel plateau at ~1 m) / 0
        ("bowl", "wrist"): (2.5, 0.0),      # 0.8 / 0
        ("box", "forward"): (3.0, 5.0),     # 0.7 / 1.6
        ("box", "wrist"): (3.0, 3.0),       # 0.6 / 0.4
        ("mug", "forward"): (9.0, 5.0),     # 5.6 / 1.3
        ("mug", "wrist"): (8.0, 3.0),       # 4.4 / 0
        ("tool", "forward"): (3.0, 3.0),    # 0.6 / 0.1
        ("tool", "wrist"): (5.0, 3.0),      # 1.7 / 0.7
    },
}
XFAIL_NONE: dict = {}

# category (both views pooled) -> bounds, half the silhouette's bounding box removed
BOUNDS_HALF = {
    "prior": {"ball": (5.0, 0.0),     # 1.4 / 0
              "bottle": (5.0, 6.0),   # 1.4 / 0.9 (0-2.3)
              "bowl": (5.0, 0.0),     # 1.6 / 0
              "box": (5.0, 5.0),      # 2.0 / 0.9 (0.9-2.0)
              "mug": (5.0, 6.0),      # 1.0 (0.8-1.5) / 0.9 (0.9-2.4)
              "tool": (9.0, 4.0)},    # 3.9 (2.1-5.6) / 1.0
    "noprior": {"ball": (5.0, 0.0),   # 1.5 / 0
                "bottle": (6.0, 8.0),  # 1.9 / 2.3
                "bowl": (4.0, 0.0),   # 1.2 / 0
                "box": (6.0, 8.0),    # 1.8 / 2.4
                "mug": (9.0, 12.0),   # 5.8 / 5.6
                "tool": (10.0, 5.0)},  # 21.8 / 5.6  xfail
}
XFAIL_HALF = {("noprior", "tool"): (
    "without a prior, half an elongated tool's silhouette is ambiguous and the start-yaw selection "
    "finds the flipped fit as good (median 22 mm with all 8 start yaws solved)")}

# category (both views pooled) -> bounds, the `difficult` level (30 % depth noise, dropout,
# occluding rectangles); frames whose mask was dropped are skipped (< 4 pixels)
BOUNDS_DIFFICULT = {
    "prior": {"ball": (5.0, 0.0),     # 1.6 (1.1-2.4) / 0
              "bottle": (10.0, 3.0),  # 4.6 (3.4-7.0) / 0
              "bowl": (5.0, 0.0),     # 2.1 / 0
              "box": (10.0, 6.0),     # 4.8 (3.8-7.8) / 3.3 (1.8-3.3)
              "mug": (9.0, 3.0),      # 5.5 (2.2-5.5) / 0.1 (0-0.9)
              "tool": (6.0, 3.0)},    # 2.0 (2.0-2.9) / 0.7
    "noprior": {"ball": (5.0, 0.0),   # 1.7 / 0
                "bottle": (12.0, 3.0),  # 6.0 / 0
                "bowl": (5.0, 0.0),   # 2.0 / 0
                "box": (15.0, 6.0),   # 9.3 / 2.8
                "mug": (7.0, 15.0),   # 3.0 / 8.3
                "tool": (8.0, 5.0)},  # 2.7 / 0.9
}
XFAIL_DIFFICULT: dict = {}


# ---------------------------------------------------------------------------------- helpers
def _yaw(T) -> float:
    return math.atan2(T[1, 0], T[0, 0])


def _pose(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    T = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = (x, y, z)
    return T


def _resting(rec) -> bool:
    T = rec.T_world_object
    return (T[2, 3] <= rec.table_height + LIFTED
            and T[2, 2] >= math.cos(math.radians(MAX_TILT_DEG))
            and np.count_nonzero(rec.frame.mask) >= 4)


def _perturbed_prior(T: np.ndarray, i: int) -> np.ndarray:
    """(x, y, yaw) exactly 2 cm from the truth in a seeded direction and ±10° off in yaw."""
    rng = np.random.default_rng([SEED, i])
    a = rng.uniform(0.0, 2 * math.pi)
    sign = rng.choice((-1.0, 1.0))
    return np.array([T[0, 3] + PRIOR_OFFSET * math.cos(a), T[1, 3] + PRIOR_OFFSET * math.sin(a),
                     _yaw(T) + sign * math.radians(PRIOR_YAW_DEG)])


def _remove_half(frame: CameraFrame, side: int) -> CameraFrame:
    """The frame with a rectangle over half the mask's bounding box removed (left, right,
    top or bottom half): mask False and depth 0.0 there, as an occluder's removal writes."""
    v, u = np.nonzero(frame.mask)
    v0, v1, u0, u1 = v.min(), v.max() + 1, u.min(), u.max() + 1
    hu, hv = (u1 - u0 + 1) // 2, (v1 - v0 + 1) // 2
    r0, r1, c0, c1 = [(v0, v1, u0, u0 + hu), (v0, v1, u1 - hu, u1),
                      (v0, v0 + hv, u0, u1), (v1 - hv, v1, u0, u1)][side % 4]
    mask, depth = frame.mask.copy(), frame.depth.copy()
    mask[r0:r1, c0:c1] = False
    depth[r0:r1, c0:c1] = 0.0
    return frame.with_images(mask, depth)


@dataclasses.dataclass
class Cell:
    """Errors of the valid measurements of one (category, view) cell."""

    pos: np.ndarray  # [mm]
    yaw: np.ndarray  # [deg]
    valid: float  # fraction of the frames with a valid measurement
    n: int

    @property
    def median_pos(self) -> float:
        return float(np.median(self.pos)) if self.pos.size else math.inf

    @property
    def median_yaw(self) -> float:
        return float(np.median(self.yaw)) if self.yaw.size else math.inf

    def summary(self) -> str:
        if not self.pos.size:
            return f"n={self.n} valid={self.valid:.2f}"
        return (f"n={self.n:2d} valid={self.valid:.2f} pos med {self.median_pos:5.1f} p90 "
                f"{np.percentile(self.pos, 90):5.1f} mm | yaw med {self.median_yaw:5.1f} p90 "
                f"{np.percentile(self.yaw, 90):5.1f} deg")


SCENARIOS = {  # name -> (level, silhouette half removed, use_depth)
    "none": ("none", False, "auto"),
    "half": ("none", True, "auto"),
    "difficult": ("difficult", False, "auto"),
    "never": ("none", False, "never"),
}


def measure(fs: FrameSet, models: dict, scenario: str, mode: str) -> list[tuple]:
    """(category, view, valid, pos mm, yaw deg) per usable record of a scenario."""
    level, half, use_depth = SCENARIOS[scenario]
    rows = []
    for i, rec in enumerate(fs.select(level=level)):
        if not _resting(rec):
            continue
        frame = _remove_half(rec.frame, i) if half else rec.frame
        if np.count_nonzero(frame.mask) < 4:
            continue
        model = models[rec.object]
        prior = _perturbed_prior(rec.T_world_object, i) if mode == "prior" else None
        m = estimate_pose(frame, model, support=rec.table_height, prior=prior, use_depth=use_depth)
        if m.valid:
            e_pos, e_yaw = pose_error(m.pose(), rec.T_world_object, model.symmetry)
        else:
            e_pos = e_yaw = math.nan
        rows.append((rec.category, rec.view, m.valid, e_pos, e_yaw))
    return rows


def cells(rows, by_view: bool = True) -> dict:
    groups: dict = {}
    for cat, view, valid, p, y in rows:
        groups.setdefault((cat, view) if by_view else cat, []).append((valid, p, y))
    out = {}
    for key, g in groups.items():
        a = np.array(g, float)
        ok = a[:, 0] > 0
        out[key] = Cell(a[ok, 1], a[ok, 2], float(ok.mean()), len(a))
    return out


def _pooled_median(rows) -> float:
    return float(np.median([p for *_, valid, p, _y in rows if valid]))


# --------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def fs() -> FrameSet:
    return FrameSet.load(SHIPPED)


@pytest.fixture(scope="module")
def models(fs) -> dict:
    """Every recorded object's model, built once."""
    return {name: ObjectModel.from_mesh(V, F, name=name) for name, (V, F) in fs.meshes.items()}


@pytest.fixture(scope="module")
def measured(fs, models):
    """measured(scenario, mode) -> rows, each scenario computed once per module."""
    cache: dict = {}

    def get(scenario: str, mode: str):
        if (scenario, mode) not in cache:
            cache[scenario, mode] = measure(fs, models, scenario, mode)
        return cache[scenario, mode]

    return get


# ------------------------------------------------------------------ 1. recorded, level none
@pytest.mark.parametrize("mode,category,view", list(_cells(XFAIL_NONE, MODES, CATEGORIES, VIEWS)))
def test_recorded_pose_error_level_none(measured, mode, category, view):
    cell = cells(measured("none", mode))[(category, view)]
    pos_bound, yaw_bound = BOUNDS_NONE[mode][(category, view)]
    assert cell.n >= 5, cell.summary()
    assert cell.valid >= 0.95, cell.summary()
    assert cell.median_pos <= pos_bound, cell.summary()
    assert cell.median_yaw <= yaw_bound, cell.summary()


def test_prior_helps_and_clean_depth_helps(measured):
    """Pooled over all categories: a close prior is no worse than the search, and clean
    depth (use_depth='auto' on level none) beats the silhouette alone ('never')."""
    with_prior = _pooled_median(measured("none", "prior"))
    without = _pooled_median(measured("none", "noprior"))
    silhouette_only = _pooled_median(measured("never", "prior"))
    assert with_prior <= without + 0.2
    assert with_prior < 0.6 * silhouette_only, (with_prior, silhouette_only)


# ----------------------------------------------------------- 2. half the silhouette removed
@pytest.mark.parametrize("mode,category", list(_cells(XFAIL_HALF, MODES, CATEGORIES)))
def test_half_silhouette_removed(measured, mode, category):
    cell = cells(measured("half", mode), by_view=False)[category]
    pos_bound, yaw_bound = BOUNDS_HALF[mode][category]
    assert cell.valid >= 0.95, cell.summary()
    assert cell.median_pos <= pos_bound, cell.summary()
    assert cell.median_yaw <= yaw_bound, cell.summary()


def test_removed_half_says_nothing_while_seen_background_pushes(fs, models):
    """Started at the truth, a removed half (no depth) leaves the fit in place; the same
    rectangle showing a far background instead (free space) pushes the model out of it."""
    recs = [r for r in fs.select(level="none") if _resting(r) and np.count_nonzero(r.frame.mask) >= 100][::2]
    assert len(recs) >= 25
    removed, seen_free = [], []
    for i, r in enumerate(recs):
        m = models[r.object]
        f = _remove_half(r.frame, i)
        est = estimate_pose(f, m, support=r.table_height, prior=r.T_world_object)
        removed.append(pose_error(est.pose(), r.T_world_object, m.symmetry)[0])
        depth = f.depth.copy()
        depth[(f.depth == 0.0) & (r.frame.depth > 0.0)] = 3.0
        est = estimate_pose(f.with_images(f.mask, depth), m, support=r.table_height, prior=r.T_world_object)
        seen_free.append(pose_error(est.pose(), r.T_world_object, m.symmetry)[0])
    # measured: removed median 0.6 mm, p90 1.8 mm; seen as free space median 19 mm
    assert np.median(removed) <= 2.0 and np.percentile(removed, 90) <= 5.0, np.round(removed, 1)
    assert np.median(seen_free) >= max(8.0, 5.0 * np.median(removed)), np.round(seen_free, 1)


# ------------------------------------------------------------------- 3. 30 % depth noise
@pytest.mark.parametrize("mode,category", list(_cells(XFAIL_DIFFICULT, MODES, CATEGORIES)))
def test_difficult_level_depth_noise(measured, mode, category):
    cell = cells(measured("difficult", mode), by_view=False)[category]
    pos_bound, yaw_bound = BOUNDS_DIFFICULT[mode][category]
    assert cell.n >= 5 and cell.valid >= 0.95, cell.summary()
    assert cell.median_pos <= pos_bound, cell.summary()
    assert cell.median_yaw <= yaw_bound, cell.summary()


def test_noisy_depth_is_ignored(fs, models):
    """At 30 % depth noise use_depth='auto' drops the target depth: the fit is the
    silhouette-only fit (use_depth='never') on every difficult frame with a mask."""
    recs = [r for r in fs.select(level="difficult") if _resting(r)]
    assert len(recs) >= 60
    for r in recs[::2]:
        m = models[r.object]
        a = estimate_pose(r.frame, m, support=r.table_height, use_depth="auto")
        b = estimate_pose(r.frame, m, support=r.table_height, use_depth="never")
        assert a.valid and b.valid
        np.testing.assert_allclose(a.position, b.position, atol=1e-9)
        assert a.yaw == pytest.approx(b.yaw, abs=1e-9)


def test_difficult_is_as_good_as_silhouette_only(measured):
    """With the depth ignored, the difficult frames (also partly occluded and with noisy
    background depth) are about as good as the clean frames' silhouette-only fit."""
    difficult = measured("difficult", "prior")
    never = measured("never", "prior")
    assert _pooled_median(difficult) <= 1.5 * _pooled_median(never), (
        _pooled_median(difficult), _pooled_median(never))
    d, n = cells(difficult, by_view=False), cells(never, by_view=False)
    for cat in CATEGORIES:
        assert d[cat].median_pos <= 2.0 * n[cat].median_pos + 1.5, (cat, d[cat].summary(), n[cat].summary())


# ------------------------------------------------------------------------ 4. symmetries
def _box(lo, hi) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])], float)


def _prism(ax: float, ay: float, h: float, n: int = 48) -> np.ndarray:
    a = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    ring = np.stack([ax * np.cos(a), ay * np.sin(a)], axis=1)
    return np.vstack([np.column_stack([ring, np.zeros(n)]), np.column_stack([ring, np.full(n, h)])])


def _turned(points: np.ndarray, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return points @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def test_detected_symmetries_of_recorded_meshes(models):
    assert {name: m.symmetry for name, m in models.items()} == DETECTED_SYMMETRY


@pytest.mark.parametrize("pieces,expected", [
    pytest.param([_box((-0.025, -0.025, 0), (0.025, 0.025, 0.05))], "90", id="cube-5cm"),
    pytest.param([_turned(_box((-0.025, -0.025, 0), (0.025, 0.025, 0.05)), 0.5)], "90", id="cube-turned"),
    pytest.param([_box((-0.05, -0.02, 0), (0.05, 0.02, 0.03))], "180", id="bar"),
    pytest.param([_prism(0.03, 0.03, 0.20)], "free", id="round-bottle"),
    pytest.param([_prism(0.03, 0.045, 0.20)], "180", id="oval-bottle"),
    pytest.param([_prism(0.04, 0.04, 0.09), _box((0.038, -0.006, 0.02), (0.065, 0.006, 0.07))], "none",
                 id="mug-with-handle"),
    pytest.param([_box((-0.05, -0.015, 0), (0.05, 0.015, 0.04)), _box((0.02, 0.015, 0), (0.05, 0.06, 0.04))],
                 "none", id="L-prism"),
])
def test_detected_symmetry_of_hand_made_models(pieces, expected):
    assert ObjectModel.from_pieces(pieces).symmetry == expected


def test_symmetric_models_give_wrapped_yaw(fs, models):
    """A 'free' model's yaw (and its yaw variance) is 0 and its yaw error 0; a symmetric
    model's yaw lies in [-period/2, period/2)."""
    seen = set()
    for r in fs.select(level="none"):
        if not _resting(r) or (r.object, r.view) in seen:
            continue
        seen.add((r.object, r.view))
        m = models[r.object]
        est = estimate_pose(r.frame, m, support=r.table_height)
        assert est.valid and est.symmetry == m.symmetry
        period = symmetry_period(m.symmetry)
        if period == 0.0:
            assert est.yaw == 0.0 and est.covariance[3, 3] == 0.0
            assert pose_error(est.pose(), r.T_world_object, "free")[1] == 0.0
        else:
            assert -period / 2 - 1e-12 <= est.yaw < period / 2 + 1e-12
    assert len(seen) >= 20


def test_pose_error_modulo_symmetry():
    T = _pose(0.1, 0.2, 0.7, math.radians(30))
    for sym, turn, expect in (("none", 180, 180.0), ("180", 180, 0.0), ("180", 90, 90.0), ("90", 90, 0.0),
                              ("90", 135, 45.0), ("free", 77, 0.0), ("none", 359, 1.0)):
        e_pos, e_yaw = pose_error(_pose(0.1, 0.2, 0.7, math.radians(30 + turn)), T, sym)
        assert e_pos == pytest.approx(0.0, abs=1e-9)
        assert e_yaw == pytest.approx(expect, abs=1e-6), (sym, turn)
    assert pose_error(_pose(0.13, 0.24, 0.7, 0.0), _pose(0.1, 0.2, 0.7, 0.0))[0] == pytest.approx(50.0)


# ------------------------------------------------------------------ 5. dropped / empty views
def _dropped_pairs(fs):
    """(dropped difficult frame, the undegraded resting frame of the same step: of the other
    view where it is usable, else of the same camera)."""
    none = {(r.object, r.seed, r.step, r.view): r for r in fs.select(level="none") if _resting(r)}
    pairs = []
    for d in fs.select(level="difficult", dropped=True):
        other = "forward" if d.view == "wrist" else "wrist"
        good = none.get((d.object, d.seed, d.step, other)) or none.get((d.object, d.seed, d.step, d.view))
        if good is not None:
            pairs.append((d, good))
    return pairs


def test_dropped_view_is_ignored(fs, models):
    pairs = _dropped_pairs(fs)
    assert len(pairs) >= 12
    for d, good in pairs[::max(1, len(pairs) // 12)]:
        assert np.count_nonzero(d.frame.mask) == 0
        m = models[good.object]
        for support in (good.table_height, None):
            alone = estimate_pose(good.frame, m, support=support)
            both = estimate_pose([d.frame, good.frame], m, support=support)
            assert alone.valid == both.valid
            if not alone.valid:
                continue
            np.testing.assert_allclose(both.position, alone.position, atol=1e-6)
            assert both.yaw == pytest.approx(alone.yaw, abs=1e-6)
            assert both.n_pixels == alone.n_pixels and both.view == "fused"
            np.testing.assert_allclose(both.covariance, alone.covariance, rtol=1e-6, atol=1e-12)


def test_only_dropped_views_give_invalid(fs, models):
    d, good = _dropped_pairs(fs)[0]
    m = models[d.object]
    for frames in (d.frame, [d.frame], [d.frame, d.frame]):
        est = estimate_pose(frames, m, support=d.table_height)
        assert not est.valid and est.reason and est.position is None
        with pytest.raises(PoseError):
            est.pose()


def test_empty_mask_gives_invalid_with_reason(fs, models):
    r = next(r for r in fs.select(level="none") if _resting(r))
    empty = r.frame.with_images(np.zeros_like(r.frame.mask), r.frame.depth)
    for support in (r.table_height, None):
        est = estimate_pose(empty, models[r.object], support=support)
        assert isinstance(est, PoseMeasurement)
        assert not est.valid and est.position is None and est.covariance is None
        assert isinstance(est.reason, str) and est.reason
        assert est.n_pixels == 0
    few = np.zeros_like(r.frame.mask)
    few[0, :3] = True  # 3 pixels: below the 4 a fit needs
    est = estimate_pose(r.frame.with_images(few, r.frame.depth), models[r.object], support=r.table_height)
    assert not est.valid and est.reason
    assert not estimate_pose([], models[r.object], support=r.table_height).valid


# ------------------------------------------------------------------------ 6. a user mesh
L_BOXES = (((-0.05, -0.015, 0.0), (0.05, 0.015, 0.04)), ((0.02, 0.015, 0.0), (0.05, 0.06, 0.04)))


def render_boxes(K, T_world_camera, T_world_object, boxes, table_z: float, width: int = 96, height: int = 54):
    """Mask and depth of object-frame axis-aligned boxes at ``T_world_object`` over a table
    plane at ``table_z``: analytic ray-box (slab) intersection per pixel centre; pixels
    that hit nothing have no return (0.0)."""
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    d_cam = np.stack([x, y, np.ones_like(x)], axis=-1).reshape(-1, 3)  # camera z = 1: t is depth
    d_world = d_cam @ T_world_camera[:3, :3].T
    o_world = T_world_camera[:3, 3]
    R, p = T_world_object[:3, :3], T_world_object[:3, 3]
    o = R.T @ (o_world - p)
    d = d_world @ R
    t_obj = np.full(len(d), np.inf)
    for lo, hi in boxes:
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (np.asarray(lo) - o) / d
            t2 = (np.asarray(hi) - o) / d
        t_near = np.nanmax(np.minimum(t1, t2), axis=1)
        t_far = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (t_far >= t_near) & (t_far > 0)
        t_obj = np.where(hit & (t_near < t_obj), np.maximum(t_near, 0.0), t_obj)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_table = (table_z - o_world[2]) / d_world[:, 2]
    t_table = np.where(t_table > 0, t_table, np.inf)
    depth = np.minimum(t_obj, t_table)
    depth = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
    return np.isfinite(t_obj).reshape(height, width), depth.reshape(height, width)


@pytest.fixture(scope="module")
def l_model() -> ObjectModel:
    return ObjectModel.from_pieces([_box(lo, hi) for lo, hi in L_BOXES], name="L")


L_POSES = [(0.42, 0.06, 25.0), (0.38, -0.04, 150.0), (0.45, 0.02, -100.0)]
TABLE_Z = 0.7


def _l_views(pose):
    x, y, yaw = pose
    T_true = _pose(x, y, TABLE_Z, math.radians(yaw))
    K = default_intrinsics(96, 54)
    frames = []
    for view, eye in (("forward", (0.0, 0.0, 1.0)), ("wrist", (x - 0.12, y + 0.05, TABLE_Z + 0.28))):
        T_wc = look_at(eye, (x, y, TABLE_Z + 0.02))
        mask, depth = render_boxes(K, T_wc, T_true, L_BOXES, TABLE_Z)
        frames.append(CameraFrame(mask, depth, K, T_wc, view=view, time=0.0))
    return T_true, frames


@pytest.mark.parametrize("pose", L_POSES, ids=[f"yaw{p[2]:+.0f}" for p in L_POSES])
def test_user_mesh_pose_recovered(l_model, pose):
    assert l_model.symmetry == "none"
    T_true, frames = _l_views(pose)
    for f in frames:
        assert np.count_nonzero(f.mask) >= 40
        sup = estimate_support(f)
        assert sup is not None and sup.height == pytest.approx(TABLE_Z, abs=1e-3)
    for frames_in in (frames[0], frames[1], frames):
        for support in (TABLE_Z, None):
            est = estimate_pose(frames_in, l_model, support=support)
            assert est.valid, est.reason
            e_pos, e_yaw = pose_error(est.pose(), T_true, "none")
            assert e_pos < 3.0 and e_yaw < 3.0, (pose, e_pos, e_yaw)
            assert est.residual < 0.002 and est.coverage > 0.8


# ------------------------------------------------------------------------- 7. bad inputs
_CUBE = _box((-0.02, -0.02, 0.0), (0.02, 0.02, 0.04))
_FACES4 = np.array([[0, 1, 2], [1, 2, 3], [2, 3, 4], [4, 5, 6]])


@pytest.mark.parametrize("build,error", [
    pytest.param(lambda: ObjectModel.from_mesh(_CUBE, np.zeros((0, 3), int)), PoseError, id="no-faces"),
    pytest.param(lambda: ObjectModel.from_mesh(_CUBE, _FACES4[:3]), PoseError, id="three-faces"),
    pytest.param(lambda: ObjectModel.from_mesh(_CUBE, np.array([[0, 2, 4], [2, 4, 6], [1, 3, 5], [3, 5, 7]])),
                 PoseError, id="no-closed-section"),
    pytest.param(lambda: ObjectModel.from_mesh(np.zeros((8, 3)), _FACES4), InvalidInputError, id="one-point"),
    pytest.param(lambda: ObjectModel.from_mesh(_CUBE * [1, 1, 0], _FACES4), InvalidInputError, id="flat"),
    pytest.param(lambda: ObjectModel.from_mesh(_CUBE * 1000, _FACES4), InvalidInputError, id="40-m"),
    pytest.param(lambda: ObjectModel.from_mesh(_CUBE + np.nan, _FACES4), InvalidInputError, id="nan-vertices"),
    pytest.param(lambda: ObjectModel.from_mesh(_CUBE[:, :2], _FACES4), InvalidInputError, id="2d-vertices"),
    pytest.param(lambda: ObjectModel.from_mesh(_CUBE, _FACES4 + 5), InvalidInputError, id="face-index-out"),
    pytest.param(lambda: ObjectModel.from_mesh(_CUBE, _FACES4 - 1), InvalidInputError, id="face-index-neg"),
    pytest.param(lambda: ObjectModel.from_mesh(_CUBE, _FACES4, symmetry="45"), InvalidInputError, id="symmetry"),
    pytest.param(lambda: ObjectModel.from_pieces([]), PoseError, id="no-pieces"),
    pytest.param(lambda: ObjectModel.from_pieces([_CUBE[:, :2]]), InvalidInputError, id="2d-piece"),
    pytest.param(lambda: ObjectModel.from_pieces([_CUBE[:3]]), InvalidInputError, id="3-point-piece"),
])
def test_bad_models_raise_perception_errors(build, error):
    with pytest.raises(error) as info:
        build()
    assert isinstance(info.value, PerceptionError) and str(info.value)


def _bad_model_raise_is_typed(build):
    """Runs a build: it must raise a PerceptionError, and any other exception fails the test."""
    try:
        build()
    except PerceptionError:
        return
    except Exception as exc:  # noqa: BLE001 - the point of the check
        raise AssertionError(f"{type(exc).__name__} escaped: {exc}") from exc
    raise AssertionError("no error raised")


# degenerate pieces and ragged arrays would surface numpy's or scipy's own errors unless
# ObjectModel converts them
@pytest.mark.parametrize("build", [
    pytest.param(lambda: ObjectModel.from_pieces([_CUBE * [1, 1, 0]]), id="flat-piece"),
    pytest.param(lambda: ObjectModel.from_pieces([np.zeros((5, 3))]), id="one-point-piece"),
    pytest.param(lambda: ObjectModel.from_pieces([_CUBE + np.nan]), id="nan-piece"),
    pytest.param(lambda: ObjectModel.from_mesh([[0, 0, 0], [1, 1]], _FACES4), id="ragged-vertices"),
])
def test_degenerate_models_raise_typed_errors(build):
    _bad_model_raise_is_typed(build)


@pytest.fixture(scope="module")
def good(fs, models):
    r = next(r for r in fs.select(level="none", object="box_cracker_180", view="wrist")
             if _resting(r) and np.count_nonzero(r.frame.mask) >= 100)
    return r, models[r.object]


@pytest.mark.parametrize("call,error", [
    pytest.param(lambda f, m, h: estimate_pose("frame", m, h), InvalidTypeError, id="frames-str"),
    pytest.param(lambda f, m, h: estimate_pose(None, m, h), InvalidTypeError, id="frames-none"),
    pytest.param(lambda f, m, h: estimate_pose(f.mask, m, h), InvalidTypeError, id="frames-array"),
    pytest.param(lambda f, m, h: estimate_pose([f, f.mask], m, h), InvalidTypeError, id="frames-mixed"),
    pytest.param(lambda f, m, h: estimate_pose(iter([f]), m, h), InvalidTypeError, id="frames-iterator"),
    pytest.param(lambda f, m, h: estimate_pose(f, (m.vertices, m.faces), h), InvalidTypeError, id="model-tuple"),
    pytest.param(lambda f, m, h: estimate_pose(f, "box", h), InvalidTypeError, id="model-str"),
    pytest.param(lambda f, m, h: estimate_pose(f, m, "0.6"), InvalidTypeError, id="support-str"),
    pytest.param(lambda f, m, h: estimate_pose(f, m, float("nan")), InvalidInputError, id="support-nan"),
    pytest.param(lambda f, m, h: estimate_pose(f, m, h, prior=np.zeros(5)), InvalidInputError, id="prior-5"),
    pytest.param(lambda f, m, h: estimate_pose(f, m, h, prior=np.eye(3)), InvalidInputError, id="prior-3x3"),
    pytest.param(lambda f, m, h: estimate_pose(f, m, h, prior=[np.nan, 0, 0]), InvalidInputError, id="prior-nan"),
    pytest.param(lambda f, m, h: estimate_pose(f, m, h, prior=[0, np.inf, 0]), InvalidInputError, id="prior-inf"),
    pytest.param(lambda f, m, h: estimate_pose(f, m, h, prior=np.full((4, 4), np.nan)), InvalidInputError,
                 id="prior-4x4-nan"),
    pytest.param(lambda f, m, h: estimate_pose(f, m, h, use_depth="yes"), InvalidInputError, id="use-depth"),
])
def test_bad_arguments_raise_perception_errors(good, call, error):
    r, m = good
    with pytest.raises(error) as info:
        call(r.frame, m, r.table_height)
    assert isinstance(info.value, PerceptionError) and str(info.value)


@pytest.mark.parametrize("prior", [
    pytest.param(("a", "b", "c"), id="strings"),
    pytest.param(object(), id="object"),
    pytest.param([[1.0, 2.0], [3.0]], id="ragged"),
    pytest.param([1j, 0.0, 0.0], id="complex"),
])
def test_unconvertible_prior_raises_typed_error(good, prior):
    r, m = good
    try:
        estimate_pose(r.frame, m, r.table_height, prior=prior)
    except PerceptionError:
        return
    except Exception as exc:  # noqa: BLE001
        raise AssertionError(f"{type(exc).__name__} escaped: {exc}") from exc
    raise AssertionError("no error raised")


def test_invalid_prior_measurement_is_no_prior(good):
    r, m = good
    a = estimate_pose(r.frame, m, r.table_height, prior=PoseMeasurement.invalid("lost"))
    b = estimate_pose(r.frame, m, r.table_height)
    np.testing.assert_allclose(a.position, b.position)
    c = estimate_pose(r.frame, m, SupportPlane(r.table_height), prior=b)  # a measurement as prior
    assert c.valid and np.linalg.norm(c.position - b.position) < 0.003


def test_nan_depth_in_the_mask_never_gives_nan(good):
    r, m = good
    depth = r.frame.depth.copy()
    depth[r.frame.mask] = np.nan
    f = r.frame.with_images(r.frame.mask, depth)
    for support in (r.table_height, None):
        for use_depth in ("auto", "always", "never"):
            est = estimate_pose(f, m, support=support, use_depth=use_depth)
            if est.valid:
                assert np.isfinite(est.position).all() and np.isfinite(est.yaw)
                assert np.isfinite(est.covariance).all()
            else:
                assert est.reason and est.position is None
    # the silhouette alone still places it on a known support (as use_depth='never' does:
    # measured 12 mm on this single wrist view, the silhouette's along-the-view plateau)
    est = estimate_pose(f, m, support=r.table_height)
    ref = estimate_pose(r.frame, m, support=r.table_height, use_depth="never")
    assert est.valid and pose_error(est.pose(), r.T_world_object, m.symmetry)[0] < 20.0
    np.testing.assert_allclose(est.position, ref.position, atol=1e-3)
    all_nan = r.frame.with_images(r.frame.mask, np.full_like(depth, np.nan))
    est = estimate_pose(all_nan, m)  # no depth anywhere: no support plane to be read
    assert not est.valid and "support" in est.reason


def test_no_target_depth_forward_view_still_fits(fs, models):
    r = next(r for r in fs.select(level="none", object="mug_classic_090", view="forward")
             if _resting(r) and np.count_nonzero(r.frame.mask) >= 80)
    m = models[r.object]
    assert r.frame.T_world_camera[2, 3] < r.table_height  # the forward camera looks up at it
    assert estimate_pose(r.frame, m, support=r.table_height, use_depth="never").valid
    depth = r.frame.depth.copy()
    depth[r.frame.mask] = np.nan
    est = estimate_pose(r.frame.with_images(r.frame.mask, depth), m, support=r.table_height)
    assert est.valid, est.reason


_MASK_KINDS = ("empty", "few", "blob", "random", "full", "stripe")
_DEPTH_KINDS = ("recorded", "nan", "zero", "negative", "inf", "huge", "uniform", "mixed")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10_000), st.sampled_from(_MASK_KINDS), st.sampled_from(_DEPTH_KINDS),
       st.floats(0.0, 1.0), st.sampled_from(("table", "none", "off")),
       st.sampled_from(("none", "truth", "far")), st.sampled_from(("auto", "always", "never")),
       st.integers(0, 2**31 - 1))
def test_random_masks_and_depths_never_crash_or_nan(fs, models, pick, mask_kind, depth_kind, density,
                                                    support_kind, prior_kind, use_depth, seed):
    recs = [r for r in fs.select(level="none") if _resting(r)]
    r = recs[pick % len(recs)]
    m = models[r.object]
    rng = np.random.default_rng(seed)
    H, W = r.frame.mask.shape
    if mask_kind == "empty":
        mask = np.zeros((H, W), bool)
    elif mask_kind == "few":
        mask = np.zeros(H * W, bool)
        mask[rng.choice(H * W, size=int(rng.integers(1, 8)), replace=False)] = True
        mask = mask.reshape(H, W)
    elif mask_kind == "blob":
        mask = np.zeros((H, W), bool)
        v0, u0 = rng.integers(0, H), rng.integers(0, W)
        mask[v0:v0 + int(rng.integers(1, 20)), u0:u0 + int(rng.integers(1, 30))] = True
    elif mask_kind == "random":
        mask = rng.random((H, W)) < density
    elif mask_kind == "full":
        mask = np.ones((H, W), bool)
    else:
        mask = np.zeros((H, W), bool)
        mask[:, int(rng.integers(0, W))] = True
    depth = r.frame.depth.copy()
    if depth_kind == "nan":
        depth[mask] = np.nan
    elif depth_kind == "zero":
        depth[:] = 0.0
    elif depth_kind == "negative":
        depth[mask] = -1.0
    elif depth_kind == "inf":
        depth[rng.random((H, W)) < 0.5] = np.inf
    elif depth_kind == "huge":
        depth[mask] = 1e30
    elif depth_kind == "uniform":
        depth = rng.uniform(0.05, 3.0, (H, W)).astype(np.float32)
    elif depth_kind == "mixed":
        pick_bad = rng.random((H, W))
        depth = np.where(pick_bad < 0.2, np.nan, np.where(pick_bad < 0.4, 0.0, depth)).astype(np.float32)
        depth *= rng.uniform(0.7, 1.3, (H, W)).astype(np.float32)
    frame = r.frame.with_images(mask, depth)
    support = {"table": r.table_height, "none": None, "off": r.table_height + 0.3}[support_kind]
    prior = {"none": None, "truth": r.T_world_object,
             "far": _perturbed_prior(r.T_world_object, pick) + [1.0, -1.0, 2.0]}[prior_kind]
    est = estimate_pose(frame, m, support=support, prior=prior, use_depth=use_depth)
    assert isinstance(est, PoseMeasurement)
    if est.valid:
        assert est.position.shape == (3,) and np.isfinite(est.position).all()
        assert math.isfinite(est.yaw) and est.covariance.shape == (4, 4)
        assert np.isfinite(est.covariance).all()
        assert np.allclose(est.covariance, est.covariance.T)
        assert np.linalg.eigvalsh(est.covariance).min() >= -1e-12
        assert math.isfinite(est.residual) and est.residual >= 0.0
        assert 0.0 <= est.coverage <= 1.0 and est.n_pixels >= 3 and est.reason == ""  # 3 target pixels make a fit
        period = symmetry_period(m.symmetry)
        assert (est.yaw == 0.0) if period == 0.0 else (-period / 2 - 1e-12 <= est.yaw < period / 2 + 1e-12)
    else:
        assert est.position is None and isinstance(est.reason, str) and est.reason


# ------------------------------------------------------------ estimators fed pose measurements
ESTIMATOR_CLASSES = (KalmanEstimator, ThmEstimator, EmaEstimator, RawEstimator)


@pytest.fixture(scope="module")
def box_measurement(fs, models):
    """A real measurement of the 180°-symmetric cracker box in a forward view, and its truth."""
    r = next(r for r in fs.select(level="none", object="box_cracker_180", view="forward") if _resting(r))
    m = estimate_pose(r.frame, models[r.object], support=r.table_height)
    assert m.valid and m.symmetry == "180"
    return m, r.T_world_object


def _jittered_run(cls, m, true_pos, seed, steps=40, jitter=0.04, yaws=None):
    rng = np.random.default_rng(seed)
    est = cls()
    out, meas_err = [], []
    for k in range(steps):
        p = true_pos + np.r_[rng.normal(0.0, jitter, 2), 0.0]
        mk = dataclasses.replace(m.with_position(p), time=DT * k)
        if yaws is not None:
            mk = dataclasses.replace(mk, yaw=yaws(k, rng))
        out.append(est.update([mk], DT * k))
        meas_err.append(np.linalg.norm(p - true_pos))
    return out, np.array(meas_err)


@pytest.mark.parametrize("make,max_ratio", [
    # measured ratios (RMS last-10-step error / RMS measurement error) in the comments
    pytest.param(KalmanEstimator, 0.65, id="kalman"),  # 0.55 (accel_std 0.05: a short memory)
    pytest.param(ThmEstimator, 0.6, id="thm"),  # 0.45
    pytest.param(EmaEstimator, 0.6, id="ema"),  # 0.43 (alpha 0.3: sqrt(0.3 / 1.7) = 0.42)
    # the classical policy's settings (devigrasp/policies/classical.py) average more
    pytest.param(functools.partial(KalmanEstimator, r0=0.045, accel_std=0.002), 0.4, id="kalman-policy"),  # 0.28
    pytest.param(functools.partial(ThmEstimator, inertia=30.0), 0.35, id="thm-policy"),  # 0.21
    pytest.param(RawEstimator, None, id="raw"),  # 1.03: the current measurement
])
def test_estimators_average_jittered_pose_measurements(box_measurement, make, max_ratio):
    """A static box measured 40 times with 4 cm (per axis) position jitter: the filters'
    last-10-step error is well below the measurements' (Raw is the current measurement)."""
    m, T = box_measurement
    true_pos = T[:3, 3].copy()
    true_pos[2] = m.position[2]
    fused, raw = [], []
    for seed in range(6):
        out, meas_err = _jittered_run(make, m, true_pos, seed)
        assert all(e.valid and e.position is not None and np.isfinite(e.position).all() for e in out)
        fused += [np.linalg.norm(e.position - true_pos) for e in out[-10:]]
        raw += list(meas_err)
    ratio = math.sqrt(np.mean(np.square(fused)) / np.mean(np.square(raw)))
    if max_ratio is None:
        assert 0.7 < ratio < 1.4, ratio
    else:
        assert ratio < max_ratio, ratio


@pytest.mark.parametrize("cls", ESTIMATOR_CLASSES, ids=lambda c: c.__name__)
def test_estimators_fuse_yaw_modulo_symmetry(box_measurement, cls):
    """180° box measured alternately at +89.9° and -89.9°: the same orientation, so the
    fused yaw is ±90° (a plain mean would give 0°)."""
    m, T = box_measurement
    out, _ = _jittered_run(cls, m, T[:3, 3], 1, steps=12,
                           yaws=lambda k, rng: math.radians(89.9 if k % 2 else -89.9))
    for e in out[1:]:
        assert e.yaw is not None
        assert pose_error(_pose(0, 0, 0, e.yaw), _pose(0, 0, 0, math.pi / 2), "180")[1] < 1.0, math.degrees(e.yaw)
        assert -math.pi / 2 - 1e-9 <= e.yaw <= math.pi / 2 + 1e-9


@pytest.mark.parametrize("cls", ESTIMATOR_CLASSES, ids=lambda c: c.__name__)
def test_estimators_track_yaw_of_asymmetric_and_free_models(box_measurement, cls):
    m, T = box_measurement
    # an asymmetric object near the ±180° seam: measurements of 180° ± 3° fuse to ~180°
    asym = dataclasses.replace(m, symmetry="none")
    out, _ = _jittered_run(cls, asym, T[:3, 3], 2, steps=20,
                           yaws=lambda k, rng: math.pi + math.radians(rng.normal(0.0, 3.0)) - 2 * math.pi * (k % 2))
    tol = 8.0 if cls is RawEstimator else 3.0
    assert pose_error(_pose(0, 0, 0, out[-1].yaw), _pose(0, 0, 0, math.pi), "none")[1] < tol
    # the object turned to 30°: the fused yaw follows
    out, _ = _jittered_run(cls, asym, T[:3, 3], 3, steps=40,
                           yaws=lambda k, rng: math.radians((180.0 if k < 10 else 30.0) + rng.normal(0.0, 2.0)))
    assert pose_error(_pose(0, 0, 0, out[-1].yaw), _pose(0, 0, 0, math.radians(30)), "none")[1] < 10.0
    # a ball has no yaw to fuse
    ball = dataclasses.replace(m, symmetry="free", yaw=0.0)
    out, _ = _jittered_run(cls, ball, T[:3, 3], 4, steps=5)
    assert all(e.yaw == 0.0 for e in out)


# ------------------------------------------------------------------------- measured tables
def _print_tables() -> None:  # pragma: no cover - a measuring aid: python tests/test_perception_pose.py
    fs_ = FrameSet.load(SHIPPED)
    models_ = {name: ObjectModel.from_mesh(V, F, name=name) for name, (V, F) in fs_.meshes.items()}
    print("detected symmetries:", {n: m.symmetry for n, m in models_.items()})
    for scenario, by_view in (("none", True), ("half", False), ("difficult", False), ("never", False)):
        for mode in MODES:
            rows = measure(fs_, models_, scenario, mode)
            print(f"\n== {scenario} / {mode}  (pooled median {_pooled_median(rows):.1f} mm)")
            for key, cell in sorted(cells(rows, by_view).items()):
                name = " ".join(key) if isinstance(key, tuple) else key
                print(f"  {name:16s} {cell.summary()}")


if __name__ == "__main__":  # pragma: no cover
    _print_tables()
