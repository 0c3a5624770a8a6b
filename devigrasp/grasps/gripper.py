"""The Z1 gripper alone (``gripperStator``, ``gripperMover``, ``link06``), as a URDF for the
sampler's collision checks, made from the prepared robot file and cached.
"""

from __future__ import annotations

import hashlib
import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import trimesh

from devigrasp.sim import robot as R
from devigrasp.sim.paths import cache_dir

from .grasp_set import GraspError

def _origin(el: ET.Element | None) -> np.ndarray:
    T = np.eye(4)
    if el is None:
        return T
    xyz = [float(v) for v in el.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in el.get("rpy", "0 0 0").split()]
    T[:3, :3] = R.rpy_to_matrix(rpy)
    T[:3, 3] = xyz
    return T


def _matrix_to_rpy(Rm: np.ndarray) -> tuple[float, float, float]:
    pitch = math.asin(max(-1.0, min(1.0, -Rm[2, 0])))
    return math.atan2(Rm[2, 1], Rm[2, 2]), pitch, math.atan2(Rm[1, 0], Rm[0, 0])


def _fmt(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in v)


def _geometry_points(col: ET.Element) -> np.ndarray:
    """Points whose convex hull is a ``<collision>``'s shape, in its link frame."""
    geo = col.find("geometry")
    T = _origin(col.find("origin"))
    if geo.find("mesh") is not None:
        m = geo.find("mesh")
        scale = [float(s) for s in m.get("scale", "1 1 1").split()]
        pts = trimesh.load(m.get("filename"), force="mesh").vertices * scale
    elif geo.find("box") is not None:
        half = np.array([float(s) for s in geo.find("box").get("size").split()]) / 2
        pts = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    elif geo.find("cylinder") is not None:
        r, L = float(geo.find("cylinder").get("radius")), float(geo.find("cylinder").get("length"))
        a = np.linspace(0, 2 * math.pi, 48, endpoint=False)
        ring = np.column_stack([r * np.cos(a), r * np.sin(a)])
        pts = np.vstack([np.column_stack([ring, np.full(len(a), z)]) for z in (-L / 2, L / 2)])
    elif geo.find("sphere") is not None:
        pts = trimesh.creation.icosphere(2, float(geo.find("sphere").get("radius"))).vertices
    else:
        raise GraspError(f"unsupported collision geometry {ET.tostring(geo)[:80]!r} in the gripper")
    return pts @ T[:3, :3].T + T[:3, 3]


def _link_points(link: ET.Element) -> np.ndarray:
    return np.vstack([_geometry_points(c) for c in link.findall("collision")])


@dataclass(frozen=True)
class GripperModel:
    """The Z1 gripper as the collision check sees it (from the prepared robot URDF).

    ``urdf``: a gripper-only URDF whose root link is ``gripperStator`` (``link06`` fixed behind
    it, ``gripperMover`` on ``jointGripper``). ``stator_points`` (stator frame) and
    ``mover_points`` (mover frame) are the vertices of every collision hull, box and cylinder.
    """

    urdf: Path
    stator_points: np.ndarray
    mover_points: np.ndarray
    T_stator_pivot: np.ndarray
    pivot_axis: np.ndarray

    def points(self, q: np.ndarray) -> np.ndarray:
        """(B, P, 3) gripper points in the stator frame for ``jointGripper`` angles ``q`` (B,)."""
        q = np.atleast_1d(np.asarray(q, dtype=float))
        k = self.pivot_axis
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        s, c = np.sin(q)[:, None, None], np.cos(q)[:, None, None]
        Rq = np.eye(3) + s * K + (1 - c) * (K @ K)  # Rodrigues, (B, 3, 3)
        Rm = self.T_stator_pivot[:3, :3] @ Rq
        mover = np.einsum("bij,pj->bpi", Rm, self.mover_points) + self.T_stator_pivot[:3, 3]
        stator = np.broadcast_to(self.stator_points, (len(q),) + self.stator_points.shape)
        return np.concatenate([stator, mover], axis=1)

    def lowest(self, T_stator: np.ndarray, q: np.ndarray) -> np.ndarray:
        """(B,) lowest z [m] of the gripper's vertices for stator poses (B, 4, 4), angles (B,)."""
        q = np.asarray(q, dtype=float)
        r = T_stator[:, 2, :3]  # world z as a function of stator-frame coordinates
        k = self.pivot_axis
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        Rq = np.eye(3) + np.sin(q)[:, None, None] * K + (1 - np.cos(q))[:, None, None] * (K @ K)
        Rm = self.T_stator_pivot[:3, :3] @ Rq  # (B, 3, 3) mover frame -> stator frame
        v = np.einsum("bji,bj->bi", Rm, r)  # r^T Rm
        z_stator = (r @ self.stator_points.T).min(axis=1)
        z_mover = (v @ self.mover_points.T).min(axis=1) + r @ self.T_stator_pivot[:3, 3]
        return np.minimum(z_stator, z_mover) + T_stator[:, 2, 3]


