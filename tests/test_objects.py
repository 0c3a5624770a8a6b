"""The object library: it loads, rests still on a table at the project's physics settings,
is watertight, deterministic and cached; bad names and user files fail with clear errors."""

from __future__ import annotations

import math
import os
import shutil
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pybullet
import pybullet_data
import pytest

from devigrasp.sim import objects as O

TABLE_TOP_Z = 0.4  # [m]
GRID_M = 0.4  # spacing of the objects on the test table: they never touch


@pytest.fixture(scope="module", autouse=True)
def _private_cache(tmp_path_factory):
    """Each test module run builds into an empty cache, so the build path is what is tested."""
    old = os.environ.get("DEVIGRASP_CACHE")
    os.environ["DEVIGRASP_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    O._ENTRIES.clear()
    yield
    O._ENTRIES.clear()
    if old is None:
        os.environ.pop("DEVIGRASP_CACHE", None)
    else:
        os.environ["DEVIGRASP_CACHE"] = old


def _client_with_table(half_xy=(1.5, 1.5)) -> int:
    """DIRECT client at the project's physics settings (2 ms, ``WorldConfig``'s solver
    iterations) with a static table."""
    c = pybullet.connect(pybullet.DIRECT)
    pybullet.setGravity(0, 0, -9.81, physicsClientId=c)
    from devigrasp.sim import WorldConfig

    pybullet.setPhysicsEngineParameter(fixedTimeStep=0.002, numSolverIterations=WorldConfig().solver_iterations,
                                       physicsClientId=c)
    pybullet.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
    pybullet.loadURDF("plane.urdf", physicsClientId=c)
    half = [*half_xy, TABLE_TOP_Z / 2]
    shape = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half, physicsClientId=c)
    table = pybullet.createMultiBody(0, shape, basePosition=[0, 0, TABLE_TOP_Z / 2], physicsClientId=c)
    pybullet.changeDynamics(table, -1, lateralFriction=1.0, physicsClientId=c)
    return c


def _rotation_deg(q0, q1) -> float:
    return math.degrees(2 * math.acos(min(1.0, abs(float(np.dot(q0, q1))))))


