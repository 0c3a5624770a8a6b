"""The Unitree B1 + Z1 robot: locate its URDF, prepare it for simulation and control, and
describe it (joint and frame names, limits, stand pose, arm home, camera mounts).

The URDF comes from the PyPI package ``example-robot-data`` (BSD-3). ``prepare_urdf`` writes a
derived copy into the DeViGrasp cache (see ``devigrasp.paths.cache_dir``) that fixes what
ROBOT-NOTES measured as traps of the original:

- ``package://`` mesh paths are resolved to absolute paths;
- the heavy ``.dae`` visuals are replaced by the link's collision primitives (load ~0.2 s
  instead of ~5 s, a camera frame ~17 ms cheaper);
- the fixed joint ``gripperStator`` is renamed ``gripperStator_joint`` (it clashes with the
  link of the same name: placo raises "Several frames match the filter");
- the two gripper STLs (~66 k triangles, collided by PyBullet as their convex hulls, which
  fills the gap between the jaws with a 24° wedge) are split into x-slabs, each slab into
  z-clusters, and each cluster convex-hulled as its own ``<collision>``; thin box pads sit on
  both inner jaw faces; the visuals are the same construction with 4 cm slabs
  (``VISUAL_SLAB``: the wrist camera renders them over most of its frame);
- a ``grasp_point`` frame is added where the jaws pinch a 40 mm object (see
  ``RobotDescription.grasp_point_for_width`` for other widths);
- every joint's damping and friction is set to 0 (the Z1's 1.0 diverges at >= 1 ms steps);
- the root ``base`` link gets a valid (diagonal) inertia so PyBullet stops warning.

The prepared file is keyed by a hash of the source URDF and ``PREPARE_VERSION``; it is
rebuilt only when either changes.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from .paths import cache_dir

PREPARE_VERSION = 6
"""Bump when ``prepare_urdf`` changes what it writes (invalidates the cache)."""
GRIPPER_COLLISION_VERSION = 5
"""Bump when the gripper's *collision* geometry changes: grasp sets are keyed on it (a change
of visuals only, as in ``PREPARE_VERSION`` 6, leaves the shipped grasp sets valid)."""
VISUAL_SLAB = 0.04
"""[m] x-slab length of the gripper's visual hulls. The wrist camera looks down the jaws'
x-slabs, so the renderer pays for every slab's triangles over most of the frame: the 1 cm
collision slabs (~1,600 faces) made a 96×54 wrist frame 4.4 ms, 4 cm slabs (~470 faces) 2.2 ms,
with the jaws' silhouette in that frame 0.538 against 0.543 of its pixels."""

URDF_RELPATH = "cmeel.prefix/share/example-robot-data/robots/b1_description/urdf/b1-z1.urdf"

LEGS = ("FR", "FL", "RR", "RL")
"""Leg order used by DeViGrasp (and PyBullet's joint order in this URDF). Pinocchio orders
FL, FR, RL, RR: always map joints by name, never by index."""

LEG_JOINTS = tuple(f"{leg}_{part}_joint" for leg in LEGS for part in ("hip", "thigh", "calf"))
ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 7))
GRIPPER_JOINT = "jointGripper"
FOOT_FRAMES = tuple(f"{leg}_foot" for leg in LEGS)
FOOT_RADIUS = 0.04
"""Collision-sphere radius of the feet [m]."""

TRUNK_LINK = "trunk"
ARM_BASE_LINK = "link00"
"""The Z1 mount. The *arm-base frame* of the 9-D command (DESIGN §3) sits here, yaw-aligned
with the trunk and gravity-aligned in roll and pitch."""
WRIST_LINK = "link06"
GRIPPER_STATOR_LINK = "gripperStator"
GRIPPER_MOVER_LINK = "gripperMover"
GRASP_FRAME = "grasp_point"

