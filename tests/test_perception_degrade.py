"""Degradation operators: statistics match the level within sampling error, reproducible
by seed, operators independent (DESIGN §5, paper Table 1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import norm

from perception import INVALID_DEPTH, LEVELS, DegradationLevel, Degrader, InvalidInputError, InvalidTypeError, get_level

H, W = 54, 96


def rect_scene(y0=10, x0=20, h=20, w=30, depth=1.0):
    mask = np.zeros((H, W), bool)
    mask[y0 : y0 + h, x0 : x0 + w] = True
    d = np.full((H, W), 2.5, np.float32)
    d[mask] = depth
    return mask, d


def binomial_ok(k, n, p, z=4.5):
    return abs(k - n * p) <= z * math.sqrt(n * p * (1 - p)) + 1


def test_levels_match_table_1():
    rows = {
        "easy": (0.05, 0.10, 0.10, 0.25, 0.01, 0.03),
        "medium": (0.15, 0.20, 0.20, 0.40, 0.02, 0.05),
        "difficult": (0.30, 0.35, 0.30, 0.50, 0.04, 0.07),
        "hard": (0.45, 0.50, 0.40, 0.60, 0.06, 0.09),
    }
    assert set(LEVELS) == {"none", *rows}
    for name, vals in rows.items():
        lv = LEVELS[name]
        assert (lv.depth_std, lv.dropout_p, lv.occlusion_p, lv.occlusion_size, lv.jitter_std, lv.jitter_clip) == vals
    assert LEVELS["none"] == DegradationLevel()


@pytest.mark.parametrize(
    "kw, exc",
    [
        (dict(dropout_p=1.5), ValueError),
        (dict(occlusion_size=-0.1), ValueError),
        (dict(depth_std=float("nan")), ValueError),
        (dict(jitter_std="0.1"), TypeError),
        (dict(depth_unit="cm"), ValueError),
        (dict(depth_range=(1.0, 0.5)), ValueError),
    ],
)
def test_level_validation_names_the_field(kw, exc):
    with pytest.raises(exc) as ei:
        DegradationLevel(**kw)
    assert next(iter(kw)) in str(ei.value)


def test_bad_inputs_raise_typed_errors():
    deg = Degrader("hard", 0)
    m, d = rect_scene()
    with pytest.raises(InvalidTypeError):
        deg.view(m.astype(np.float32), d, "forward", 0)
    with pytest.raises(InvalidTypeError, match="metres"):
        deg.view(m, (d * 1000).astype(np.uint16), "forward", 0)
    with pytest.raises(InvalidInputError, match="shape"):
        deg.view(m, d[:-1], "forward", 0)
    with pytest.raises(InvalidInputError):
        deg.view(m, d, "forward", -1)
    with pytest.raises(InvalidInputError, match="unknown degradation level"):
        Degrader("extreme", 0)
    with pytest.raises(InvalidInputError, match="unknown operators"):
        Degrader("hard", 0, operators=["blur"])


def test_dropout_rate_and_effect():
    p, n = 0.35, 4000
    deg = Degrader(DegradationLevel(dropout_p=p), seed=7)
    m, d = rect_scene()
    fired = 0
    for step in range(n):
        mo, do, info = deg.view(m, d, "forward", step)
        if info.dropout:
            fired += 1
            assert not mo.any()
            assert (do[m] == INVALID_DEPTH).all()
            assert info.removed_pixels == m.sum()
        else:
            assert (mo == m).all() and (do == d).all()
        assert (do[~m] == d[~m]).all()  # outside the target: never touched
    assert binomial_ok(fired, n, p)


def test_occlusion_rate_and_area_fraction():
    p, size, n = 0.3, 0.4, 3000
    deg = Degrader(DegradationLevel(occlusion_p=p, occlusion_size=size), seed=3)
    m, d = rect_scene(h=20, w=30)  # rectangle: sides 0.4 x (30, 20) = (12, 8) px exactly
    fired = 0
    offsets = []
    for step in range(n):
        mo, do, info = deg.view(m, d, "wrist", step)
        if info.occlusion:
            fired += 1
            x, y, w, h = info.occlusion_rect
            assert (w, h) == (12, 8)
            assert 20 <= x and x + w <= 50 and 10 <= y and y + h <= 30  # inside the bounding box
            removed = m & ~mo
            assert removed.sum() == info.removed_pixels == w * h
            assert removed.sum() / m.sum() == pytest.approx(size**2)
            assert (do[removed] == INVALID_DEPTH).all() and (do[mo] == d[mo]).all()
            offsets.append((x - 20) / (30 - 12))
        else:
            assert (mo == m).all()
    assert binomial_ok(fired, n, p)
    # placement is uniform over the bounding box: mean offset 1/2, variance ~1/12
    o = np.array(offsets)
    assert abs(o.mean() - 0.5) < 4.5 * math.sqrt(1 / 12 / len(o))
    assert o.min() == 0.0 and o.max() == 1.0


def test_occlusion_on_a_disc_removes_exactly_the_covered_target_pixels():
    # For any mask shape the rectangle's sides are size x the bounding box (rounded), and
    # exactly the target pixels under it are removed.
    size = 0.5
    deg = Degrader(DegradationLevel(occlusion_p=1.0, occlusion_size=size), seed=11)
    yy, xx = np.mgrid[:H, :W]
    m = (yy - 27) ** 2 + (xx - 48) ** 2 <= 15**2  # bounding box 31 x 31
    d = np.where(m, 1.0, 0.0).astype(np.float32)
    shares = []
    for k in range(300):
        mo, do, info = deg.view(m, d, 0, k)
        x, y, w, h = info.occlusion_rect
        assert (w, h) == (16, 16)
        cover = np.zeros_like(m)
        cover[y : y + h, x : x + w] = True
        assert ((m & ~mo) == (m & cover)).all()
        shares.append((m & cover).sum() / m.sum())
    # the removed share of the disc lies between the extremes of the placement
    assert 0.2 < np.mean(shares) <= (16 * 16) / m.sum()


@pytest.mark.parametrize("std, clip", [(0.04, 1.0), (0.04, 0.07), (0.06, 0.09), (0.05, 0.02)])
def test_jitter_std_and_clip(std, clip):
    deg = Degrader(DegradationLevel(jitter_std=std, jitter_clip=clip), seed=5)
    p = np.array([1.0, -2.0, 0.5])
    e = np.array([deg.jitter(p, k) - p for k in range(6000)])
    assert np.abs(e).max() <= clip + 1e-12
    a = clip / std  # E[clip(X)^2] for X ~ N(0, std^2), clipped at +-clip
    ex2 = std**2 * ((2 * norm.cdf(a) - 1) - 2 * a * norm.pdf(a)) + 2 * clip**2 * (1 - norm.cdf(a))
    n = e.size
    assert abs(np.mean(e**2) - ex2) < 5 * math.sqrt(2 / n) * ex2
    assert abs(e.mean()) < 5 * math.sqrt(ex2 / n)
    # per-axis independent
    c = np.corrcoef(e.T)
    assert np.abs(c[np.triu_indices(3, 1)]).max() < 0.06
    assert deg.jitter(None, 0) is None


@pytest.mark.parametrize("unit, scale", [("relative", None), ("m", 1.0), ("normalized", 2.95)])
def test_depth_noise_only_on_valid_target_pixels(unit, scale):
    sigma = 0.05
    lv = DegradationLevel(depth_std=sigma, depth_unit=unit)
    deg = Degrader(lv, seed=1)
    m, d = rect_scene(depth=1.5)
    d[12, 25] = np.nan
    d[13, 25] = 0.0
    d[14, 25] = np.inf
    d[15, 25] = -1.0
    bad = np.zeros_like(m)
    bad[12:16, 25] = True
    res = []
    for k in range(60):
        mo, do, info = deg.view(m, d, "forward", k)
        assert (mo == m).all()
        assert info.noisy_pixels == m.sum() - 4
        assert (do[~m] == d[~m]).all()
        assert np.array_equal(do[bad], d[bad], equal_nan=True)  # invalid pixels untouched
        res.append((do[m & ~bad] - 1.5).astype(np.float64))
    r = np.concatenate(res)
    expect = sigma * (1.5 if unit == "relative" else scale)
    assert abs(r.std() - expect) < 5 * expect / math.sqrt(2 * r.size)
    assert abs(r.mean()) < 5 * expect / math.sqrt(r.size)


def test_noise_never_invalidates_a_pixel():
    deg = Degrader(DegradationLevel(depth_std=0.9), seed=2)  # huge relative noise
    m, d = rect_scene(depth=0.3)
    for k in range(20):
        _, do, _ = deg.view(m, d, 0, k)
        assert (do[m] >= 0.05).all() and np.isfinite(do[m]).all()


def test_reproducible_by_seed_and_order_free():
    m, d = rect_scene()
    a = Degrader("hard", seed=42)
    b = Degrader("hard", seed=42)
    c = Degrader("hard", seed=43)
    outs_a = [a.view(m, d, v, k) for k in range(30) for v in ("forward", "wrist")]
    # b replays in another order
    outs_b = {(v, k): b.view(m, d, v, k) for k in reversed(range(30)) for v in ("wrist", "forward")}
    for (mo, do, _), (v, k) in zip(outs_a, [(v, k) for k in range(30) for v in ("forward", "wrist")]):
        mb, db, _ = outs_b[(v, k)]
        assert (mo == mb).all() and np.array_equal(do, db)
    na, nc = Degrader("easy", seed=42), Degrader("easy", seed=43)
    diff = sum(not np.array_equal(na.view(m, d, 0, k)[1], nc.view(m, d, 0, k)[1]) for k in range(10))
    assert diff == 10  # another seed: other draws (depth noise fires every step)
    # views draw differently at the same step
    assert not np.array_equal(na.view(m, d, "forward", 3)[1], na.view(m, d, "wrist", 3)[1])
    assert np.array_equal(a.jitter([0, 0, 0], 3, "forward"), b.jitter([0, 0, 0], 3, "forward"))


def test_operators_are_independent():
    m, d = rect_scene()
    full = Degrader("hard", seed=9)
    no_drop = Degrader("hard", seed=9, operators=["depth_noise", "occlusion", "jitter"])
    no_occl = Degrader("hard", seed=9, operators=["depth_noise", "dropout", "jitter"])
    noise_only = Degrader("hard", seed=9, operators=["depth_noise"])
    n_same = 0
    for k in range(200):
        mf, df, inf_ = full.view(m, d, "forward", k)
        mn, dn, inn = no_drop.view(m, d, "forward", k)
        mo, do, ino = no_occl.view(m, d, "forward", k)
        m1, d1, _ = noise_only.view(m, d, "forward", k)
        if not inf_.dropout:  # switching dropout off changes nothing else
            n_same += 1
            assert (mf == mn).all() and np.array_equal(df, dn) and inf_.occlusion_rect == inn.occlusion_rect
            # switching occlusion off: every kept pixel has the same noisy depth
            assert np.array_equal(df[mf], do[mf]) and (mo == m).all()
            assert np.array_equal(d1[mf], df[mf])
        assert ino.dropout == inf_.dropout
        np.testing.assert_array_equal(full.jitter([1, 2, 3], k), no_drop.jitter([1, 2, 3], k))
    assert n_same > 50


def test_inputs_are_not_modified():
    m, d = rect_scene()
    m0, d0 = m.copy(), d.copy()
    deg = Degrader(DegradationLevel(0.3, 1.0, 1.0, 0.5), seed=0)
    deg.view(m, d, 0, 0)
    Degrader(DegradationLevel(0.3, 0.0, 1.0, 0.5), seed=0).view(m, d, 0, 0)
    assert (m == m0).all() and np.array_equal(d, d0)


def test_integer_masks_and_float_depth_dtypes_are_kept():
    m, d = rect_scene()
    deg = Degrader("medium", seed=0)
    for dt in (np.float16, np.float32, np.float64):
        mo, do, _ = deg.view((m * 255).astype(np.uint8), d.astype(dt), 0, 1)
        assert mo.dtype == np.bool_ and do.dtype == dt


# ------------------------------------------------------------------------------ custom levels
def test_a_custom_level_reads_its_keys_and_turns_the_rest_off():
    from perception.degrade import LEVELS, level_name, parse_level

    lv = parse_level("jitter=0.04, clip=0.07")
    assert (lv.jitter_std, lv.jitter_clip, lv.depth_std, lv.dropout_p, lv.occlusion_p) == (0.04, 0.07, 0, 0, 0)
    full = parse_level("depth=0.3,dropout=0.35,occ_p=0.3,occ_s=0.5,jitter=0.04,clip=0.07")
    assert full == LEVELS["difficult"] and level_name(full) == "difficult"
    no_jitter = parse_level("difficult,jitter=0,clip=0")
    assert no_jitter.dropout_p == 0.35 and no_jitter.jitter_std == 0
    assert parse_level(level_name(no_jitter)) == no_jitter  # the canonical name reads back
    assert get_level("difficult,jitter=0,clip=0") == no_jitter


@pytest.mark.parametrize("spec, words", [
    ("depth=0.3,foo=1", "foo=1"), ("depth=abc", "must be a number"), ("dropout=1.5", "dropout_p"),
    ("bogus,jitter=0", "bogus"), ("jitter", "unknown degradation level"),
])
def test_a_bad_custom_level_names_the_valid_keys(spec, words):
    with pytest.raises(InvalidInputError, match=words):
        get_level(spec)
