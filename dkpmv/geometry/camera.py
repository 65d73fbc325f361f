"""Pinhole cameras (OpenCV axes: x right, y down, z forward; pixel centres at integers).

A view is an intrinsic matrix ``K`` (3, 3) and an extrinsic ``T_cam_world`` (4, 4) mapping
world points (mm) into the camera frame. Stacks of V views are (V, 3, 3) and (V, 4, 4).
"""

from __future__ import annotations

import numpy as np

from dkpmv.geometry.transforms import check_transforms

__all__ = [
    "make_intrinsics",
    "check_intrinsics",
    "projection_matrices",
    "camera_centers",
    "project_points",
    "project_world_points",
]


def make_intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """The (3, 3) intrinsic matrix for focal lengths and principal point in pixels."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def check_intrinsics(K: np.ndarray, name: str = "K") -> np.ndarray:
    """Return ``K`` as float64, raising ``ValueError`` unless it is (*, 3, 3)."""
    K = np.asarray(K, dtype=np.float64)
    if K.ndim < 2 or K.shape[-2:] != (3, 3):
        raise ValueError(f"{name}: expected shape (*, 3, 3), got {K.shape}")
    return K


def projection_matrices(K: np.ndarray, T_cam_world: np.ndarray) -> np.ndarray:
    """Camera matrices P = K [R | t], (*, 3, 4), from K (*, 3, 3) and T_cam_world (*, 4, 4)."""
    K = check_intrinsics(K)
    T_cam_world = check_transforms(T_cam_world, "T_cam_world")
    return K @ T_cam_world[..., :3, :]


def camera_centers(T_cam_world: np.ndarray) -> np.ndarray:
    """Camera centres in the world frame (*, 3), mm: c = -R^T t."""
    T_cam_world = check_transforms(T_cam_world, "T_cam_world")
    R = T_cam_world[..., :3, :3]
    t = T_cam_world[..., :3, 3]
    return -np.einsum("...ji,...j->...i", R, t)


def project_points(K: np.ndarray, x_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project camera-frame points (..., N, 3) through K (..., 3, 3).

    Returns ``(uv, depth)``: pixels (..., N, 2) and z (..., N) in mm. Points with
    z <= 0 get NaN pixels (they are behind the camera).
    """
    K = check_intrinsics(K)
    x_cam = np.asarray(x_cam, dtype=np.float64)
    z = x_cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = x_cam[..., :2] / z[..., None]
    fx = K[..., None, 0, 0]
    fy = K[..., None, 1, 1]
    s = K[..., None, 0, 1]
    cx = K[..., None, 0, 2]
    cy = K[..., None, 1, 2]
    u = fx * xy[..., 0] + s * xy[..., 1] + cx
    v = fy * xy[..., 1] + cy
    uv = np.stack([u, v], axis=-1)
    uv[z <= 0] = np.nan
    return uv, z


def project_world_points(
    x_world: np.ndarray, K: np.ndarray, T_cam_world: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Project world points into V views.

    Args:
        x_world: (N, 3) points shared by all views, or (V, N, 3) per view, mm.
        K: (V, 3, 3) intrinsics.
        T_cam_world: (V, 4, 4) world -> camera.

    Returns:
        ``(uv, depth)`` of shapes (V, N, 2) px and (V, N) mm; NaN pixels behind a camera.
    """
    K = check_intrinsics(K)
    T_cam_world = check_transforms(T_cam_world, "T_cam_world")
    if K.ndim != 3 or T_cam_world.ndim != 3 or K.shape[0] != T_cam_world.shape[0]:
        raise ValueError(
            f"K and T_cam_world: expected (V, 3, 3) and (V, 4, 4) with equal V, "
            f"got {K.shape} and {T_cam_world.shape}"
        )
    x_world = np.asarray(x_world, dtype=np.float64)
    if x_world.ndim == 2:
        x_world = np.broadcast_to(x_world, (K.shape[0],) + x_world.shape)
    if x_world.ndim != 3 or x_world.shape[-1] != 3 or x_world.shape[0] != K.shape[0]:
        raise ValueError(f"x_world: expected shape (N, 3) or (V, N, 3), got {x_world.shape}")
    R = T_cam_world[:, :3, :3]
    t = T_cam_world[:, None, :3, 3]
    x_cam = np.einsum("vij,vnj->vni", R, x_world) + t
    return project_points(K, x_cam)
