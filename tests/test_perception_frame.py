"""CameraFrame validation, back-projection and the view descriptor/reliability."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception import (
    CameraFrame,
    DegradationLevel,
    Degrader,
    DescriptorConfig,
    InvalidInputError,
    InvalidTypeError,
    backproject,
    default_intrinsics,
    describe_view,
    look_at,
    point_visibility,
)
from perception.synthetic import BALL_SURFACE_OFFSET, BallScene, render_ball


def test_default_intrinsics_have_69_degree_fov():
    K = default_intrinsics()
    assert math.degrees(2 * math.atan(48 / K[0, 0])) == pytest.approx(69.0)
    assert K[0, 2] == pytest.approx(47.5) and K[1, 2] == pytest.approx(26.5)


def test_look_at_is_opencv_convention():
    T = look_at([0, 0, 1], [2, 0, 1])
    np.testing.assert_allclose(T[:3, 2], [1, 0, 0], atol=1e-12)  # z forward
    np.testing.assert_allclose(T[:3, 1], [0, 0, -1], atol=1e-12)  # y down
    np.testing.assert_allclose(T[:3, 0], [0, -1, 0], atol=1e-12)  # x right


@pytest.mark.parametrize("step", [20, 60, 99])
def test_backproject_recovers_the_ball_centre_from_both_moving_cameras(step):
    # Scenario: a 4 cm ball seen by two cameras at different poses; with the documented
    # surface offset the back-projected point lies within 5 mm of its centre (seen over >= 20 px).
    scene = BallScene(seed=3)
    for fr in scene.frames(step):
        p = backproject(fr, surface_offset=BALL_SURFACE_OFFSET * scene.radius)
        assert p is not None
        assert np.linalg.norm(p - scene.target) < 0.005, fr.view


def test_backproject_surface_point_and_none_cases():
    K = default_intrinsics()
    T = look_at([0, 0, 0.5], [1.0, 0, 0.5])
    fr = render_ball([1.0, 0, 0.5], 0.05, K, T)
    p = backproject(fr)
    assert 0.955 < p[0] < 0.97  # visible surface: median depth ~ 1.0 - 0.71 r = 0.9645
    empty = fr.with_images(np.zeros_like(fr.mask), fr.depth)
    assert backproject(empty) is None
    nan = fr.with_images(fr.mask, np.full_like(fr.depth, np.nan))
    assert backproject(nan) is None
    few = np.zeros_like(fr.mask)
    few[27, 47:49] = True
    assert backproject(fr.with_images(few, fr.depth)) is None
    assert backproject(fr.with_images(few, fr.depth), min_pixels=2) is not None


def test_point_visibility_tells_a_hidden_target_from_a_gone_one():
    """A ball 1 m ahead: its centre is visible in the plain render; a plate 0.3 m from the
    camera over its pixel hides it; behind the camera or off the image it is outside; a depth
    hole there is unknown. The target's mask plays no part (a dropped mask is still visible)."""
    K = default_intrinsics()
    T = look_at([0, 0, 0.5], [1.0, 0, 0.5])
    centre = np.array([1.0, 0.0, 0.5])
    fr = render_ball(centre, 0.05, K, T)
    # the ball's own front surface lies 5 cm before its centre: inside the margin it is seen
    assert point_visibility(fr, centre, margin=0.06) == "visible"
    assert point_visibility(fr, centre, margin=0.02) == "occluded"
    no_mask = fr.with_images(np.zeros_like(fr.mask), fr.depth)
    assert point_visibility(no_mask, centre, margin=0.06) == "visible"
    depth = fr.depth.copy()
    depth[20:34, 40:56] = 0.3  # a plate in front of the ball
    assert point_visibility(fr.with_images(fr.mask, depth), centre) == "occluded"
    depth[:] = 0.0
    assert point_visibility(fr.with_images(fr.mask, depth), centre) == "unknown"
    assert point_visibility(fr, [-1.0, 0.0, 0.5]) == "outside"  # behind
    assert point_visibility(fr, [1.0, 2.0, 0.5]) == "outside"  # 63° left, beyond the 34.5° half FOV
    with pytest.raises(InvalidInputError, match="point_world"):
        point_visibility(fr, [np.nan, 0, 0])
    with pytest.raises(InvalidTypeError, match="CameraFrame"):
        point_visibility(fr.mask, centre)


def test_frame_validation():
    K, T = default_intrinsics(), np.eye(4)
    m, d = np.zeros((54, 96), bool), np.ones((54, 96), np.float32)
    with pytest.raises(InvalidTypeError, match="mask"):
        CameraFrame(m.astype(float), d, K, T)
    with pytest.raises(InvalidInputError, match="K"):
        CameraFrame(m, d, -K, T)
    bad = np.eye(4)
    bad[0, 0] = 2
    with pytest.raises(InvalidInputError, match="rigid"):
        CameraFrame(m, d, K, bad)
    with pytest.raises(InvalidInputError, match="finite"):
        CameraFrame(m, d, K, T, time=float("nan"))
    with pytest.raises(InvalidInputError):
        CameraFrame(m[None], d, K, T)


def _frame(step=50, seed=1, view=0):
    return BallScene(seed=seed).frames(step)[view]


def test_descriptor_tau_and_reliability_terms():
    fr = _frame()
    o = describe_view(fr)
    assert o.valid and o.point is not None
    u, v = o.centre
    np.testing.assert_allclose(o.tau[:2], [u / 96, v / 54])
    cfg = DescriptorConfig()
    assert o.tau[2] == pytest.approx((o.depth_mean - cfg.near) / (cfg.far - cfg.near))
    assert o.reliability == pytest.approx(math.prod(o.terms))
    assert 0 < o.reliability <= 1 and all(0 <= t <= 1 for t in o.terms)
    assert o.terms.valid_depth == 1.0 and o.terms.displacement == 1.0
    assert describe_view(fr).reliability == o.reliability  # deterministic

    # Depth noise lowers the depth-variation term.
    noisy, _ = Degrader(DegradationLevel(depth_std=0.3), seed=0).frame(fr, 0)
    on = describe_view(noisy)
    assert on.terms.depth_variation < 0.5 * o.terms.depth_variation

    # Half the valid depths missing halves the valid-depth term.
    d = fr.depth.copy()
    idx = np.flatnonzero(fr.mask)
    d.reshape(-1)[idx[::2]] = np.nan
    oh = describe_view(fr.with_images(fr.mask, d))
    assert oh.terms.valid_depth == pytest.approx(len(idx[1::2]) / len(idx))

    # A centre jump against the previous observation lowers the displacement term.
    cut = fr.mask.copy()
    cols = np.flatnonzero(cut.any(axis=0))
    cut[:, : cols[len(cols) // 2]] = False
    oc = describe_view(fr.with_images(cut, fr.depth), previous=o)
    assert oc.terms.displacement < 1.0 and oc.displacement > 0
    assert oc.reliability < o.reliability

    # Few pixels give a small area term.
    tiny = np.zeros_like(fr.mask)
    tiny[np.unravel_index(idx[:4], fr.mask.shape)] = True
    assert describe_view(fr.with_images(tiny, fr.depth)).terms.area < 0.25


def test_descriptor_invalid_view_is_zero_not_nan():
    fr = _frame()
    o = describe_view(fr.with_images(np.zeros_like(fr.mask), fr.depth))
    assert not o.valid and o.reliability == 0.0 and o.point is None
    assert np.array_equal(o.tau, np.zeros(3))
    with pytest.raises(InvalidTypeError):
        describe_view(None)
