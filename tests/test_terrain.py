"""Terrains build, and their height maps match PyBullet's ray casts."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from devigrasp.sim.terrain import TERRAINS, Terrain, TerrainError, terrain_config


@pytest.mark.parametrize("kind", TERRAINS)
def test_height_map_matches_ray_casts(kind):
    c = pb.connect(pb.DIRECT)
    try:
        terrain = Terrain(terrain_config(kind), c, rng=np.random.default_rng(3))
        if kind != "rough":  # the world's ground plane (under the height field for rough)
            pb.createMultiBody(0, pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c), physicsClientId=c)
        rng = np.random.default_rng(0)
        xs, ys = rng.uniform(-1.0, 4.0, 300), rng.uniform(-1.4, 1.4, 300)
        if kind == "stairs":  # stay 2 mm off the riser edges, where a ray may hit either side
            cfg = terrain.config
            edges = cfg.start_x + cfg.step_tread * np.arange(cfg.steps)
            keep = np.min(np.abs(xs[:, None] - edges[None]), axis=1) > 0.002
            xs, ys = xs[keep], ys[keep]
        hits = pb.rayTestBatch([[x, y, 2.0] for x, y in zip(xs, ys)], [[x, y, -1.0] for x, y in zip(xs, ys)],
                               physicsClientId=c)
        ray_z = np.array([h[3][2] for h in hits])
        assert all(h[0] >= 0 for h in hits)
        np.testing.assert_allclose(terrain.height(xs, ys), ray_z, atol=1e-3)
    finally:
        pb.disconnect(c)


def test_defaults_are_no_gentler_than_the_benchmark():
    rough = terrain_config("rough")
    assert rough.rough_amplitude >= 0.04 and rough.rough_cell <= 0.1
    slope = terrain_config("slope")
    assert slope.slope_deg >= 15 and slope.top_height > 0
    stairs = terrain_config("stairs")
    assert (stairs.steps, stairs.step_rise, stairs.step_tread) == (3, 0.10, 0.30)
    assert stairs.top_height == pytest.approx(0.30)


def test_rough_heights_come_from_the_seed():
    c = pb.connect(pb.DIRECT)
    try:
        a = Terrain(terrain_config("rough"), c, rng=np.random.default_rng(7))
        b = Terrain(terrain_config("rough"), c, rng=np.random.default_rng(7))
        d = Terrain(terrain_config("rough"), c, rng=np.random.default_rng(8))
        pts = np.random.default_rng(0).uniform(-1, 3, (2, 50))
        assert np.array_equal(a.height(*pts), b.height(*pts))
        assert not np.array_equal(a.height(*pts), d.height(*pts))
        assert np.abs(a._grid).max() <= 0.04
    finally:
        pb.disconnect(c)


def test_bad_terrain_names_and_parameters_list_the_choices():
    with pytest.raises(TerrainError, match="flat, rough, slope, stairs"):
        terrain_config("lava")
    with pytest.raises(TerrainError, match="valid"):
        terrain_config("slope", steepness=3)
    with pytest.raises(TerrainError, match="slope_deg"):
        terrain_config("slope", slope_deg=-5)
