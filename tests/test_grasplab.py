"""Grasp lab and execution profiles: the fixed-base lab lifts a box and a ball with the
shipped profiles (3 of 3 seeded trials each); the profile geometry keeps the pinch-frame
convention; the baseline reproduces the classical policy's pre-study execution."""

from __future__ import annotations

import math

import numpy as np
import pytest

from devigrasp.grasps import profiles as GP
from devigrasp.sim import robot as R
from devigrasp.grasps import grasp_point_pose
from devigrasp.sim import objects as O


def test_every_category_has_a_profile_inside_the_pads():
    for cat in O.CATEGORIES:
        p = GP.profile_for(cat, 0.04)
        assert p.name == cat
        assert R.PAD_X_RANGE[0] <= p.pinch_x <= R.PAD_X_RANGE[1]
        assert 0.0 < p.fixed_jaw_clearance < 0.008  # the lab: 8 mm pressed balls into the table
    spec = O.resolve_object("ball_050")
    assert GP.profile_for(spec, 0.05) is GP.PROFILES["ball"]
    assert GP.profile_for("user", 0.05).pinch_x > GP.profile_for("user", 0.02).pinch_x


def test_grasp_point_pose_matches_the_old_hard_coded_shift():
    rng = np.random.default_rng(0)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    T = np.eye(4)
    T[:3, :3] = Q * np.sign(np.linalg.det(Q))
    T[:3, 3] = rng.normal(size=3) * 0.05
    w = 0.05
    old = T.copy()
    old[:3, 3] -= 0.008 * old[:3, 2] + 0.010 * old[:3, 0]
    np.testing.assert_allclose(GP.baseline_for(None, w).grasp_point_pose(T, w), grasp_point_pose(old, w), atol=1e-12)
    # the contact midpoint ends at pinch_x along the jaws, the fixed pad `clearance` off its contact
    p = GP.PROFILES["box"]
    gp = p.grasp_point_pose(T, w)
    stator = gp.copy()
    stator[:3, 3] -= R.GRASP_X * gp[:3, 0] + (R.FIXED_PAD_Z + R.NOMINAL_GRASP_WIDTH / 2) * gp[:3, 2]
    local = np.linalg.inv(stator) @ np.r_[T[:3, 3], 1.0]
    np.testing.assert_allclose(local[:3], [p.pinch_x, 0.0, R.FIXED_PAD_Z + p.fixed_jaw_clearance + w / 2], atol=1e-12)


def test_open_command_is_width_plus_margin_clipped_like_the_task():
    from devigrasp.task.grasp_task import gripper_open_angle

    p = GP.PROFILES["box"]
    for w in (0.004, 0.03, 0.05, 0.068):
        g = p.open_command(w)
        assert 0.0 <= g <= 1.0
        assert math.isclose(p.open_angle(w), gripper_open_angle(g))
        if g < 1.0:
            assert math.isclose(R.RobotDescription.gripper_aperture(p.open_angle(w)), w + p.open_margin, rel_tol=1e-9)


def test_edge_rule_needs_the_top_edge_within_the_jaws_reach():
    # wider objects must be held deeper below their top edge
    assert GP.max_top_x(0.065, 0.003) < GP.max_top_x(0.05, 0.003) < GP.max_top_x(0.03, 0.003)
    box = O.resolve_object("box_cube_050")
    p = GP.PROFILES["box"]
    T = np.eye(4)  # top-down: x down, closing axis along the object's x
    T[:3, :3] = np.column_stack([[0, 0, -1.0], [0, -1.0, 0], [-1.0, 0, 0]])
    for h, ok in ((0.045, False), (0.025, True)):
        T[:3, 3] = [0, 0, h]
        height, depth, down = GP.candidate_geometry(T, box.size)
        assert math.isclose(height, h) and math.isclose(depth, 0.05 - h) and math.isclose(down, 1.0)
        assert p.pinch_x_for(T, 0.05, box.size)[1] is ok


@pytest.fixture(scope="module")
def lab():
    from devigrasp.grasps.lab import GraspLab

    lab = GraspLab()
    yield lab
    lab.close()


@pytest.mark.parametrize("name", ["box_cube_050", "ball_050"])
def test_lab_lifts_box_and_ball_with_the_profiles(lab, name):
    results = [lab.run_trial(name, seed) for seed in range(3)]
    assert [r.outcome for r in results] == ["lifted"] * 3, [(r.seed, r.outcome, r.rise) for r in results]
    for r in results:
        assert r.profile["name"] == name.split("_")[0]
        assert r.rise > 0.07


def test_lab_summary_and_cli(tmp_path, capsys):
    from devigrasp.grasps import lab as grasplab

    out = tmp_path / "lab.json"
    assert grasplab.main(["--object", "bowl_soup_140", "--trials", "1", "--json", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "bowl_soup_140" in text and "overall" in text
    import json

    data = json.loads(out.read_text())
    assert data["summary"]["overall"]["trials"] == 1
    assert data["trials"][0]["outcome"] in grasplab.OUTCOMES


@pytest.mark.slow
@pytest.mark.parametrize("category", O.CATEGORIES)
def test_lab_category_lift_rate(category):
    """Every category lifts in at least 75 % of 6 seeded trials per object (about 1 min each)."""
    from devigrasp.grasps.lab import run_study, summarize

    names = [s.name for s in O.object_library() if s.category == category]
    rate = summarize(run_study(names, 6))["overall"]["rate"]
    assert rate >= 0.75, f"{category}: {rate:.0%}"


def test_lab_scores_candidates_with_the_classical_policy_weights():
    from devigrasp.grasps.lab import LabConfig
    from devigrasp.policies.classical import ClassicalConfig

    pc = ClassicalConfig()
    assert LabConfig().score_weights == (pc.w_quality, pc.w_top, pc.w_clear, pc.w_near)