# Geometry of the Z1 gripper in the gripperStator frame (ROBOT-NOTES "The Z1 gripper").
FIXED_PAD_Z = -0.009
"""Height of the fixed (lower) jaw's flat pad in the gripperStator frame [m]."""
PAD_X_RANGE = (0.121, 0.149)
"""Extent of the jaw pads along the gripper's x axis [m] (149 mm is the tip)."""
GRASP_X = 0.135
"""Along-jaw position of the pinch point [m]: centred on the pads, ~14 mm behind the tips."""
NOMINAL_GRASP_WIDTH = 0.04
"""Object width [m] the ``grasp_point`` frame is placed for."""
GRIPPER_PIVOT_X = 0.049
"""x of ``jointGripper`` in the gripperStator frame [m]."""
GRIPPER_TIP_RADIUS = 0.100
"""Distance from the gripper pivot to the moving tip [m]: tip aperture ≈ 0.1·sin|q|."""
GRIPPER_USABLE_OPEN = -1.2
"""Beyond about -1.2 rad the moving tip swings behind the fixed jaw and cannot pinch."""


class RobotModelError(RuntimeError):
    """The robot's URDF could not be found, or it does not have the expected shape."""


@dataclass(frozen=True)
class JointLimit:
    lower: float
    """[rad]"""
    upper: float
    """[rad]"""
    effort: float
    """[N·m]"""
    velocity: float
    """[rad/s]"""


@dataclass(frozen=True)
class CameraMount:
    """A camera rigidly attached to a robot link.

    The camera frame follows OpenCV: x right, y down, z forward (optical axis). ``xyz`` and
    ``rpy`` place it in the link frame; ``rpy`` rotates the link frame's axes onto a *viewing*
    frame whose x is the optical axis, y left and z up (roll, pitch, yaw in radians, applied as
    ``R = Rz(yaw) Ry(pitch) Rx(roll)``), so ``rpy=(0, 0.3, 0)`` looks along the link's x,
    pitched 0.3 rad down.
    """

    name: str
    link: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    width: int = 96
    height: int = 54
    hfov_deg: float = 69.0
    near: float = 0.05
    """[m]"""
    far: float = 3.0
    """[m]"""

    def T_link_camera(self) -> np.ndarray:
        """4×4 pose of the OpenCV camera frame in the link frame."""
        T = np.eye(4)
        # viewing frame (x forward, y left, z up) -> OpenCV (x right, y down, z forward)
        view_to_cv = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
        T[:3, :3] = rpy_to_matrix(self.rpy) @ view_to_cv
        T[:3, 3] = self.xyz
        return T

    def intrinsics(self) -> np.ndarray:
        """3×3 pinhole matrix ``K`` (square pixels), OpenCV convention: pixel (u, v) is centred
        at integer coordinates (u, v).

        The principal point (W/2, H/2 − 1) is where PyBullet's TinyRenderer actually samples
        (it rasterises at pixel corners and flips rows): fitted against the analytic depth of
        a tilted plane, this K back-projects every pixel to within 1 mm at 1.8 m, where the
        textbook (W/2 − 0.5, H/2 − 0.5) is off by half a pixel (1 cm).
        """
        fx = (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)
        return np.array(
            [[fx, 0.0, self.width / 2.0], [0.0, fx, self.height / 2.0 - 1.0], [0.0, 0.0, 1.0]]
        )

    @property
    def vfov_deg(self) -> float:
        fx = self.intrinsics()[0, 0]
        return math.degrees(2.0 * math.atan((self.height / 2.0) / fx))


