"""The DeViGrasp-Bench object library: procedural, watertight, cached; or a user's own file.

Library objects (``assets/objects/library.json``: 33 ``seen`` + 6 ``unseen`` instances) are
built from recipes with trimesh, so the set is reproducible and license-clean:

- ``bowl``, ``mug`` (cups and mugs), ``bottle``: a closed (r, z) profile revolved about z.
  Collision is an exact analytic convex split, loaded as one compound shape: for vessels a
  bottom disk plus each wall segment of the profile times 16 sectors; for solid bottles one
  frustum per profile segment. Mug handles are bent bars, joined to the cup by a boolean union
  (manifold3d) and collided as one hull per bar.
- ``ball``: an icosphere (optionally squashed along z); a sphere primitive collides.
- ``box``: a box primitive.
- ``tool``: a handle and a head (octagonal or hexagonal prisms and bars), all resting on
  z = 0, joined by a union and collided as one hull per part.

Every object is graspable by the Z1's parallel jaw (usable aperture about 70 mm): boxes have
a horizontal side of at most 65 mm, balls are at most 68 mm across, bottles at most 65 mm
(the oval one across its thin side), bowls and mugs have 3-5 mm rims (mugs an 80 mm inner
rim and a 10-12 mm handle), tools a handle of at most 35 mm.

**Object frame**: z up, z = 0 the resting face, the origin under the body's centre (the
revolve axis for bowls, mugs and bottles; the bounding-box centre for balls, boxes, tools and
user meshes). ``ObjectSpec.size`` is the (x, y, z) bounding-box extent in that frame [m].

**Mass** is ``DEFAULT_MASS_KG`` (0.1 kg, the DESIGN §4 value) for every library object and
user mesh, spread with uniform density over the mesh; inertia is the diagonal of that solid's
tensor about the centre of mass in object axes (off-diagonal terms, nonzero only for mugs and
tools, are dropped). Friction is ``FRICTION`` (ROBOT-NOTES: lateral 1.2, spinning 0.002,
rolling 0.0005) on every body, user URDFs included; a user URDF keeps its own masses.

**Cache**: meshes, hulls and mass properties are written under ``cache_dir("objects")``, one
folder per recipe keyed by a hash of the recipe and ``FORMAT_VERSION``; a second load only
reads a small JSON file. Generation is deterministic: the same recipe gives byte-identical
files. Folders are written aside and renamed into place, so parallel workers may share it.

**User files**: ``resolve_object`` also takes a path to a ``.urdf``, ``.obj`` or ``.stl``. A
mesh is moved into the object frame (its bounding-box bottom centre at the origin, axes kept),
must be 1 cm to 1 m across, is repaired if it has holes (a warning if that fails), and
collides as its convex hull when nearly convex, else as a ``pybullet.vhacd`` decomposition
(1-11 s, cached by file content). A URDF keeps its own geometry; its object frame is its root
link frame moved to the bottom centre of its collision geometry.

**PyBullet base frame**: PyBullet reports a body's base pose at its centre of mass (the
inertial frame), not at the object origin. ``LoadedObject.com_offset`` and
``base_orientation_offset`` give that frame in the object frame; ``pose_of`` and
``set_object_pose`` convert.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import os
import shutil
import tempfile
import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pybullet
import trimesh

from devigrasp.sim._pybullet import connect
from devigrasp.sim.paths import ASSETS_DIR, cache_dir

from .object_shapes import _BUILD, _SIZE, ObjectError, _hull, _shrunk

CATEGORIES = ("bowl", "ball", "box", "bottle", "mug", "tool")
"""Library categories; ``mug`` covers cups and mugs. User files have category ``"user"``."""
SPLITS = ("seen", "unseen")
"""Library splits. User files have split ``"user"``."""
USER = "user"

LIBRARY_FILE = ASSETS_DIR / "objects" / "library.json"
FORMAT_VERSION = 2
"""Bump when the generated files change, so stale cache folders are not reused."""
DEFAULT_MASS_KG = 0.1
FRICTION = {"lateralFriction": 1.2, "spinningFriction": 0.002, "rollingFriction": 0.0005}
MESH_SUFFIXES = (".obj", ".stl")
FILE_SUFFIXES = (".urdf",) + MESH_SUFFIXES
USER_SIZE_LIMITS_M = (0.01, 1.0)
"""Largest bounding-box extent a user file may have [m]."""
CONVEX_ENOUGH = 0.9
"""A user mesh whose volume is at least this fraction of its convex hull's collides as the hull."""
_DIGITS = 6  # vertex coordinates are stored rounded to 1 µm


