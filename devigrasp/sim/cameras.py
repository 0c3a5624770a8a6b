"""Forward, wrist and overview cameras rendered with PyBullet's TinyRenderer.

Each robot camera yields, per frame, the target's boolean mask, linear depth in metres
(float32, the z of the OpenCV camera frame: x right, y down, z forward), optional RGB, the
3×3 intrinsics ``K`` and the 4×4 ``T_world_camera`` mapping camera-frame points to the world.
Linear depth from PyBullet's z-buffer ``d``: ``z = f·n / (f − (f − n)·d)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from .robot import CameraMount


@dataclass
class CameraImage:
    """One rendered view (the simulator-side twin of ``perception.CameraFrame``)."""

    view: str
    mask: np.ndarray
    """(H, W) bool: pixels of the target object."""
    depth: np.ndarray
    """(H, W) float32 [m]: camera-frame z of every pixel (the far plane where nothing is hit)."""
    K: np.ndarray
    T_world_camera: np.ndarray
    time: float
    rgb: np.ndarray | None = None
    """(H, W, 3) uint8, only when asked for."""
    segmentation: np.ndarray | None = None
    """(H, W) int32 raw PyBullet body ids (-1 for background)."""

    def to_frame(self):
        """This view as a ``perception.CameraFrame`` (mask, depth, K, pose, view, time)."""
        from perception import CameraFrame

        return CameraFrame(
            mask=self.mask, depth=self.depth, K=self.K, T_world_camera=self.T_world_camera,
            view=self.view, time=self.time,
        )


def view_and_projection(T_world_camera: np.ndarray, mount: CameraMount) -> tuple[list, list]:
    """PyBullet view and projection matrices for an OpenCV-convention camera pose."""
    eye = T_world_camera[:3, 3]
    forward = T_world_camera[:3, 2]
    up = -T_world_camera[:3, 1]
    view = pb.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), up.tolist())
    proj = pb.computeProjectionMatrixFOV(mount.vfov_deg, mount.width / mount.height, mount.near, mount.far)
    return view, proj


def linear_depth(zbuffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """Camera-frame z [m] from PyBullet's non-linear z-buffer values in [0, 1]."""
    return (far * near / (far - (far - near) * zbuffer)).astype(np.float32)


def render(
    client: int,
    mount: CameraMount,
    T_world_camera: np.ndarray,
    target_body: int | None,
    time: float = 0.0,
    rgb: bool = False,
) -> CameraImage:
    """Render one view; ``mask`` marks the pixels of ``target_body``."""
    view, proj = view_and_projection(T_world_camera, mount)
    w, h, color, zbuf, seg = pb.getCameraImage(
        mount.width, mount.height, view, proj, renderer=pb.ER_TINY_RENDERER, physicsClientId=client
    )
    zbuf = np.asarray(zbuf, dtype=np.float32).reshape(h, w)
    seg = np.asarray(seg, dtype=np.int32).reshape(h, w)
    depth = linear_depth(zbuf, mount.near, mount.far)
    body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
    mask = body == target_body if target_body is not None else np.zeros((h, w), bool)
    image = None
    if rgb:
        image = np.asarray(color, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()
    return CameraImage(
        view=mount.name, mask=mask, depth=depth, K=mount.intrinsics(), T_world_camera=T_world_camera,
        time=time, rgb=image, segmentation=body.astype(np.int32),
    )


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV-convention ``T_world_camera`` for a camera at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def overview_mount(width: int = 640, height: int = 360, hfov_deg: float = 60.0) -> CameraMount:
    """A third-person camera (not on the robot) for pictures and videos."""
    return CameraMount(name="overview", link="", xyz=(0, 0, 0), rpy=(0, 0, 0), width=width, height=height,
                       hfov_deg=hfov_deg, near=0.05, far=12.0)


def render_overview(client: int, eye, target, width: int = 640, height: int = 360) -> np.ndarray:
    """An RGB picture (H, W, 3) uint8 from ``eye`` looking at ``target``."""
    mount = overview_mount(width, height)
    image = render(client, mount, look_at(eye, target), None, rgb=True)
    return image.rgb


def matrix_from_quaternion(q) -> np.ndarray:
    """3×3 rotation from a PyBullet (x, y, z, w) quaternion."""
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def fov_contains(image: CameraImage, point_world) -> bool:
    """Whether a world point projects inside the image and in front of the camera."""
    T = image.T_world_camera
    p = np.linalg.inv(T) @ np.append(np.asarray(point_world, float), 1.0)
    if p[2] <= 0:
        return False
    uv = image.K @ (p[:3] / p[2])
    h, w = image.mask.shape
    return 0 <= uv[0] < w and 0 <= uv[1] < h and math.isfinite(uv[0])