@pytest.fixture(scope="module")
def resting():
    """Every library object on one table, yawed, after 1 s: {name: (start pose, end pose, loaded)}."""
    c = _client_with_table()
    placed = {}
    for i, spec in enumerate(O.object_library()):
        xyz = (-1.2 + GRID_M * (i % 7), -1.2 + GRID_M * (i // 7), TABLE_TOP_Z)
        loaded = O.load_object(c, spec, xyz, yaw=0.7 * i)
        placed[spec.name] = (xyz, O.pose_of(c, loaded), loaded)
    for _ in range(500):  # 1 s at 2 ms
        pybullet.stepSimulation(physicsClientId=c)
    out = {name: (xyz, start, O.pose_of(c, loaded), loaded) for name, (xyz, start, loaded) in placed.items()}
    yield out
    pybullet.disconnect(physicsClientId=c)


LIBRARY_NAMES = [s.name for s in O.object_library()]


@pytest.mark.parametrize("name", LIBRARY_NAMES)
def test_object_loads_where_asked_and_rests_on_the_table(resting, name):
    """Loaded at the asked origin and yaw; after 1 s it has moved < 1 cm and turned < 2°."""
    xyz, (p0, q0), (p1, q1), loaded = resting[name]
    np.testing.assert_allclose(p0, xyz, atol=1e-9)
    assert loaded.spec.name == name
    moved = float(np.linalg.norm(p1 - p0))
    assert moved < 0.01, f"{name} moved {moved * 1000:.1f} mm in 1 s"
    assert _rotation_deg(q0, q1) < 2.0
    assert abs(p1[2] - TABLE_TOP_Z) < 0.0005, f"{name} rests at {p1[2] - TABLE_TOP_Z:+.4f} m from the table top"


def test_library_has_33_seen_and_6_unseen_in_every_category():
    assert len(O.object_library("seen")) == 33
    assert len(O.object_library("unseen")) == 6
    specs = O.object_library()
    assert len({s.name for s in specs}) == len(specs) == 39
    per = Counter((s.category, s.split) for s in specs)
    for category in O.CATEGORIES:
        assert per[(category, "seen")] >= 1 and per[(category, "unseen")] >= 1, category
    assert {s.category for s in specs} == set(O.CATEGORIES)
    assert all(0.08 <= s.mass <= 0.15 for s in specs)
    rows = O.describe_library()
    assert [r["name"] for r in rows] == LIBRARY_NAMES
    assert set(rows[0]) == {"name", "category", "split", "size_m", "mass_kg"}


@pytest.mark.parametrize("name", LIBRARY_NAMES)
def test_mesh_is_watertight_low_poly_and_matches_the_spec(name):
    spec = O.resolve_object(name)
    mesh = O.object_mesh(spec)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    assert len(mesh.faces) <= 2000  # TinyRenderer cost
    assert abs(mesh.bounds[0][2]) < 1e-9, "the resting face is z = 0"
    np.testing.assert_allclose(mesh.extents, spec.size, atol=1e-3)


def test_every_object_is_graspable_by_a_70_mm_jaw():
    """A box has a horizontal side ≤ 68 mm, a ball or bottle is ≤ 68 mm across, a tool has a ≤ 35 mm
    handle; bowls and mugs have thin rims."""
    for spec in O.object_library():
        p = spec.recipe["params"]
        if spec.category in ("box", "ball", "bottle"):
            assert min(spec.size[:2]) <= 0.068, spec.name
        elif spec.category == "tool":
            assert min(q["width"] for q in p["parts"]) <= 0.035 and spec.size[1] <= 0.09, spec.name
        elif spec.category == "bowl":  # a rim for one jaw inside, one outside (ROBOT-NOTES: 4 mm works)
            assert p["wall"] <= 0.006 and 0.12 <= spec.size[0] <= 0.16, spec.name
        else:  # mug: a thin rim wide enough inside for a finger (80 mm; 70 mm fails), or its handle
            assert p["wall"] <= 0.006 and 2 * (p["radius"] - p["wall"]) >= 0.0799, spec.name
            assert not p["handle"] or p["handle"]["thickness"] <= 0.035, spec.name


def test_generation_is_deterministic_and_the_second_load_is_cached(tmp_path, monkeypatch):
    """Two fresh caches hold byte-identical files; a second load reads them instead of building."""
    names = ["bowl_soup_140", "mug_classic_090", "bottle_oval_250", "tool_hammer_220"]
    trees = []
    for run in ("a", "b"):
        monkeypatch.setenv("DEVIGRASP_CACHE", str(tmp_path / run))
        O._ENTRIES.clear()
        for name in names:
            O.object_mesh(O.resolve_object(name))
        root = tmp_path / run / "objects"
        trees.append({str(f.relative_to(root)): f.read_bytes() for f in sorted(root.rglob("*")) if f.is_file()})
    assert trees[0] == trees[1] and len(trees[0]) == 3 * len(names)  # mesh, collision, meta each

    O._ENTRIES.clear()
    t0 = time.perf_counter()
    meshes = [O.object_mesh(O.resolve_object(n)) for n in names]
    assert time.perf_counter() - t0 < 0.5  # building them takes ~0.1 s; reading ~0.01 s
    monkeypatch.setenv("DEVIGRASP_CACHE", str(tmp_path / "a"))
    for name, mesh in zip(names, meshes):
        again = O.object_mesh(O.resolve_object(name))
        np.testing.assert_array_equal(again.vertices, mesh.vertices)
        np.testing.assert_array_equal(again.faces, mesh.faces)


def test_a_deleted_or_stale_cache_folder_is_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv("DEVIGRASP_CACHE", str(tmp_path))
    spec = O.resolve_object("cup_paper_089")
    folder, _ = O._entry(spec)
    before = (folder / "mesh.obj").read_bytes()
    shutil.rmtree(folder)
    assert O.object_mesh(spec).is_watertight
    (folder / "meta.json").write_text("{ not json")
    O._ENTRIES.clear()
    O._entry(spec)
    assert (folder / "mesh.obj").read_bytes() == before


def test_bad_split_lists_the_valid_splits():
    with pytest.raises(O.ObjectError, match="seen, unseen"):
        O.object_library("train")
    with pytest.raises(ValueError):  # ObjectError is a ValueError
        O.describe_library("all")


def test_unknown_name_lists_close_matches_then_every_name():
    with pytest.raises(O.ObjectError) as err:
        O.resolve_object("bowl_soup")
    text = str(err.value)
    assert "Did you mean bowl_soup_140" in text
    assert all(name in text for name in LIBRARY_NAMES) and ".urdf" in text


def _write_obj(path: Path, mesh) -> Path:
    mesh.export(path)
    return path


def test_user_obj_and_stl_meshes_load_and_rest(tmp_path):
    import trimesh

    cyl = trimesh.creation.cylinder(radius=0.025, height=0.08, sections=24)  # centred at 0: gets moved
    ring = trimesh.creation.annulus(r_min=0.02, r_max=0.035, height=0.03)  # concave: decomposed
    files = [_write_obj(tmp_path / "can.stl", cyl), _write_obj(tmp_path / "ring.obj", ring)]
    c = _client_with_table((0.5, 0.5))
    try:
        loaded = []
        for i, path in enumerate(files):
            spec = O.resolve_object(str(path))
            assert (spec.category, spec.split, spec.source_path, spec.name) == ("user", "user", path, path.stem)
            mesh = O.object_mesh(spec)
            assert abs(mesh.bounds[0][2]) < 1e-9 and mesh.is_watertight
            np.testing.assert_allclose(spec.size, mesh.extents, atol=1e-6)
            loaded.append(O.load_object(c, spec, (0.2 * i - 0.1, 0.0, TABLE_TOP_Z), yaw=0.3))
        start = [O.pose_of(c, lo)[0] for lo in loaded]
        for _ in range(500):
            pybullet.stepSimulation(physicsClientId=c)
        for lo, p0 in zip(loaded, start):
            assert np.linalg.norm(O.pose_of(c, lo)[0] - p0) < 0.01, lo.spec.name
        np.testing.assert_allclose(start[0], (-0.1, 0.0, TABLE_TOP_Z), atol=1e-9)
    finally:
        pybullet.disconnect(physicsClientId=c)
    ring_meta = O._entry(O.resolve_object(str(files[1])))[1]
    assert ring_meta["collision"]["count"] > 1, "a ring is not its hull"


def test_user_urdfs_load_with_their_own_mass_and_rest(tmp_path):
    data = Path(pybullet_data.getDataPath())
    c = _client_with_table((0.5, 0.5))
    try:
        for i, name in enumerate(["cube_small.urdf", "duck_vhacd.urdf"]):
            spec = O.resolve_object(data / name)
            assert spec.category == "user" and spec.mass == pytest.approx(0.1)
            assert 0.01 < max(spec.size) < 0.3
            mesh = O.object_mesh(spec)
            np.testing.assert_allclose(mesh.extents, spec.size, atol=1e-6)
            assert abs(mesh.bounds[0][2]) < 1e-9
            xyz = (0.2 * i - 0.1, 0.1, TABLE_TOP_Z)
            lo = O.load_object(c, spec, xyz, yaw=1.0)
            np.testing.assert_allclose(O.pose_of(c, lo)[0], xyz, atol=1e-9)
            aabb_min_z = pybullet.getAABB(lo.body_id, physicsClientId=c)[0][2]
            assert abs(aabb_min_z - TABLE_TOP_Z) < 0.005  # bottom on the table (AABB adds a margin)
            for _ in range(250):
                pybullet.stepSimulation(physicsClientId=c)
            assert np.linalg.norm(O.pose_of(c, lo)[0] - xyz) < 0.01, name
            info = pybullet.getDynamicsInfo(lo.body_id, -1, physicsClientId=c)
            assert info[1] == pytest.approx(O.FRICTION["lateralFriction"])
    finally:
        pybullet.disconnect(physicsClientId=c)


def test_missing_unsupported_and_malformed_files_raise_object_error(tmp_path):
    with pytest.raises(O.ObjectError, match="not found"):
        O.resolve_object(str(tmp_path / "nope.obj"))
    (tmp_path / "thing.ply").write_text("ply\n")
    with pytest.raises(O.ObjectError, match=r"\.urdf, \.obj, \.stl"):
        O.resolve_object(tmp_path / "thing.ply")
    (tmp_path / "junk.stl").write_bytes(b"\x00\x01garbage" * 3)
    with pytest.raises(O.ObjectError, match="junk.stl"):
        O.resolve_object(str(tmp_path / "junk.stl"))
    (tmp_path / "junk.obj").write_text("this is not a mesh\n")
    with pytest.raises(O.ObjectError, match="junk.obj"):
        O.resolve_object(str(tmp_path / "junk.obj"))
    (tmp_path / "bad.urdf").write_text("<robot name='x'><link name='a'>")
    with pytest.raises(O.ObjectError, match="bad.urdf"):
        O.resolve_object(str(tmp_path / "bad.urdf"))


def test_user_mesh_outside_1cm_to_1m_is_refused_with_its_size(tmp_path):
    import trimesh

    trimesh.creation.box(extents=[50.0, 30.0, 20.0]).export(tmp_path / "mm.stl")  # millimetres
    with pytest.raises(O.ObjectError, match=r"50 x 30 x 20 m.*millimetres"):
        O.resolve_object(str(tmp_path / "mm.stl"))
    trimesh.creation.box(extents=[0.005, 0.005, 0.005]).export(tmp_path / "tiny.obj")
    with pytest.raises(O.ObjectError, match="0.005"):
        O.resolve_object(str(tmp_path / "tiny.obj"))


def test_open_user_mesh_is_repaired_or_warned(tmp_path):
    import trimesh

    box = trimesh.creation.box(extents=[0.05, 0.05, 0.05])
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-1])  # one triangle missing: a hole
    open_box.export(tmp_path / "open.obj")
    spec = O.resolve_object(str(tmp_path / "open.obj"))  # fill_holes closes a one-triangle hole
    assert O.object_mesh(spec).is_watertight
    tube = trimesh.creation.cylinder(radius=0.02, height=0.06, sections=24)
    tube = trimesh.Trimesh(tube.vertices, tube.faces[np.abs(tube.face_normals[:, 2]) < 0.5])  # no caps
    tube.export(tmp_path / "tube.obj")
    with pytest.warns(UserWarning, match="not watertight"):
        spec = O.resolve_object(str(tmp_path / "tube.obj"))
    assert O._entry(spec)[1]["collision"]["count"] == 1  # its hull
    sheet = trimesh.Trimesh([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0.02]], [[0, 1, 2]])
    sheet.export(tmp_path / "sheet.obj")
    with pytest.raises(O.ObjectError, match="no volume"), pytest.warns(UserWarning):
        O.resolve_object(str(tmp_path / "sheet.obj"))