@dataclass(frozen=True)
class ObjectSpec:
    """One object: a library instance or a user file.

    name: library name, or the file's stem for a user file.
    category: one of ``CATEGORIES``, or ``"user"``.
    split: one of ``SPLITS``, or ``"user"``.
    size: (x, y, z) bounding-box extent in the object frame [m].
    mass: total mass [kg].
    recipe: the generating parameters (library) or the file's kind and content hash (user);
        the cache key is a hash of it. Treat it as read-only.
    source_path: the user file, or ``None`` for library objects.
    """

    name: str
    category: str
    split: str
    size: tuple[float, float, float]
    mass: float
    recipe: Mapping[str, Any] = field(hash=False, repr=False)
    source_path: Path | None = None


@dataclass(frozen=True)
class LoadedObject:
    """An object's body in one PyBullet client.

    PyBullet's base pose (``getBasePositionAndOrientation``, ``resetBasePositionAndOrientation``,
    ``getBaseVelocity``) is that of the inertial frame at the centre of mass, not the object
    origin. ``com_offset`` [m] and ``base_orientation_offset`` (x, y, z, w) are the inertial
    frame in the object frame: world_T_base = world_T_object · (com_offset,
    base_orientation_offset). The offset orientation is the identity for library objects and
    user meshes, so there the base orientation is the object's. Use ``pose_of`` and
    ``set_object_pose`` rather than converting by hand.
    """

    body_id: int
    spec: ObjectSpec
    com_offset: tuple[float, float, float]
    base_orientation_offset: tuple[float, float, float, float]
    client_id: int


# ----------------------------------------------------------------------------------- library


@lru_cache(maxsize=4)
def _read_library(path: Path = LIBRARY_FILE) -> tuple[ObjectSpec, ...]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ObjectError(f"cannot read the object library {path}: {exc}") from exc
    mass = float(data.get("mass_kg", DEFAULT_MASS_KG))
    specs, seen = [], set()
    for entry in data["objects"]:
        name, category, split = entry["name"], entry["category"], entry["split"]
        if name in seen:
            raise ObjectError(f"{path}: object {name!r} is listed twice")
        if category not in CATEGORIES:
            raise ObjectError(f"{path}: {name}: category {category!r} is not one of {', '.join(CATEGORIES)}")
        if split not in SPLITS:
            raise ObjectError(f"{path}: {name}: split {split!r} is not one of {', '.join(SPLITS)}")
        seen.add(name)
        recipe = {"kind": category, "params": entry["params"], "color": entry.get("color", [0.7, 0.7, 0.7, 1.0]),
                  "mass_kg": float(entry.get("mass_kg", mass))}
        size = _SIZE[category](entry["params"])
        specs.append(ObjectSpec(name, category, split, tuple(round(float(s), 6) for s in size),
                                recipe["mass_kg"], recipe))
    return tuple(specs)


def _check_split(split: str | None) -> None:
    if split is not None and split not in SPLITS:
        raise ObjectError(f"unknown object split {split!r}; valid splits: {', '.join(SPLITS)} (or None for all)")


def object_library(split: str | None = None) -> list[ObjectSpec]:
    """The library objects of one split (``"seen"``, ``"unseen"``), or all of them (``None``)."""
    _check_split(split)
    return [s for s in _read_library() if split is None or s.split == split]


def describe_library(split: str | None = None) -> list[dict]:
    """One row per library object: name, category, split, size_m (x, y, z), mass_kg."""
    return [{"name": s.name, "category": s.category, "split": s.split, "size_m": list(s.size), "mass_kg": s.mass}
            for s in object_library(split)]


