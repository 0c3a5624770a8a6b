"""The world: every terrain builds, the layout comes from the seed, the target is in view."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pytest

from devigrasp.sim import TERRAINS, World, WorldConfig
from devigrasp.sim.terrain import TerrainError


@pytest.fixture(scope="module")
def flat_world():
    world = World(WorldConfig(terrain="flat"))
    yield world
    world.close()


@pytest.mark.parametrize("terrain", TERRAINS)
def test_every_terrain_builds_with_the_target_in_the_forward_view(terrain):
    with World(WorldConfig(terrain=terrain)) as world:
        layout = world.reset(5)
        assert world.terrain.config.kind == terrain
        # table on the ground it stands on, object on the table top
        x, y, top = layout.table_center
        assert top == pytest.approx(float(world.terrain.height(x, 0.0)) + layout.table_height, abs=0.05)
        assert 0.25 <= layout.table_height <= 0.75
        assert abs(layout.object_position[0] - x) <= 0.15 and abs(layout.object_position[1]) <= 0.10
        # the robot starts standing on the terrain, within the start distribution
        assert abs(layout.robot_position[1]) <= 0.2 and abs(layout.robot_yaw) <= 0.16
        fwd = world.render_view("forward")
        assert fwd.mask.sum() >= 5, f"target not in the forward view on {terrain}"
        assert fwd.depth.dtype == np.float32 and fwd.mask.dtype == bool
        # the mask's depth agrees with the true distance to the object
        obj, _ = world.object_pose()
        T = fwd.T_world_camera
        z_true = (np.linalg.inv(T) @ np.append(obj, 1.0))[2]
        assert abs(float(np.median(fwd.depth[fwd.mask])) - z_true) < 0.15


def test_same_seed_same_scene_other_seed_other_scene(flat_world):
    a = flat_world.reset(11).to_dict()
    img_a = flat_world.render_view("forward")
    flat_world.reset(12)
    b = flat_world.reset(11).to_dict()
    img_b = flat_world.render_view("forward")
    assert a == b
    assert np.array_equal(img_a.depth, img_b.depth) and np.array_equal(img_a.mask, img_b.mask)
    assert flat_world.reset(13).to_dict() != a


def test_reset_keeps_the_robot_and_rebuilds_table_and_object(flat_world):
    robot = flat_world.robot_id
    n_bodies = pb.getNumBodies(physicsClientId=flat_world.client)
    for seed in range(3):
        flat_world.reset(seed)
    assert flat_world.robot_id == robot
    assert pb.getNumBodies(physicsClientId=flat_world.client) == n_bodies


def test_rough_terrain_changes_with_the_seed_and_repeats_with_it():
    with World(WorldConfig(terrain="rough")) as world:
        world.reset(1)
        h1 = world.terrain.height(np.linspace(0, 1, 20), np.zeros(20))
        world.reset(2)
        h2 = world.terrain.height(np.linspace(0, 1, 20), np.zeros(20))
        world.reset(1)
        assert np.array_equal(world.terrain.height(np.linspace(0, 1, 20), np.zeros(20)), h1)
        assert not np.array_equal(h1, h2)


def test_robot_starts_standing_on_the_ground(flat_world):
    flat_world.reset(0)
    c, rid = flat_world.client, flat_world.robot_id
    feet = [pb.getLinkState(rid, flat_world.link_index(f), physicsClientId=c)[4] for f in flat_world.robot.foot_frames]
    z = np.array([p[2] for p in feet])
    assert np.all(np.abs(z - flat_world.robot.foot_radius) < 0.03), z


def test_bad_names_list_the_valid_choices():
    with pytest.raises(TerrainError, match="flat, rough, slope, stairs"):
        WorldConfig(terrain="mud")
    from devigrasp.sim.objects import ObjectError

    with World(WorldConfig(object="no_such_thing")) as world, pytest.raises(ObjectError, match="mug_classic_090"):
        world.reset(0)
    with pytest.raises(ValueError, match="seed"):
        World().reset(-1)


def test_distance_to_object_measures_to_its_surface_not_its_centre(flat_world):
    """The success check's "end-effector within 0.1 m of the object": a point 5 cm above a
    25 cm bottle is 5 cm from it (17.5 cm from its bounding-box centre)."""
    flat_world.reset(0, object_name="bottle_oval_250")
    pos, _ = flat_world.object_pose()
    height = flat_world.object.spec.size[2]
    above = np.array(pos) + [0.0, 0.0, height + 0.05]
    assert flat_world.distance_to_object(above) == pytest.approx(0.05, abs=0.004)
    inside = np.array(pos) + [0.0, 0.0, 0.5 * height]
    assert flat_world.distance_to_object(inside) == 0.0
    assert flat_world.distance_to_object(np.array(pos) + [0.0, 0.0, 1.0], max_distance=0.1) == math.inf
    flat_world.reset(1, object_name="box_cube_050")  # the probe survives a rebuild of the engine
    pos, _ = flat_world.object_pose()
    assert flat_world.distance_to_object(np.array(pos) + [0.0, 0.0, flat_world.object.spec.size[2] + 0.03]) \
        == pytest.approx(0.03, abs=0.004)


def test_lean_contact_drops_rolling_friction_and_a_default_reset_restores_it():
    from dataclasses import replace

    from devigrasp.sim.objects import FRICTION

    def torsion(world, body, link):
        info = pb.getDynamicsInfo(body, link, physicsClientId=world.client)
        return info[7], info[6]  # spinning, rolling

    with World(WorldConfig(terrain="flat", object="ball_050", lean_contact=True)) as world:
        world.reset(0)
        jaw = world.link_index("gripperStator")
        assert torsion(world, world.object.body_id, -1) == (FRICTION["spinningFriction"], 0.0)
        assert torsion(world, world.robot_id, jaw) == (0.002, 0.0)
        world.config = replace(world.config, lean_contact=False)
        world.reset(1)  # not stepped: the same robot body, its jaws set back
        assert torsion(world, world.object.body_id, -1) == (FRICTION["spinningFriction"], FRICTION["rollingFriction"])
        assert torsion(world, world.robot_id, jaw) == (0.002, 0.0005)