def rpy_to_matrix(rpy) -> np.ndarray:
    """Rotation matrix ``Rz(yaw) Ry(pitch) Rx(roll)`` (URDF convention)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


FORWARD_CAMERA = CameraMount(name="forward", link=TRUNK_LINK, xyz=(0.335, 0.0, 0.04), rpy=(0.0, 0.15, 0.0))
"""On the trunk's front face, pitched 0.15 rad down: sees table tops 0.25–0.75 m high from
1.5 m away (vertical FOV ±21°) and the object until the wrist camera takes over up close."""
WRIST_CAMERA = CameraMount(name="wrist", link=WRIST_LINK, xyz=(0.0, 0.07, 0.01), rpy=(0.0, 0.0, -0.35))
"""Beside the Z1's last link (7 cm to its left), toed in 0.35 rad to look through the side of
the open jaws at the pinch point ~0.19 m ahead. A camera behind the gripper looking along it
sees mostly the gripper stator; from the side it sees the object between the jaws."""


@dataclass(frozen=True)
class RobotDescription:
    """Everything the world and the controllers need to know about the robot, in one place."""

    urdf_path: Path
    """The prepared URDF (see ``prepare_urdf``)."""
    source_urdf: Path
    leg_joints: tuple[str, ...] = LEG_JOINTS
    arm_joints: tuple[str, ...] = ARM_JOINTS
    gripper_joint: str = GRIPPER_JOINT
    foot_frames: tuple[str, ...] = FOOT_FRAMES
    foot_radius: float = FOOT_RADIUS
    trunk_link: str = TRUNK_LINK
    arm_base_link: str = ARM_BASE_LINK
    wrist_link: str = WRIST_LINK
    grasp_frame: str = GRASP_FRAME
    limits: dict[str, JointLimit] = field(default_factory=dict)
    stand_leg_pose: dict[str, float] = field(default_factory=dict)
    """Per leg joint [rad]: hip 0, thigh 0.8, calf -1.6 (trunk ≈ 0.50 m above flat ground)."""
    arm_home: dict[str, float] = field(default_factory=dict)
    """Per arm joint [rad]: (0, 0.6, -0.9, 0.3, 0, 0)."""
    stand_height: float = 0.50
    """Trunk height the controller holds over flat ground [m] (ROBOT-NOTES: ≈ 0.50)."""

    @property
    def spawn_height(self) -> float:
        """Trunk height [m] at which the stand pose's foot spheres just touch flat ground:
        thigh and calf are 0.35 m each, so 0.35·(cos q_thigh + cos(q_thigh + q_calf)) + r
        (0.528 m for thigh 0.8, calf -1.6); the controller then settles to ``stand_height``."""
        thigh = self.stand_leg_pose["FR_thigh_joint"]
        calf = self.stand_leg_pose["FR_calf_joint"]
        return 0.35 * (math.cos(thigh) + math.cos(thigh + calf)) + self.foot_radius
    cameras: tuple[CameraMount, ...] = (FORWARD_CAMERA, WRIST_CAMERA)
    arm_base_offset: tuple[float, float, float] = (0.35, 0.0, 0.09)
    """Position of the arm base (``link00``) in the trunk frame [m]."""

    @property
    def actuated_joints(self) -> tuple[str, ...]:
        return self.leg_joints + self.arm_joints + (self.gripper_joint,)

    def camera(self, name: str) -> CameraMount:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"unknown camera {name!r}; valid: {[c.name for c in self.cameras]}")

    @staticmethod
    def grasp_point_for_width(width: float) -> np.ndarray:
        """Pinch point [m] in the gripperStator frame for an object ``width`` wide.

        Only the upper jaw moves: the object's centre sits half its width above the fixed
        pad (ROBOT-NOTES: about (0.130–0.135, 0, -0.009 + w/2)).
        """
        if not 0.0 <= width <= 0.1:
            raise ValueError(f"grasp width must be in [0, 0.1] m, got {width}")
        return np.array([GRASP_X, 0.0, FIXED_PAD_Z + width / 2.0])

    @staticmethod
    def gripper_opening_for_width(width: float, margin: float = 0.03) -> float:
        """``jointGripper`` angle [rad] whose tip aperture is ``width + margin``.

        Aperture at the tip ≈ 0.1·sin|q| [m]; clipped to the usable range [-1.2, 0].
        """
        s = min(1.0, max(0.0, (width + margin) / GRIPPER_TIP_RADIUS))
        return max(GRIPPER_USABLE_OPEN, -math.asin(s))

    @staticmethod
    def gripper_aperture(q: float) -> float:
        """Tip aperture [m] for a ``jointGripper`` angle ``q`` [rad]."""
        return GRIPPER_TIP_RADIUS * math.sin(abs(q))


def locate_urdf() -> Path:
    """Path of ``b1-z1.urdf`` inside the installed ``example-robot-data`` package."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as exc:
        raise RobotModelError(
            "the PyPI package 'example-robot-data' is not installed; it provides the Unitree "
            "B1 + Z1 URDF. Install it with: pip install example-robot-data"
        ) from exc
    path = Path(dist.locate_file(URDF_RELPATH))
    if not path.is_file():
        raise RobotModelError(
            f"example-robot-data {dist.version} is installed but has no {URDF_RELPATH} "
            f"(looked at {path}); DeViGrasp was built against example-robot-data 6.x"
        )
    return path


def _robots_root(source: Path) -> Path:
    # .../share/example-robot-data/robots/b1_description/urdf/b1-z1.urdf -> .../share
    return source.parents[4]


