"""Grasp candidates: on a box and a cylinder every returned grasp is antipodal within the
friction cone, on the surface, inside the aperture, from above the table and collision-free
(re-checked with the full robot URDF in a fresh client); the conventions hold; sampling is
deterministic; the shipped library files load and match their recipes; user files and
infeasible meshes behave as documented."""

from __future__ import annotations

import dataclasses
import math
import os
import warnings

import numpy as np
import pybullet
import pytest
import trimesh

from devigrasp.grasps import cache as GC
from devigrasp.grasps import candidates as G
from devigrasp.grasps import cli as GCLI
from devigrasp.grasps import grasp_set as GS
from devigrasp.sim import robot as R
from devigrasp.sim._pybullet import connect
from devigrasp.sim import objects as O

BOX = (0.05, 0.04, 0.06)  # extents [m]
CYL = (0.025, 0.08)  # radius, height [m]
N = 16
FAST = dict(surface_points=1500)  # fewer rays than the default: the test stays fast


@pytest.fixture(scope="module")
def private_cache(tmp_path_factory):
    old = os.environ.get("DEVIGRASP_CACHE")
    os.environ["DEVIGRASP_CACHE"] = str(tmp_path_factory.mktemp("grasp-cache"))
    yield
    if old is None:
        os.environ.pop("DEVIGRASP_CACHE", None)
    else:
        os.environ["DEVIGRASP_CACHE"] = old


def _box_mesh():
    m = trimesh.creation.box(extents=BOX)
    m.apply_translation([0, 0, BOX[2] / 2])
    return m


def _cyl_mesh():
    m = trimesh.creation.cylinder(radius=CYL[0], height=CYL[1], sections=32)
    m.apply_translation([0, 0, CYL[1] / 2])
    return m


SHAPES = {"box": _box_mesh, "cylinder": _cyl_mesh}


@pytest.fixture(scope="module")
def sampled():
    return {k: (make(), G.sample_grasps(make(), n=N, seed=0, **FAST)) for k, make in SHAPES.items()}


def test_conventions_stator_and_grasp_point():
    rng = np.random.default_rng(3)
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=4).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    w = 0.033
    S = GS.stator_pose(T, w)
    fixed, moving = GS.grasp_contacts(T, w)
    # The fixed pad centre (GRASP_X, 0, FIXED_PAD_Z) lands on the fixed contact.
    np.testing.assert_allclose(S[:3, :3] @ [R.GRASP_X, 0, R.FIXED_PAD_Z] + S[:3, 3], fixed, atol=1e-12)
    np.testing.assert_allclose(S[:3, :3] @ R.RobotDescription.grasp_point_for_width(w) + S[:3, 3], T[:3, 3], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(moving - fixed), w)
    # grasp_point sits in the stator at grasp_point_for_width(0.04).
    gp = GS.grasp_point_pose(T, w)
    np.testing.assert_allclose(S[:3, :3] @ R.RobotDescription.grasp_point_for_width(0.04) + S[:3, 3], gp[:3, 3], atol=1e-12)
    np.testing.assert_allclose(gp[:3, :3], T[:3, :3])


@pytest.mark.parametrize("shape", list(SHAPES))
def test_every_grasp_antipodal_on_surface_in_aperture_from_above(sampled, shape):
    mesh, gs = sampled[shape]
    assert len(gs) == N
    p = G.GraspParams(**FAST)
    R3 = gs.poses[:, :3, :3]
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R3, R3), np.broadcast_to(np.eye(3), R3.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R3), 1.0, atol=1e-9)
    np.testing.assert_allclose(gs.approach, gs.poses[:, :3, 0])
    fixed, moving = gs.contacts()
    for pts in (fixed, moving):
        _, dist, tri = trimesh.proximity.closest_point(mesh, pts)
        assert dist.max() < 5e-4, f"{shape}: a contact is {dist.max() * 1000:.2f} mm off the surface"
    z = gs.poses[:, :3, 2]
    _, _, tri_f = trimesh.proximity.closest_point(mesh, fixed)
    _, _, tri_m = trimesh.proximity.closest_point(mesh, moving)
    cone = math.atan(p.friction) + 1e-6
    ang_f = np.arccos(np.clip(np.einsum("ij,ij->i", -mesh.face_normals[tri_f], z), -1, 1))
    ang_m = np.arccos(np.clip(np.einsum("ij,ij->i", mesh.face_normals[tri_m], z), -1, 1))
    assert ang_f.max() <= cone and ang_m.max() <= cone, f"{shape}: outside the friction cone"
    assert (gs.widths >= p.min_width).all() and (gs.widths <= p.max_width).all()
    for w, q in zip(gs.widths, gs.openings()):
        assert R.GRIPPER_USABLE_OPEN <= q <= 0 and R.RobotDescription.gripper_aperture(q) > w
    assert (gs.approach[:, 2] <= 1e-9).all(), "an approach from below the table"
    assert ((gs.scores >= 0) & (gs.scores <= 1)).all()