def resolve_object(name_or_path: str | os.PathLike) -> ObjectSpec:
    """A library object by name, or a user ``.urdf`` / ``.obj`` / ``.stl`` file by path.

    Raises ``ObjectError`` for an unknown name (listing close matches and every valid name), a
    missing or unsupported file, a file that cannot be read, or a mesh outside 1 cm - 1 m. A
    user mesh is prepared (hull or decomposition) here, so errors show before any simulation.
    """
    text = os.fspath(name_or_path)
    path = Path(text).expanduser()
    looks_like_file = (isinstance(name_or_path, os.PathLike) or path.suffix.lower() in FILE_SUFFIXES
                       or os.sep in text or path.exists())
    if not looks_like_file:
        for spec in _read_library():
            if spec.name == text:
                return spec
        names = [s.name for s in _read_library()]
        close = difflib.get_close_matches(text, names, n=5, cutoff=0.5)
        hint = f" Did you mean {', '.join(close)}?" if close else ""
        raise ObjectError(f"unknown object {text!r}.{hint} Valid names: {', '.join(names)}; "
                          f"or a path to a {'/'.join(FILE_SUFFIXES)} file")
    if not path.is_file():
        raise ObjectError(f"object file not found: {path}")
    suffix = path.suffix.lower()
    if suffix not in FILE_SUFFIXES:
        raise ObjectError(f"unsupported object file {path}: expected one of {', '.join(FILE_SUFFIXES)}")
    path = path.resolve()
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    if suffix == ".urdf":
        return _resolve_urdf(path, digest)
    recipe = {"kind": "user_mesh", "sha256": digest, "suffix": suffix, "mass_kg": DEFAULT_MASS_KG,
              "color": [0.6, 0.6, 0.65, 1.0], "path": str(path)}
    spec = ObjectSpec(path.stem, USER, USER, (0.0, 0.0, 0.0), DEFAULT_MASS_KG, recipe, path)
    _, meta = _entry(spec)
    return ObjectSpec(path.stem, USER, USER, tuple(meta["size"]), DEFAULT_MASS_KG, recipe, path)


# ----------------------------------------------------------------------------------- user meshes


def _user_mesh(recipe: Mapping[str, Any], workdir: Path):
    path = Path(recipe["path"])
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as exc:  # trimesh raises many types for bad files
        raise ObjectError(f"cannot read mesh file {path}: {exc}") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0 or not np.isfinite(mesh.vertices).all():
        raise ObjectError(f"mesh file {path} holds no readable triangles")
    _check_user_size(path, mesh.extents)
    if not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)
        trimesh.repair.fix_normals(mesh)
        if not mesh.is_watertight:
            warnings.warn(f"mesh {path} is not watertight and could not be repaired: it collides as its "
                          f"convex hull, and mass properties come from that hull", stacklevel=3)
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    try:
        hull = mesh.convex_hull
    except Exception as exc:  # qhull: flat or degenerate input
        raise ObjectError(f"mesh {path} encloses no volume (flat or degenerate): {exc}") from exc
    if hull.volume <= 0:
        raise ObjectError(f"mesh {path} encloses no volume (flat or degenerate)")
    if not mesh.is_watertight or mesh.volume >= CONVEX_ENOUGH * hull.volume:
        return mesh, [hull.vertices]
    src, out = workdir / "vhacd_in.obj", workdir / "collision.obj"
    src.write_text(_obj_text([(np.round(mesh.vertices, _DIGITS), mesh.faces)]))
    pybullet.vhacd(str(src), str(out), str(workdir / "vhacd.log"))
    src.unlink()
    (workdir / "vhacd.log").unlink(missing_ok=True)
    if not out.is_file() or out.stat().st_size == 0:
        raise ObjectError(f"convex decomposition of {path} failed")
    return mesh, {"type": "hulls", "file": "collision.obj", "count": out.read_text().count("\no ") + 1}


def _check_user_size(path: Path, extents) -> None:
    big = float(max(extents))
    lo, hi = USER_SIZE_LIMITS_M
    if not lo <= big <= hi:
        ext = " x ".join(f"{e:.4g}" for e in extents)
        hint = " (millimetres? scale it by 0.001)" if big > hi else ""
        raise ObjectError(f"{path} is {ext} m across; an object must be {lo}-{hi} m across{hint}")




# -------------------------------------------------------------------------------------- cache


def _obj_text(groups: Sequence[tuple[np.ndarray, np.ndarray]], names: Sequence[str] | None = None) -> str:
    """Deterministic OBJ text; one ``o`` group per (vertices, faces) pair."""
    lines, base = [f"# devigrasp object format {FORMAT_VERSION}"], 1
    for i, (v, f) in enumerate(groups):
        if names is not None:
            lines.append(f"o {names[i]}")
        lines += [f"v {x:.{_DIGITS}f} {y:.{_DIGITS}f} {z:.{_DIGITS}f}" for x, y, z in v]
        lines += [f"f {a} {b} {c}" for a, b, c in np.asarray(f, dtype=np.int64) + base]
        base += len(v)
    return "\n".join(lines) + "\n"