def _resolve_package_uri(uri: str, share_root: Path) -> Path:
    if uri.startswith("package://"):
        rel = uri[len("package://"):]
        candidate = share_root / rel
        if not candidate.exists():  # "package://b1_description/..." style
            candidate = share_root / "example-robot-data" / "robots" / rel
        return candidate
    return Path(uri)


def _check_shape(root: ET.Element, source: Path) -> None:
    joints = {j.get("name"): j for j in root.findall("joint")}
    links = {link.get("name") for link in root.findall("link")}
    expected_joints = set(LEG_JOINTS) | set(ARM_JOINTS) | {GRIPPER_JOINT, "gripperStator"}
    missing = sorted(expected_joints - set(joints))
    missing_links = sorted(
        {TRUNK_LINK, ARM_BASE_LINK, WRIST_LINK, GRIPPER_STATOR_LINK, GRIPPER_MOVER_LINK, *FOOT_FRAMES}
        - links
    )
    if missing or missing_links:
        raise RobotModelError(
            f"{source} does not have the shape DeViGrasp expects: missing joints {missing}, "
            f"missing links {missing_links}"
        )
    for name in (*LEG_JOINTS, *ARM_JOINTS, GRIPPER_JOINT):
        if joints[name].get("type") != "revolute" or joints[name].find("limit") is None:
            raise RobotModelError(f"{source}: joint {name!r} is not a limited revolute joint")