def _robot_gripper_client(robot_description):
    """A fresh client with the FULL prepared robot; returns (client, robot, links, T_base_stator)."""
    c = connect(pybullet.DIRECT)
    rid = pybullet.loadURDF(str(robot_description.urdf_path), useFixedBase=True, physicsClientId=c)
    names = {pybullet.getJointInfo(rid, j, physicsClientId=c)[12].decode(): j
             for j in range(pybullet.getNumJoints(rid, physicsClientId=c))}
    joints = {pybullet.getJointInfo(rid, j, physicsClientId=c)[1].decode(): j
              for j in range(pybullet.getNumJoints(rid, physicsClientId=c))}
    for name, q in robot_description.arm_home.items():
        pybullet.resetJointState(rid, joints[name], q, physicsClientId=c)
    bp, bq = pybullet.getBasePositionAndOrientation(rid, physicsClientId=c)
    st = pybullet.getLinkState(rid, names[R.GRIPPER_STATOR_LINK], computeForwardKinematics=True, physicsClientId=c)
    T_w_b, T_w_s = GS.pose_matrix(bp, bq), GS.pose_matrix(st[4], st[5])
    links = [names[k] for k in (R.WRIST_LINK, R.GRIPPER_STATOR_LINK, R.GRIPPER_MOVER_LINK)]
    return c, rid, links, joints[R.GRIPPER_JOINT], np.linalg.inv(T_w_b) @ T_w_s


@pytest.mark.parametrize("shape", list(SHAPES))
def test_gripper_clear_of_object_and_table_rechecked_with_full_robot(sampled, shape, robot_description):
    _, gs = sampled[shape]
    p = G.GraspParams(**FAST)
    c, rid, links, jg, T_b_s = _robot_gripper_client(robot_description)
    try:
        if shape == "box":
            col = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=[e / 2 for e in BOX], physicsClientId=c)
            obj = pybullet.createMultiBody(0, col, basePosition=[0, 0, BOX[2] / 2], physicsClientId=c)
        else:
            col = pybullet.createCollisionShape(pybullet.GEOM_CYLINDER, radius=CYL[0], height=CYL[1], physicsClientId=c)
            obj = pybullet.createMultiBody(0, col, basePosition=[0, 0, CYL[1] / 2], physicsClientId=c)
        plane = pybullet.createMultiBody(0, pybullet.createCollisionShape(pybullet.GEOM_PLANE, physicsClientId=c),
                                         physicsClientId=c)
        for T, w, q, px in zip(gs.poses, gs.widths, gs.openings(), gs.pinch_x):
            S = GS.stator_pose(T, w, px)  # at the pinch position the sampler checked
            S[:3, 3] -= p.jaw_clearance * T[:3, 2]  # the fixed pad just off its contact, as documented
            B = S @ np.linalg.inv(T_b_s)
            pybullet.resetBasePositionAndOrientation(rid, B[:3, 3].tolist(), G._quat(B[:3, :3]), physicsClientId=c)
            pybullet.resetJointState(rid, jg, q, physicsClientId=c)
            st = pybullet.getLinkState(rid, links[1], computeForwardKinematics=True, physicsClientId=c)
            np.testing.assert_allclose(st[4], S[:3, 3], atol=1e-6)
            for link in links:
                hit_obj = pybullet.getClosestPoints(rid, obj, 0.0, linkIndexA=link, physicsClientId=c)
                hit_table = pybullet.getClosestPoints(rid, plane, p.table_clearance / 2, linkIndexA=link,
                                                      physicsClientId=c)
                assert not hit_obj, f"{shape}: link {link} touches the object at a returned grasp"
                assert not hit_table, f"{shape}: link {link} is within {p.table_clearance / 2} m of the table"
    finally:
        pybullet.disconnect(physicsClientId=c)