def _parse_obj(text: str) -> trimesh.Trimesh:
    v = [ln[2:].split() for ln in text.splitlines() if ln.startswith("v ")]
    f = [ln[2:].split() for ln in text.splitlines() if ln.startswith("f ")]
    return trimesh.Trimesh(np.array(v, dtype=float), np.array(f, dtype=np.int64) - 1, process=False)


def _recipe_key(spec: ObjectSpec) -> str:
    recipe = {k: v for k, v in spec.recipe.items() if k != "path"}  # user files: content, not location
    blob = json.dumps({"format": FORMAT_VERSION, "name": spec.name, "recipe": recipe}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def _build(spec: ObjectSpec, workdir: Path) -> dict:
    """Write mesh.obj (+ collision.obj) into ``workdir``; return the metadata."""
    kind = spec.recipe["kind"]
    mesh, collision = (_user_mesh(spec.recipe, workdir) if kind == "user_mesh"
                       else _BUILD[kind](spec.recipe["params"]))
    text = _obj_text([(np.round(mesh.vertices, _DIGITS) + 0.0, mesh.faces)])  # + 0.0: no "-0.000000"
    (workdir / "mesh.obj").write_text(text)
    mesh = _parse_obj(text)  # what a cached load will see, to the bit
    if kind != "user_mesh" and not mesh.is_watertight:
        raise ObjectError(f"library object {spec.name} built a mesh that is not watertight (a recipe bug)")
    if isinstance(collision, list):
        hulls = [_hull(np.round(_shrunk(q), _DIGITS) + 0.0) for q in collision]
        (workdir / "collision.obj").write_text(
            _obj_text([(h.vertices, h.faces) for h in hulls], [f"hull_{i:03d}" for i in range(len(hulls))]))
        collision = {"type": "hulls", "file": "collision.obj", "count": len(hulls)}
    solid = mesh if mesh.is_watertight else mesh.convex_hull
    solid.density = spec.mass / solid.volume
    return {
        "format": FORMAT_VERSION, "name": spec.name, "key": _recipe_key(spec),
        "size": [round(float(e), _DIGITS) for e in mesh.extents],
        "com": [round(float(c), 9) for c in solid.center_mass],
        "inertia_diag": [float(f"{i:.9g}") for i in np.diag(solid.moment_inertia)],
        "volume": float(f"{solid.volume:.9g}"), "faces": len(mesh.faces), "collision": collision,
    }


_ENTRIES: dict[str, dict] = {}


def _entry(spec: ObjectSpec) -> tuple[Path, dict]:
    """The cache folder of ``spec`` and its metadata, building it on first use."""
    key = _recipe_key(spec)
    folder = cache_dir("objects") / f"{spec.name}-{key[:16]}"
    memo = str(folder)
    if memo in _ENTRIES and (folder / "meta.json").is_file():
        return folder, _ENTRIES[memo]
    try:
        meta = json.loads((folder / "meta.json").read_text())
    except (OSError, ValueError):
        meta = None
    if meta is None or meta.get("key") != key:  # missing, partial or stale: build aside, rename in
        shutil.rmtree(folder, ignore_errors=True)
        work = Path(tempfile.mkdtemp(prefix=f".{spec.name}-", dir=folder.parent))
        try:
            built = _build(spec, work)
            (work / "meta.json").write_text(json.dumps(built, sort_keys=True, indent=1) + "\n")
            try:
                os.rename(work, folder)
            except OSError:  # another process renamed its identical folder in first
                if not (folder / "meta.json").is_file():
                    raise
        finally:
            shutil.rmtree(work, ignore_errors=True)
        meta = json.loads((folder / "meta.json").read_text())
    _ENTRIES[memo] = meta
    return folder, meta


def prepare_library(split: str | None = None) -> list[Path]:
    """Build (or find) the cache folders of the library objects; returns them.

    Worth calling once before forking benchmark workers, so they do not all build at once.
    """
    return [_entry(s)[0] for s in object_library(split)]


def object_mesh(spec: ObjectSpec) -> trimesh.Trimesh:
    """The object's mesh in its object frame (z = 0 the resting face), as a new Trimesh.

    Watertight for library objects; for user meshes as repaired; for URDFs the union of
    their collision geometry (boxes, spheres, cylinders, capsules, meshes).
    """
    if spec.recipe.get("kind") == "user_urdf":
        return _urdf_mesh(Path(spec.recipe["path"]), np.array(spec.recipe["origin_in_link"]))
    folder, _ = _entry(spec)
    return _parse_obj((folder / "mesh.obj").read_text())


def object_com(spec: ObjectSpec) -> np.ndarray:
    """The object's centre of mass [m] in its object frame (uniform density over the solid for
    library objects and user meshes; a user URDF's own inertial frames)."""
    if spec.recipe.get("kind") == "user_urdf":
        return np.array(spec.recipe["base_in_object"][0], dtype=float)
    return np.array(_entry(spec)[1]["com"], dtype=float)


# ---------------------------------------------------------------------------------- user URDF


def _link_pose(client: int, body: int, link: int):
    """World pose of a link's inertial frame (the frame getCollisionShapeData's offsets use)."""
    if link < 0:
        return pybullet.getBasePositionAndOrientation(body, physicsClientId=client)
    state = pybullet.getLinkState(body, link, physicsClientId=client)
    return state[0], state[1]


def _shape_mesh(row) -> trimesh.Trimesh | None:
    shape, dims, filename = row[2], row[3], row[4]
    if shape == pybullet.GEOM_BOX:
        return trimesh.creation.box(extents=dims)
    if shape == pybullet.GEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=dims[0])
    if shape == pybullet.GEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=dims[1], height=dims[0], sections=24)
    if shape == pybullet.GEOM_CAPSULE:
        return trimesh.creation.capsule(height=dims[0], radius=dims[1])
    if shape == pybullet.GEOM_MESH and filename:
        mesh = trimesh.load(filename.decode(), force="mesh")
        mesh.apply_scale(dims)
        return mesh
    return None