def _fmt(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def _support_directions() -> np.ndarray:
    """26 cube directions (faces, edges, corners) plus 16 in between: unit vectors."""
    dirs = [np.array(d, float) for d in np.ndindex(3, 3, 3) if d != (1, 1, 1)]
    dirs = [d - 1.0 for d in dirs]
    golden = math.pi * (3.0 - math.sqrt(5.0))
    for i in range(16):
        z = 1.0 - 2.0 * (i + 0.5) / 16
        r = math.sqrt(1.0 - z * z)
        dirs.append(np.array([r * math.cos(golden * i), r * math.sin(golden * i), z]))
    d = np.array(dirs)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


_SUPPORT_DIRS = _support_directions()


def _low_poly_hull(points: np.ndarray):
    """Convex hull of the points' support points along ``_SUPPORT_DIRS``.

    Keeps flat axis-aligned faces (the jaw pads) exact and bounds the hull to ~80 faces, so
    collision and TinyRenderer stay cheap (the full hulls of the STLs have ~36 k faces).
    """
    import trimesh

    support = points[np.unique(np.argmax(points @ _SUPPORT_DIRS.T, axis=0))]
    try:
        return trimesh.convex.convex_hull(support)
    except Exception:  # degenerate support set: fall back to the full hull
        return trimesh.convex.convex_hull(points)


def _surface_points(mesh_path: Path, seed: int = 0) -> np.ndarray:
    """A gripper STL's vertices and 40,000 points sampled on its surface (seeded)."""
    import trimesh

    mesh = trimesh.load(mesh_path, force="mesh")
    pts, _ = trimesh.sample.sample_surface(mesh, 40000, seed=seed)
    return np.vstack([pts, mesh.vertices])


def _slab_hulls(pts: np.ndarray, slab: float, gap: float):
    """Split a gripper's surface points (``_surface_points``) into convex pieces: x-slabs, each
    split into z-clusters at gaps.

    Returns a list of ``trimesh.Trimesh`` convex hulls (each a valid PyBullet convex shape).
    Adjacent slabs overlap by 0.5 mm so the union has no cracks.
    """
    lo, hi = pts[:, 0].min(), pts[:, 0].max()  # the vertices are among the points: the mesh's x bounds
    n = max(1, int(math.ceil((hi - lo) / slab)))
    edges = np.linspace(lo, hi, n + 1)
    hulls = []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = pts[(pts[:, 0] >= a - 0.0005) & (pts[:, 0] <= b + 0.0005)]
        if len(sel) < 8:
            continue
        order = np.argsort(sel[:, 2])
        z = sel[order, 2]
        cuts = np.where(np.diff(z) > gap)[0]
        for chunk in np.split(sel[order], cuts + 1):
            if len(chunk) < 8 or np.ptp(chunk, axis=0).min() < 1e-4:
                continue
            hulls.append(_low_poly_hull(chunk))
    return hulls


def _gripper_pieces(share_root: Path, out_dir: Path) -> dict[str, tuple[list[Path], Path]]:
    """Per gripper link: its convex collision hulls (1 cm x-slabs) and one visual mesh (the
    same construction at ``VISUAL_SLAB``, concatenated)."""
    import trimesh

    coll = share_root / "example-robot-data" / "robots" / "z1_description" / "meshes" / "collision"
    pieces: dict[str, tuple[list[Path], Path]] = {}
    for link, stl in ((GRIPPER_STATOR_LINK, "z1_GripperStator.STL"), (GRIPPER_MOVER_LINK, "z1_GripperMover.STL")):
        src = coll / stl
        if not src.is_file():
            raise RobotModelError(f"gripper collision mesh missing: {src}")
        pts = _surface_points(src)
        hulls = _slab_hulls(pts, slab=0.01, gap=0.004)
        paths = []
        for i, hull in enumerate(hulls):
            p = out_dir / f"{link}_hull{i:02d}.obj"
            hull.export(p)
            paths.append(p)
        visual = out_dir / f"{link}_visual.obj"
        trimesh.util.concatenate(_slab_hulls(pts, slab=VISUAL_SLAB, gap=0.004)).export(visual)
        pieces[link] = (paths, visual)
    return pieces


# Links whose only geometry was a .dae visual: a plain cylinder keeps the arm whole in pictures
# (visual only; they had no collision shape and get none).
_EXTRA_VISUALS = {
    "link01": ((0.0, 0.0, 0.02), (0.0, 0.0, 0.0), 0.0325, 0.05),
    "link05": ((0.025, 0.0, 0.0), (0.0, math.pi / 2, 0.0), 0.03, 0.05),
}


def _add_cylinder_visual(link: ET.Element, xyz, rpy, radius: float, length: float) -> None:
    vis = ET.SubElement(link, "visual")
    ET.SubElement(vis, "origin", xyz=_fmt(xyz), rpy=_fmt(rpy))
    geo = ET.SubElement(vis, "geometry")
    ET.SubElement(geo, "cylinder", radius=f"{radius:g}", length=f"{length:g}")
    ET.SubElement(vis, "material", name="light_blue")


def _add_box_pad(link: ET.Element, center, size) -> None:
    for tag in ("collision", "visual"):
        el = ET.SubElement(link, tag)
        ET.SubElement(el, "origin", xyz=_fmt(center), rpy="0 0 0")
        geo = ET.SubElement(el, "geometry")
        ET.SubElement(geo, "box", size=_fmt(size))
        if tag == "visual":
            ET.SubElement(el, "material", name="pad")


def prepare_urdf(source: Path | None = None, out_dir: Path | None = None) -> Path:
    """Write the simulation- and control-ready URDF (see the module docstring); return its path."""
    source = Path(source) if source is not None else locate_urdf()
    text = source.read_bytes()
    key = hashlib.sha256(text + f"v{PREPARE_VERSION}".encode()).hexdigest()[:12]
    out_dir = Path(out_dir) if out_dir is not None else cache_dir("robot", f"b1z1-{key}")
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / "b1-z1-devigrasp.urdf"
    if target.is_file():
        return target

    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise RobotModelError(f"{source} is not valid XML: {exc}") from exc
    _check_shape(root, source)
    share_root = _robots_root(source)

    mat = ET.SubElement(root, "material", name="pad")
    ET.SubElement(mat, "color", rgba="0.15 0.15 0.15 1")

    for link in root.findall("link"):
        name = link.get("name")
        for vis in list(link.findall("visual")):
            link.remove(vis)
        if name in (GRIPPER_STATOR_LINK, GRIPPER_MOVER_LINK):
            for col in list(link.findall("collision")):
                link.remove(col)
            continue
        # Visuals = collision primitives (cheap to render, honest about what collides).
        for col in link.findall("collision"):
            geo = col.find("geometry")
            if geo is None or geo.find("mesh") is not None:
                continue
            size = [float(s) for s in geo.find("box").get("size").split()] if geo.find("box") is not None else None
            if size is not None and max(size) < 0.01:
                continue  # the imu's 1 mm marker box
            vis = ET.SubElement(link, "visual")
            for child in col:
                vis.append(child)
            ET.SubElement(vis, "material", name="light_blue" if name.startswith(("link", "gripper")) else "silver")
        for mesh in link.iter("mesh"):
            mesh.set("filename", str(_resolve_package_uri(mesh.get("filename"), share_root)))

    links = {link.get("name"): link for link in root.findall("link")}
    for name, (xyz, rpy, radius, length) in _EXTRA_VISUALS.items():
        _add_cylinder_visual(links[name], xyz, rpy, radius, length)
    pieces = _gripper_pieces(share_root, out_dir)
    for link_name, (paths, visual) in pieces.items():
        link = links[link_name]
        for tag, files in (("collision", paths), ("visual", [visual])):
            for p in files:
                el = ET.SubElement(link, tag)
                ET.SubElement(el, "origin", xyz="0 0 0", rpy="0 0 0")
                geo = ET.SubElement(el, "geometry")
                ET.SubElement(geo, "mesh", filename=str(p), scale="1 1 1")
                if tag == "visual":
                    ET.SubElement(el, "material", name="dark_blue")
    # Thin pads on both inner jaw faces (28 × 56 × 4.5 mm at the tips).
    pad_len = PAD_X_RANGE[1] - PAD_X_RANGE[0]
    _add_box_pad(links[GRIPPER_STATOR_LINK], (sum(PAD_X_RANGE) / 2, 0.0, FIXED_PAD_Z - 0.00225), (pad_len, 0.056, 0.0045))
    _add_box_pad(
        links[GRIPPER_MOVER_LINK],
        (sum(PAD_X_RANGE) / 2 - GRIPPER_PIVOT_X, 0.0, FIXED_PAD_Z + 0.00225),
        (pad_len, 0.056, 0.0045),
    )

    for joint in root.findall("joint"):
        if joint.get("name") == "gripperStator":
            joint.set("name", "gripperStator_joint")
        dyn = joint.find("dynamics")
        if dyn is not None:
            dyn.set("damping", "0")
            dyn.set("friction", "0")

    base = links["base"]
    inertia = base.find("inertial/inertia")
    inertia.attrib.update(ixx="1e-6", iyy="1e-6", izz="1e-6", ixy="0", ixz="0", iyz="0")

    # The grasp point: where the jaws pinch a NOMINAL_GRASP_WIDTH object.
    gp = RobotDescription.grasp_point_for_width(NOMINAL_GRASP_WIDTH)
    joint = ET.SubElement(root, "joint", name=f"{GRASP_FRAME}_joint", type="fixed")
    ET.SubElement(joint, "origin", xyz=_fmt(gp), rpy="0 0 0")
    ET.SubElement(joint, "parent", link=GRIPPER_STATOR_LINK)
    ET.SubElement(joint, "child", link=GRASP_FRAME)
    gl = ET.SubElement(root, "link", name=GRASP_FRAME)
    inert = ET.SubElement(gl, "inertial")
    ET.SubElement(inert, "mass", value="1e-6")
    ET.SubElement(inert, "inertia", ixx="1e-9", iyy="1e-9", izz="1e-9", ixy="0", ixz="0", iyz="0")

    for tr in list(root.findall("transmission")):
        root.remove(tr)
    tmp = target.with_suffix(".tmp")
    ET.ElementTree(root).write(tmp, encoding="utf-8", xml_declaration=True)
    tmp.replace(target)  # atomic: parallel workers never see a half-written file
    return target


def _parse_limits(urdf: Path) -> dict[str, JointLimit]:
    root = ET.parse(urdf).getroot()
    out = {}
    for j in root.findall("joint"):
        lim = j.find("limit")
        if j.get("type") == "revolute" and lim is not None:
            out[j.get("name")] = JointLimit(
                float(lim.get("lower")), float(lim.get("upper")), float(lim.get("effort")), float(lim.get("velocity"))
            )
    return out


@lru_cache(maxsize=4)
def load_robot_description(source: str | None = None) -> RobotDescription:
    """Locate, prepare and describe the B1 + Z1 (cached per process)."""
    src = Path(source) if source else locate_urdf()
    urdf = prepare_urdf(src)
    stand = {}
    for leg in LEGS:
        stand[f"{leg}_hip_joint"] = 0.0
        stand[f"{leg}_thigh_joint"] = 0.8
        stand[f"{leg}_calf_joint"] = -1.6
    home = dict(zip(ARM_JOINTS, (0.0, 0.6, -0.9, 0.3, 0.0, 0.0)))
    return RobotDescription(
        urdf_path=urdf, source_urdf=src, limits=_parse_limits(urdf), stand_leg_pose=stand, arm_home=home
    )
