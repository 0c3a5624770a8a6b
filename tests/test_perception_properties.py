"""Property-based: random shapes, dtypes, NaN/inf depths, empty and full masks give valid
output or a documented ValueError/TypeError naming the problem -- never a crash or NaN."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from perception import (
    CameraFrame,
    Degrader,
    PerceptionError,
    backproject,
    default_intrinsics,
    describe_view,
    make_estimator,
)

SETTINGS = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])

depth_values = st.one_of(
    st.floats(0.0625, 5.0, width=32),
    st.floats(0.0625, 5.0, width=32),
    st.floats(0.0625, 5.0, width=32),
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.sampled_from([0.0, -1.0, 1e-30, 0.3, 1.5, 1e4, 1e30]),
)


@st.composite
def frames(draw):
    h = draw(st.integers(1, 12))
    w = draw(st.integers(1, 12))
    kind = draw(st.sampled_from(["random", "empty", "full"]))
    mdtype = draw(st.sampled_from([np.bool_, np.bool_, np.uint8, np.int32, np.float32]))
    if kind == "random":
        mask = draw(hnp.arrays(np.bool_, (h, w)))
    else:
        mask = np.full((h, w), kind == "full")
    mask = mask.astype(mdtype)
    ddtype = draw(st.sampled_from([np.float32, np.float32, np.float64, np.float16, np.uint16]))
    depth = draw(hnp.arrays(np.float64, (h, w), elements=depth_values))
    with np.errstate(all="ignore"):
        depth = depth.astype(ddtype)
    if draw(st.integers(0, 9)) == 0:  # occasionally a mismatched shape
        depth = depth[: max(h - 1, 1)]
    return mask, depth


def _check_obs(o):
    assert np.isfinite(o.tau).all() and 0.0 <= o.reliability <= 1.0
    if o.valid:
        assert o.point is not None and np.isfinite(o.point).all()
    else:
        assert o.reliability == 0.0


@SETTINGS
@given(frames(), st.sampled_from(["none", "easy", "hard"]), st.integers(0, 2**40), st.integers(0, 10**6))
def test_degrade_describe_backproject_never_crash_or_nan(md, level, seed, step):
    mask, depth = md
    deg = Degrader(level, seed)
    try:
        m2, d2, info = deg.view(mask, depth, "forward", step)
    except (ValueError, TypeError) as exc:
        assert isinstance(exc, PerceptionError) and str(exc)
        assert ("mask" in str(exc)) or ("depth" in str(exc))
        event("rejected input")
        return
    assert m2.dtype == np.bool_ and m2.shape == mask.shape and d2.dtype == depth.dtype
    assert not (m2 & ~(mask != 0)).any()  # operators only remove target pixels
    assert info.removed_pixels >= 0
    h, w = mask.shape
    fr = CameraFrame(m2, d2, default_intrinsics(w, h), np.eye(4), view="wrist", time=0.0)
    o = describe_view(fr)
    _check_obs(o)
    event(f"view valid={o.valid}")
    o2 = describe_view(fr, previous=o)
    _check_obs(o2)
    p = backproject(fr)
    assert p is None or np.isfinite(p).all()
    for name in ("raw", "ema", "kalman", "thm"):
        est = make_estimator(name, views=("forward", "wrist")) if name == "thm" else make_estimator(name)
        for k in range(3):
            r = est.update([fr, None], 0.16 * k)
            assert 0.0 <= r.confidence <= 1.0
            assert r.position is None or np.isfinite(r.position).all()
            assert not r.valid or r.position is not None


@SETTINGS
@given(
    hnp.arrays(np.float64, (3, 3), elements=st.floats(allow_nan=True, allow_infinity=True)),
    hnp.arrays(np.float64, (4, 4), elements=st.floats(-10, 10)),
    st.floats(allow_nan=True, allow_infinity=True),
)
def test_camera_validation_is_typed(K, T, time):
    m = np.ones((4, 5), bool)
    d = np.ones((4, 5), np.float32)
    try:
        fr = CameraFrame(m, d, K, T, time=time)
    except (ValueError, TypeError) as exc:
        assert isinstance(exc, PerceptionError)
        assert any(s in str(exc) for s in ("K", "T_world_camera", "time"))
        return
    o = describe_view(fr)
    _check_obs(o)


@SETTINGS
@given(st.lists(st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True), st.integers()), max_size=4))
def test_jitter_rejects_bad_points(pt):
    deg = Degrader("hard", 1)
    try:
        out = deg.jitter(pt, 3)
    except (ValueError, TypeError) as exc:
        assert isinstance(exc, PerceptionError) and "point" in str(exc)
        return
    assert out.shape == (3,) and np.isfinite(out).all()