def test_load_object_refuses_a_closed_client_and_bad_positions():
    spec = O.resolve_object("ball_050")
    c = pybullet.connect(pybullet.DIRECT)
    with pytest.raises(O.ObjectError, match="3 finite"):
        O.load_object(c, spec, (0.0, float("nan"), 0.0), 0.0)
    pybullet.disconnect(physicsClientId=c)
    with pytest.raises(O.ObjectError, match="not connected"):
        O.load_object(c, spec, (0, 0, 0), 0.0)


def test_set_object_pose_and_remove(tmp_path):
    c = _client_with_table((0.5, 0.5))
    try:
        lo = O.load_object(c, O.resolve_object("mug_classic_090"), (0, 0, TABLE_TOP_Z), 0.0)
        q = (0.0, 0.0, math.sin(0.6), math.cos(0.6))
        O.set_object_pose(c, lo, (0.1, -0.1, 0.5), q)
        p, q1 = O.pose_of(c, lo)
        np.testing.assert_allclose(p, (0.1, -0.1, 0.5), atol=1e-9)
        assert _rotation_deg(q, q1) < 1e-4
        base = np.array(pybullet.getBasePositionAndOrientation(lo.body_id, physicsClientId=c)[0])
        assert np.linalg.norm(base - p) > 0.02, "PyBullet's base is the COM, inside the mug, not the origin"
        O.remove_object(c, lo)
        assert pybullet.getNumBodies(physicsClientId=c) == 2
    finally:
        pybullet.disconnect(physicsClientId=c)


@pytest.mark.parametrize("name", ["tool_hammer_220", "mug_classic_090", "duck_vhacd.urdf"])
def test_object_com_is_where_pybullet_puts_the_centre_of_mass(name):
    """``object_com`` (object frame) turned by the load yaw lands on PyBullet's base position
    (which it reports at the centre of mass); a hammer's sits in its head half."""
    spec = O.resolve_object(Path(pybullet_data.getDataPath()) / name if name.endswith(".urdf") else name)
    com = O.object_com(spec)
    c = _client_with_table((0.5, 0.5))
    try:
        xyz, yaw = (0.05, -0.02, TABLE_TOP_Z), 0.7
        lo = O.load_object(c, spec, xyz, yaw=yaw)
        p_com = np.array(pybullet.getBasePositionAndOrientation(lo.body_id, physicsClientId=c)[0])
        Rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
        np.testing.assert_allclose(p_com, np.array(xyz) + Rz @ com, atol=1e-6)
    finally:
        pybullet.disconnect(physicsClientId=c)
    if name == "tool_hammer_220":
        assert com[0] > 0.02, f"hammer centre of mass {com} should sit toward the head (+x)"
