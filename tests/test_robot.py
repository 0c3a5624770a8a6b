"""The prepared B1 + Z1 URDF: names, frames, the fixes of ROBOT-NOTES, clear errors."""

from __future__ import annotations

import math
import time
import xml.etree.ElementTree as ET

import numpy as np
import pybullet as pb
import pytest

from devigrasp.sim.robot import (
    ARM_JOINTS, LEG_JOINTS, RobotDescription, RobotModelError, locate_urdf, prepare_urdf,
)


def _load(urdf, fixed=False):
    c = pb.connect(pb.DIRECT)
    t0 = time.perf_counter()
    body = pb.loadURDF(str(urdf), [0, 0, 0.6], useFixedBase=fixed, flags=pb.URDF_USE_INERTIA_FROM_FILE,
                       physicsClientId=c)
    return c, body, time.perf_counter() - t0


def test_source_urdf_is_found_in_the_installed_package():
    path = locate_urdf()
    assert path.name == "b1-z1.urdf" and path.is_file()
    assert "example-robot-data" in str(path)


def test_prepared_robot_has_the_expected_joints_and_frames(robot_description):
    c, body, load_s = _load(robot_description.urdf_path)
    try:
        names = {pb.getJointInfo(body, i, physicsClientId=c)[1].decode(): i
                 for i in range(pb.getNumJoints(body, physicsClientId=c))}
        links = {pb.getJointInfo(body, i, physicsClientId=c)[12].decode()
                 for i in range(pb.getNumJoints(body, physicsClientId=c))}
        for joint in (*LEG_JOINTS, *ARM_JOINTS, "jointGripper"):
            assert pb.getJointInfo(body, names[joint], physicsClientId=c)[2] == pb.JOINT_REVOLUTE
        assert "gripperStator" not in names, "the joint that clashes with the link must be renamed"
        assert {"grasp_point", "gripperStator", "gripperMover", "link00", "link06"} <= links
        assert {f"{leg}_foot" for leg in ("FR", "FL", "RR", "RL")} <= links
        # the damping that diverges at >= 1 ms steps is gone
        for joint in (*ARM_JOINTS, "jointGripper"):
            assert pb.getJointInfo(body, names[joint], physicsClientId=c)[6] == 0.0
        assert load_s < 2.0, f"prepared URDF should load fast (no .dae), took {load_s:.2f} s"
    finally:
        pb.disconnect(c)


def test_no_dae_visuals_and_low_poly_gripper(robot_description):
    root = ET.parse(robot_description.urdf_path).getroot()
    meshes = [m.get("filename") for m in root.iter("mesh")]
    assert not [m for m in meshes if m.lower().endswith(".dae")]
    assert not [m for m in meshes if m.startswith("package://")]
    import trimesh

    faces = sum(len(trimesh.load(m, force="mesh").faces) for m in set(meshes))
    assert faces < 4000, f"gripper meshes should be low-poly, have {faces} faces"
    # The rendered jaws: one coarse mesh per jaw (the wrist camera pays for every triangle),
    # covering the same space as the fine collision hulls it stands for.
    links = {link.get("name"): link for link in root.findall("link")}
    for name in ("gripperStator", "gripperMover"):
        vis = [m.get("filename") for v in links[name].findall("visual") for m in v.iter("mesh")]
        col = [m.get("filename") for c in links[name].findall("collision") for m in c.iter("mesh")]
        assert len(vis) == 1 and len(col) > 5 and vis[0] not in col
        visual = trimesh.load(vis[0], force="mesh")
        assert len(visual.faces) < 400
        hulls = [trimesh.load(c, force="mesh") for c in col]
        lo = np.min([h.bounds[0] for h in hulls], axis=0)
        hi = np.max([h.bounds[1] for h in hulls], axis=0)
        np.testing.assert_allclose(visual.bounds, [lo, hi], atol=1e-3)


def test_jaws_leave_a_gap_when_open(robot_description):
    """The slab hulls keep the space between the jaws free (one hull per STL fills it).

    A probe sphere of 70 % of the local gap, centred between the pads 14 mm behind the tips,
    touches neither jaw at q = -0.3 and -0.6 rad.
    """
    from devigrasp.sim.robot import FIXED_PAD_Z, GRASP_X, GRIPPER_PIVOT_X

    c, body, _ = _load(robot_description.urdf_path, fixed=True)
    try:
        idx = {pb.getJointInfo(body, i, physicsClientId=c)[12].decode(): i
               for i in range(pb.getNumJoints(body, physicsClientId=c))}
        grip = idx["gripperMover"]
        for q in (-0.3, -0.6):
            pb.resetJointState(body, grip, q, physicsClientId=c)
            gap = (GRASP_X - GRIPPER_PIVOT_X) * math.sin(abs(q))
            st = pb.getLinkState(body, idx["gripperStator"], computeForwardKinematics=True, physicsClientId=c)
            centre, _ = pb.multiplyTransforms(st[4], st[5], [GRASP_X, 0, FIXED_PAD_Z + gap / 2], [0, 0, 0, 1])
            shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=0.35 * gap, physicsClientId=c)
            probe = pb.createMultiBody(0, shape, basePosition=centre, physicsClientId=c)
            pb.performCollisionDetection(physicsClientId=c)
            hits = [p for p in pb.getClosestPoints(body, probe, 0.0, physicsClientId=c)
                    if p[3] in (idx["gripperStator"], grip)]
            assert not hits, f"jaws collide with a {0.7 * gap * 1000:.0f} mm probe at q={q}"
            pb.removeBody(probe, physicsClientId=c)
    finally:
        pb.disconnect(c)


def test_description_values(robot_description):
    d = robot_description
    assert d.limits["jointGripper"].lower == pytest.approx(-1.5707)
    assert d.limits["joint4"].upper == pytest.approx(1.5184, abs=1e-3)
    assert d.stand_leg_pose["FR_thigh_joint"] == 0.8 and d.stand_leg_pose["RL_calf_joint"] == -1.6
    assert tuple(d.arm_home.values()) == (0.0, 0.6, -0.9, 0.3, 0.0, 0.0)
    assert RobotDescription.gripper_aperture(RobotDescription.gripper_opening_for_width(0.03)) == pytest.approx(0.06)
    assert RobotDescription.gripper_opening_for_width(0.2) == -1.2  # clipped to the usable range
    cam = d.camera("forward")
    K = cam.intrinsics()
    assert K[0, 0] == pytest.approx(48 / math.tan(math.radians(34.5)))
    assert np.allclose(np.linalg.det(cam.T_link_camera()[:3, :3]), 1.0)
    with pytest.raises(KeyError, match="forward"):
        d.camera("rear")


def test_malformed_or_wrong_urdf_gives_a_clear_error(tmp_path):
    bad = tmp_path / "robots" / "x" / "y" / "z" / "bad.urdf"
    bad.parent.mkdir(parents=True)
    bad.write_text("<robot name='r'><link name='base'/></robot>")
    with pytest.raises(RobotModelError, match="missing joints"):
        prepare_urdf(bad, out_dir=tmp_path / "out")
    bad.write_text("<robot name='r'><link")
    with pytest.raises(RobotModelError, match="not valid XML"):
        prepare_urdf(bad, out_dir=tmp_path / "out2")