@lru_cache(maxsize=2)
def gripper_model(robot_urdf: str | None = None) -> GripperModel:
    """Build (once per prepared URDF, cached on disk) the gripper-only model."""
    src = Path(robot_urdf) if robot_urdf else R.load_robot_description().urdf_path
    text = src.read_bytes()
    key = hashlib.sha256(text + b"gripper-v1").hexdigest()[:12]
    root = ET.fromstring(text)
    links = {link.get("name"): link for link in root.findall("link")}
    joints = {j.find("child").get("link"): j for j in root.findall("joint")}
    try:
        stator, mover, wrist = links[R.GRIPPER_STATOR_LINK], links[R.GRIPPER_MOVER_LINK], links[R.WRIST_LINK]
        j_stator, j_grip = joints[R.GRIPPER_STATOR_LINK], joints[R.GRIPPER_MOVER_LINK]
    except KeyError as exc:
        raise GraspError(f"{src} lacks the gripper link or joint {exc}") from exc
    if j_stator.find("parent").get("link") != R.WRIST_LINK or j_grip.get("name") != R.GRIPPER_JOINT:
        raise GraspError(f"{src}: unexpected gripper chain")
    T_wrist_stator = _origin(j_stator.find("origin"))
    T_stator_wrist = np.linalg.inv(T_wrist_stator)
    out = cache_dir("grasps", f"gripper-{key}") / "z1_gripper.urdf"
    if not out.is_file():
        new = ET.Element("robot", name="z1_gripper")
        for link in (stator, wrist, mover):
            el = ET.fromstring(ET.tostring(link))
            for vis in el.findall("visual"):
                el.remove(vis)
            new.append(el)
        fixed = ET.SubElement(new, "joint", name="wrist_behind_stator", type="fixed")
        ET.SubElement(fixed, "origin", xyz=_fmt(T_stator_wrist[:3, 3]), rpy=_fmt(_matrix_to_rpy(T_stator_wrist[:3, :3])))
        ET.SubElement(fixed, "parent", link=R.GRIPPER_STATOR_LINK)
        ET.SubElement(fixed, "child", link=R.WRIST_LINK)
        new.append(ET.fromstring(ET.tostring(j_grip)))
        tmp = out.with_suffix(f".{os.getpid()}.tmp")
        ET.ElementTree(new).write(tmp, encoding="utf-8", xml_declaration=True)
        os.replace(tmp, out)
    wrist_pts = _link_points(wrist) @ T_stator_wrist[:3, :3].T + T_stator_wrist[:3, 3]
    axis = np.array([float(v) for v in j_grip.find("axis").get("xyz").split()])
    return GripperModel(out, np.vstack([_link_points(stator), wrist_pts]), _link_points(mover),
                        _origin(j_grip.find("origin")), axis / np.linalg.norm(axis))
