"""Pinhole camera shared by the synthetic dataset and the simulator (MuJoCo conventions).

Conventions (used everywhere in hrg-jax):
- Camera frame as in MuJoCo: the camera looks along its -z axis, image up is +y, x is right.
- ``fovy`` is the vertical field of view (MuJoCo's ``<camera fovy>``); pixels are square,
  so fx == fy = (height / 2) / tan(fovy / 2).
- Pixel (row, col) has its centre at continuous image coordinates (col + 0.5, row + 0.5);
  rows grow downward. ``project_points`` returns row/col in *pixel-index* units, so an
  integer value is a pixel centre (the convention of grasp rectangles, docs/CONTRACTS.md).
- Depth images are z-depth in metres: distance along the optical axis, not along the ray.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

# Intel RealSense D435 depth stream: about 87 deg x 58 deg (H x V). A square image uses the
# vertical 58 deg, the narrower axis, as a typical wrist-mounted depth camera would.
DEFAULT_FOVY_DEG: float = 58.0


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of a MuJoCo-style camera (square pixels, vertical fov)."""

    width: int
    height: int
    fovy_deg: float = DEFAULT_FOVY_DEG

    @property
    def fy(self) -> float:
        """Focal length in pixels along rows."""
        return 0.5 * self.height / float(np.tan(np.deg2rad(self.fovy_deg) / 2.0))

    @property
    def fx(self) -> float:
        """Focal length in pixels along columns (square pixels, so equal to fy)."""
        return self.fy

    @property
    def cx(self) -> float:
        """Principal point column in continuous coordinates (pixel centres at +0.5)."""
        return 0.5 * self.width

    @property
    def cy(self) -> float:
        """Principal point row in continuous coordinates (pixel centres at +0.5)."""
        return 0.5 * self.height


def ray_directions_camera(intr: CameraIntrinsics, xp: Any = np) -> Any:
    """Unit ray directions [H, W, 3] in the camera frame, one per pixel centre."""
    cols = (xp.arange(intr.width, dtype=xp.float32) + 0.5 - intr.cx) / intr.fx
    rows = (xp.arange(intr.height, dtype=xp.float32) + 0.5 - intr.cy) / intr.fy
    x = xp.broadcast_to(cols[None, :], (intr.height, intr.width))
    y = xp.broadcast_to(-rows[:, None], (intr.height, intr.width))  # image up is +y
    z = -xp.ones((intr.height, intr.width), dtype=xp.float32)  # looks along -z
    d = xp.stack([x, y, z], axis=-1)
    return d / xp.linalg.norm(d, axis=-1, keepdims=True)


def depth_from_ranges(ranges: Any, dirs_camera: Any, miss_value: float = 0.0, xp: Any = np) -> Any:
    """z-depth from ray lengths along unit camera-frame directions; misses (< 0) -> miss_value."""
    depth = ranges * (-dirs_camera[..., 2])
    return xp.where(ranges < 0, xp.asarray(miss_value, dtype=depth.dtype), depth)


def yaw_rotation(yaw: float) -> np.ndarray:
    """3x3 rotation about world z by ``yaw`` radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def topdown_camera(pos_xyz: Any, yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Pose of a camera looking straight down: (position [3], rotation [3,3] camera->world).

    With yaw = 0 the image's columns grow with world +x and its rows with world -y.
    The rotation's columns are the camera x, y, z axes in world coordinates (MuJoCo xmat).
    """
    return np.asarray(pos_xyz, dtype=np.float64).reshape(3), yaw_rotation(yaw)


def look_at_camera(target: Any, distance: float, tilt: float = 0.0, azimuth: float = 0.0,
                   roll: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Pose of a camera aimed at ``target`` from ``distance`` m, ``tilt`` rad off the vertical.

    The camera sits above the target, leaning towards ``azimuth`` (world angle about z of the
    horizontal direction from the target to the camera), and is turned by ``roll`` about its
    optical axis. With tilt 0 it is ``topdown_camera(target + distance * z, roll + azimuth + pi/2)``;
    with tilt > 0 the image rows grow towards the camera (the table recedes towards the top).
    Returns (position [3], rotation [3,3] camera->world; columns are the camera axes).
    """
    target = np.asarray(target, dtype=np.float64).reshape(3)
    back = np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)])
    side = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])  # horizontal, perpendicular to x0
    x0 = np.cross(back, side)
    x0 = x0 / np.linalg.norm(x0)
    y0 = np.cross(back, x0)
    x = np.cos(roll) * x0 + np.sin(roll) * y0
    y = -np.sin(roll) * x0 + np.cos(roll) * y0
    return target + distance * back, np.stack([x, y, back], axis=1)


def mujoco_xyaxes(cam_rot: np.ndarray) -> str:
    """The ``xyaxes`` attribute string of a MuJoCo <camera> with this orientation."""
    r = np.asarray(cam_rot)
    return " ".join(f"{v:.9g}" for v in np.concatenate([r[:, 0], r[:, 1]]))


def project_points(points_world: Any, cam_pos: Any, cam_rot: Any, intr: CameraIntrinsics,
                   xp: Any = np) -> tuple[Any, Any, Any]:
    """Project world points [..., 3] to (row, col, z-depth); row/col in pixel-index units."""
    p = (points_world - cam_pos) @ cam_rot  # world -> camera frame: R^T (p - t)
    depth = -p[..., 2]
    col = intr.fx * p[..., 0] / depth + intr.cx - 0.5
    row = -intr.fy * p[..., 1] / depth + intr.cy - 0.5
    return row, col, depth
