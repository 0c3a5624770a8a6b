"""Cameras: depth is metric camera-frame z, masks mark the target, poses follow OpenCV."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from devigrasp.sim.robot import CameraMount
from devigrasp.sim.cameras import look_at, render


@pytest.fixture()
def client():
    c = pb.connect(pb.DIRECT)
    yield c
    pb.disconnect(c)


def test_depth_of_a_plane_at_known_distance(client):
    """A camera 1.2 m above a plane, looking straight down, reads 1.2 m at every pixel (±1 cm);
    tilted 30°, the plane's camera-frame z at each pixel matches the analytic ray–plane hit."""
    pb.createMultiBody(0, pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=client),
                       pb.createVisualShape(pb.GEOM_BOX, halfExtents=[5, 5, 0.0005], physicsClientId=client),
                       physicsClientId=client)
    mount = CameraMount(name="test", link="", xyz=(0, 0, 0), rpy=(0, 0, 0))
    T = look_at([0.0, 0.0, 1.2], [0.0, 0.0, 0.0], up=(1.0, 0.0, 0.0))
    img = render(client, mount, T, None)
    assert img.depth.dtype == np.float32 and img.depth.shape == (54, 96)
    np.testing.assert_allclose(img.depth, 1.2, atol=0.01)

    T = look_at([0.0, 0.0, 1.2], [0.6928, 0.0, 0.0], up=(0.0, 0.0, 1.0))  # 30° from vertical
    img = render(client, mount, T, None)
    v, u = np.mgrid[0:54, 0:96]
    rays = np.linalg.inv(img.K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    dirs_world = T[:3, :3] @ rays  # camera-frame z = 1 per ray
    z_expected = (-T[2, 3] / dirs_world[2]).reshape(54, 96)
    np.testing.assert_allclose(img.depth, z_expected, atol=0.002)


def test_mask_and_back_projection_of_a_box(client):
    half = 0.05
    box = pb.createMultiBody(0, pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[half] * 3, physicsClientId=client),
                             pb.createVisualShape(pb.GEOM_BOX, halfExtents=[half] * 3, physicsClientId=client),
                             basePosition=[1.0, 0.0, 0.3], physicsClientId=client)
    mount = CameraMount(name="test", link="", xyz=(0, 0, 0), rpy=(0, 0, 0))
    T = look_at([0.0, 0.0, 0.3], [1.0, 0.0, 0.3])
    img = render(client, mount, T, box)
    assert img.mask.any()
    v, u = np.nonzero(img.mask)
    z = img.depth[v, u]
    pts_cam = np.linalg.inv(img.K) @ np.stack([u, v, np.ones(u.size)]) * z
    pts_world = T[:3, :3] @ pts_cam + T[:3, 3:4]
    # straight ahead only the near face shows: back-projected mask pixels lie on it, centred
    on_face = np.abs(pts_world[0] - (1.0 - half)) < 0.003
    assert on_face.mean() > 0.9, "mask pixels (but a few antialiased edge pixels) lie on the near face"
    assert abs(np.median(pts_world[1])) < 0.01 and abs(np.median(pts_world[2]) - 0.3) < 0.01