def test_deterministic_by_seed():
    a = G.sample_grasps(_box_mesh(), n=8, seed=5, **FAST)
    b = G.sample_grasps(_box_mesh(), n=8, seed=5, **FAST)
    c = G.sample_grasps(_box_mesh(), n=8, seed=6, **FAST)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.scores, b.scores)
    assert not np.array_equal(a.poses, c.poses)


def test_diverse_not_near_copies(sampled):
    _, gs = sampled["box"]
    d = np.linalg.norm(gs.poses[:, None, :3, 3] - gs.poses[None, :, :3, 3], axis=-1) \
        + np.linalg.norm(gs.approach[:, None] - gs.approach[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    assert d.min() > 1e-3


def test_transformed_and_npz_round_trip(sampled, tmp_path):
    _, gs = sampled["cylinder"]
    T = GS.pose_matrix([0.4, -0.1, 0.7], [0, 0, math.sin(0.3), math.cos(0.3)])
    moved = gs.transformed(T, frame="world")
    assert moved.frame == "world"
    np.testing.assert_allclose(moved.poses, T @ gs.poses)
    np.testing.assert_allclose(moved.approach, moved.poses[:, :3, 0])
    np.testing.assert_allclose(moved.contacts()[0], (gs.contacts()[0] @ T[:3, :3].T) + T[:3, 3], atol=1e-12)
    path = gs.to_npz(tmp_path / "c.npz")
    back = GS.GraspSet.from_npz(path)
    np.testing.assert_array_equal(back.poses, gs.poses)
    np.testing.assert_array_equal(back.widths, gs.widths)
    assert back.object_name == gs.object_name and back.params == gs.params
    assert gs.to_npz(tmp_path / "d.npz").read_bytes() == path.read_bytes()  # byte-identical
    assert len(gs[:3]) == 3


def test_shipped_library_files_load_and_match_recipes(monkeypatch):
    def no_sampling(*a, **k):
        raise AssertionError("grasps_for sampled although a shipped file matches")

    monkeypatch.setattr(GC, "sample_grasps", no_sampling)
    counts = {}
    for spec in O.object_library():
        path = GC.shipped_path(spec)
        assert path.is_file(), f"missing {path}: run python -m devigrasp.grasps --all"
        gs = GS.GraspSet.from_npz(path)
        assert gs.params["object_key"] == G.object_key(spec), f"{spec.name}: stale shipped grasps"
        assert gs.params["key"] == G.cache_key(spec)
        assert gs.params["sampler_version"] == G.SAMPLER_VERSION
        counts[spec.category] = counts.get(spec.category, 0) + len(gs)
        if len(gs):
            assert len(GC.grasps_for(spec, n=8)) == min(8, len(gs))
            assert (gs.approach[:, 2] <= 1e-9).all()
            R3 = gs.poses[:, :3, :3]
            err = np.abs(np.einsum("nji,njk->nik", R3, R3) - np.eye(3)).max(axis=(1, 2))
            assert err.max() < 1e-6, f"{spec.name}: {int((err >= 1e-6).sum())} candidates are not rotations"
    assert all(counts.get(cat, 0) > 0 for cat in O.CATEGORIES), counts


def test_stale_recipe_regenerates_into_cache(private_cache):
    spec = O.resolve_object("box_cube_050")
    changed = dataclasses.replace(spec, recipe={**spec.recipe, "params": {"extents": [0.05, 0.05, 0.051]}})
    assert G.cache_key(changed) != G.cache_key(spec)
    with pytest.warns(UserWarning, match="stale"):
        gs = GC.grasps_for(changed, n=4)
    assert len(gs) == 4 and gs.params["key"] == G.cache_key(changed)
    assert list(O.cache_dir("grasps").glob("box_cube_050-*.npz"))


def test_user_stl_computed_once_into_cache(private_cache, tmp_path, monkeypatch):
    mesh = trimesh.creation.box(extents=(0.03, 0.05, 0.04))
    path = tmp_path / "my_block.stl"
    mesh.export(path)
    gs = GC.grasps_for(str(path), n=6)
    assert len(gs) == 6 and gs.object_name == "my_block"
    assert list(O.cache_dir("grasps").glob("my_block-*.npz"))
    monkeypatch.setattr(GC, "sample_grasps", lambda *a, **k: pytest.fail("sampled twice"))
    again = GC.grasps_for(str(path), n=6)
    np.testing.assert_array_equal(again.poses, gs.poses)


def test_infeasible_mesh_raises_with_stats():
    big = trimesh.creation.icosphere(subdivisions=2, radius=0.06)  # 120 mm: wider than the aperture
    big.apply_translation([0, 0, 0.06])
    with pytest.raises(GS.NoGraspFound, match="no feasible grasp") as info:
        G.sample_grasps(big, n=8, **FAST)
    assert info.value.stats["antipodal_pairs"] == 0


def test_few_grasps_warn():
    with pytest.warns(GS.FewGraspsWarning):
        gs = G.sample_grasps(_box_mesh(), n=50, seed=0, surface_points=40, rotations=2, max_checks=30)
    assert 0 < len(gs) < 50


def test_params_validated():
    with pytest.raises(GS.GraspError, match="max_width"):
        G.GraspParams(max_width=0.2)
    with pytest.raises(GS.GraspError, match="valid sampler settings"):
        G.sample_grasps(_box_mesh(), n=4, frictoin=0.4)


def test_cli_writes_file_and_plot(tmp_path, capsys):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = GCLI.main(["--object", "ball_golf_043", "--n", "6", "--out", str(tmp_path), "--plot", str(tmp_path),
                     "--no-progress"])
    assert rc == 0
    assert (tmp_path / "ball_golf_043.npz").is_file() and (tmp_path / "ball_golf_043.png").stat().st_size > 5000
    out = capsys.readouterr().out
    assert "ball_golf_043" in out and "build time" not in out


def test_pinch_x_moves_the_stator_and_grasp_point_along_the_approach():
    T = GS.pose_matrix([0.1, 0.2, 0.3], [0, 0, math.sin(0.4), math.cos(0.4)])
    w, dx = 0.03, 0.01
    np.testing.assert_allclose(GS.stator_pose(T, w, R.GRASP_X), GS.stator_pose(T, w))
    np.testing.assert_allclose(GS.stator_pose(T, w, R.GRASP_X + dx)[:3, 3], GS.stator_pose(T, w)[:3, 3] - dx * T[:3, 0])
    np.testing.assert_allclose(GS.grasp_point_pose(T, w, R.GRASP_X + dx)[:3, 3],
                               GS.grasp_point_pose(T, w)[:3, 3] - dx * T[:3, 0])


def test_shipped_sets_hold_the_profiles_feasible_grasps():
    """Wide boxes get pinches deep enough for the top-edge rule; the marker lying on the table
    gets candidates (checked at the profile's pinch_x); the stored pinch_x is the profile's."""
    from devigrasp.grasps import profiles as GP

    for name in ("box_tea_120", "box_cracker_180", "box_soap_095", "tool_marker_140"):
        spec = O.resolve_object(name)
        gs = GS.GraspSet.from_npz(GC.shipped_path(spec))
        assert len(gs) > 0, name
        rule = [GP.profile_for(spec, w).pinch_x_for(T, w, spec.size) for T, w in zip(gs.poses, gs.widths)]
        np.testing.assert_allclose(gs.pinch_x, [px for px, _ in rule])
        if spec.category == "box":
            assert all(ok for _, ok in rule), f"{name}: a candidate breaks the box profile"


def test_tilted_contact_axes_give_proper_rotations():
    """A sphere's antipodal axes point every way: the steepest-downward approach added per pair
    must stay perpendicular to a tilted axis (it once did not: 8 % of the library's candidates,
    on balls, bowls and mugs, were sheared matrices the arm could never reach)."""
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    m.apply_translation([0, 0, 0.03])
    gs = G.sample_grasps(m, n=24, seed=0, **FAST)
    R3 = gs.poses[:, :3, :3]
    assert (np.abs(gs.poses[:, 2, 2]) > 0.2).any(), "no tilted contact axis was sampled"
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R3, R3), np.broadcast_to(np.eye(3), R3.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R3), 1.0, atol=1e-9)