def _urdf_geometry(path: Path):
    """Load a URDF at the identity in a private client: (collision mesh in its root link frame,
    root-link-to-inertial pose, total mass)."""
    client = connect(pybullet.DIRECT)
    try:
        try:
            body = pybullet.loadURDF(str(path), physicsClientId=client)
        except pybullet.error as exc:
            raise ObjectError(f"cannot load URDF {path}: {exc}") from exc
        info = pybullet.getDynamicsInfo(body, -1, physicsClientId=client)
        link_T_base = (info[3], info[4])
        pybullet.resetBasePositionAndOrientation(body, *link_T_base, physicsClientId=client)  # link frame = world
        meshes, mass = [], 0.0
        for link in range(-1, pybullet.getNumJoints(body, physicsClientId=client)):
            mass += pybullet.getDynamicsInfo(body, link, physicsClientId=client)[0]
            pos, orn = _link_pose(client, body, link)
            for row in pybullet.getCollisionShapeData(body, link, physicsClientId=client):
                try:
                    mesh = _shape_mesh(row)
                except Exception as exc:
                    raise ObjectError(f"URDF {path}: cannot read collision mesh {row[4]!r}: {exc}") from exc
                if mesh is None:
                    continue
                p, q = pybullet.multiplyTransforms(pos, orn, row[5], row[6])
                tf = np.eye(4)
                tf[:3, :3] = np.array(pybullet.getMatrixFromQuaternion(q)).reshape(3, 3)
                tf[:3, 3] = p
                meshes.append(mesh.apply_transform(tf))
        if not meshes:
            raise ObjectError(f"URDF {path} has no collision geometry")
        return trimesh.util.concatenate(meshes), link_T_base, mass
    finally:
        pybullet.disconnect(physicsClientId=client)


def _resolve_urdf(path: Path, digest: str) -> ObjectSpec:
    mesh, (p_li, q_li), mass = _urdf_geometry(path)
    _check_user_size(path, mesh.extents)
    lo, hi = mesh.bounds
    origin = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]]  # object origin in the link frame
    recipe = {"kind": "user_urdf", "path": str(path), "sha256": digest, "origin_in_link": origin,
              "base_in_object": [list(np.subtract(p_li, origin)), list(q_li)]}
    return ObjectSpec(path.stem, USER, USER, tuple(float(e) for e in mesh.extents), float(mass), recipe, path)


def _urdf_mesh(path: Path, origin: np.ndarray) -> trimesh.Trimesh:
    mesh = _urdf_geometry(path)[0]
    mesh.apply_translation(-origin)
    return mesh


# ----------------------------------------------------------------------------------- PyBullet


def _check_client(client_id: int) -> None:
    if not pybullet.isConnected(physicsClientId=client_id):
        raise ObjectError(f"PyBullet client {client_id} is not connected")


def load_object(client_id: int, spec: ObjectSpec, position_xyz: Sequence[float], yaw: float) -> LoadedObject:
    """Create ``spec``'s body in client ``client_id``, its resting face at ``position_xyz`` [m],
    turned ``yaw`` [rad] about z; set its mass and ``FRICTION``."""
    _check_client(client_id)
    position = [float(v) for v in position_xyz]
    if len(position) != 3 or not all(math.isfinite(v) for v in position + [float(yaw)]):
        raise ObjectError(f"object position must be 3 finite numbers and yaw finite, got {position_xyz}, {yaw}")
    orientation = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    c = client_id
    if spec.recipe.get("kind") == "user_urdf":
        com, base_orn = spec.recipe["base_in_object"]
        try:
            body = pybullet.loadURDF(str(spec.source_path), physicsClientId=c)
        except pybullet.error as exc:
            raise ObjectError(f"cannot load URDF {spec.source_path}: {exc}") from exc
        links = range(-1, pybullet.getNumJoints(body, physicsClientId=c))
        loaded = LoadedObject(body, spec, tuple(com), tuple(base_orn), c)
        set_object_pose(c, loaded, position, orientation)
        for link in links:
            pybullet.changeDynamics(body, link, physicsClientId=c, **FRICTION)
        return loaded
    folder, meta = _entry(spec)
    col = meta["collision"]
    if col["type"] == "box":
        shape = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=col["half_extents"],
                                              collisionFramePosition=col["center"], physicsClientId=c)
    elif col["type"] == "sphere":
        shape = pybullet.createCollisionShape(pybullet.GEOM_SPHERE, radius=col["radius"],
                                              collisionFramePosition=col["center"], physicsClientId=c)
    else:  # an OBJ with one group per convex hull: PyBullet makes one compound of hulls
        shape = pybullet.createCollisionShape(pybullet.GEOM_MESH, fileName=str(folder / col["file"]),
                                              physicsClientId=c)
    visual = pybullet.createVisualShape(pybullet.GEOM_MESH, fileName=str(folder / "mesh.obj"),
                                        rgbaColor=spec.recipe.get("color", [0.7, 0.7, 0.7, 1]), physicsClientId=c)
    # createMultiBody's basePosition is the link (object) frame; the inertial frame sits at the COM.
    body = pybullet.createMultiBody(baseMass=spec.mass, baseCollisionShapeIndex=shape, baseVisualShapeIndex=visual,
                                    basePosition=position, baseOrientation=orientation,
                                    baseInertialFramePosition=meta["com"], physicsClientId=c)
    pybullet.changeDynamics(body, -1, localInertiaDiagonal=meta["inertia_diag"], physicsClientId=c, **FRICTION)
    return LoadedObject(body, spec, tuple(meta["com"]), (0.0, 0.0, 0.0, 1.0), c)


def remove_object(client_id: int, loaded: LoadedObject) -> None:
    """Remove the object's body from its client."""
    pybullet.removeBody(loaded.body_id, physicsClientId=client_id)


def pose_of(client_id: int, loaded: LoadedObject) -> tuple[np.ndarray, np.ndarray]:
    """World position of the object origin (bottom centre) [m] and its (x, y, z, w) quaternion."""
    pos, orn = pybullet.getBasePositionAndOrientation(loaded.body_id, physicsClientId=client_id)
    inv_p, inv_q = pybullet.invertTransform(loaded.com_offset, loaded.base_orientation_offset)
    p, q = pybullet.multiplyTransforms(pos, orn, inv_p, inv_q)
    return np.array(p), np.array(q)


def set_object_pose(client_id: int, loaded: LoadedObject, position_xyz: Sequence[float],
                    orientation_xyzw: Sequence[float] = (0.0, 0.0, 0.0, 1.0)) -> None:
    """Teleport the object so that its origin is at ``position_xyz`` [m] with that orientation."""
    p, q = pybullet.multiplyTransforms(position_xyz, orientation_xyzw, loaded.com_offset,
                                       loaded.base_orientation_offset)
    pybullet.resetBasePositionAndOrientation(loaded.body_id, p, q, physicsClientId=client_id)
