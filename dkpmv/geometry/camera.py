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


def camera_centers(T_cam_world: np.ndarray) -> np.ndarray:
    """Camera centres in the world frame (*, 3), mm: c = -R^T t."""
    T_cam_world = check_transforms(T_cam_world, "T_cam_world")
    R = T_cam_world[..., :3, :3]
    t = T_cam_world[..., :3, 3]
    return -np.einsum("...ji,...j->...i", R, t)


def _dehomogenise(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (..., 2) and depth (...) of homogeneous image points h (..., 3) = K x_cam.

    The pixel is NaN unless the depth is > 0 (behind the camera, or a NaN point)."""
    z = h[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = h[..., :2] / z[..., None]
    uv[~(z > 0)] = np.nan
    return uv, z


def project_points(K: np.ndarray, x_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project camera-frame points (..., N, 3) through K (..., 3, 3) (leading dims broadcast).

    Returns ``(uv, depth)``: pixels (..., N, 2) and z (..., N) in mm. Points with
    z <= 0 get NaN pixels (they are behind the camera).
    """
    K = check_intrinsics(K)
    x_cam = np.asarray(x_cam, dtype=np.float64)
    if x_cam.ndim < 1 or x_cam.shape[-1] != 3:
        raise ValueError(f"x_cam: expected shape (..., N, 3), got {x_cam.shape}")
    return _dehomogenise(np.einsum("...ij,...nj->...ni", K, x_cam))


def project_world_points(
    x_world: np.ndarray, K: np.ndarray, T_cam_world: np.ndarray, per_view: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Project world points into V views: the one world -> pixel routine of the project.

    Args:
        x_world: world points, mm: (..., N, 3) shared by all views (any leading batch,
            e.g. P hypotheses), or with ``per_view`` (..., V, N, 3), view v's own points.
        K: (V, 3, 3) intrinsics.
        T_cam_world: (V, 4, 4) world -> camera.
        per_view: whether axis -3 of ``x_world`` is the view axis.

    Returns:
        ``(uv, depth)`` of shapes (..., V, N, 2) px and (..., V, N) mm; NaN pixels where
        the depth is not > 0. Shared points go through one GEMM against the stacked camera
        matrices P_v = K_v [R_v | t_v] (the hot path of the pose solver's stages 1 and 3).
    """
    K = check_intrinsics(K)
    T_cam_world = check_transforms(T_cam_world, "T_cam_world")
    if K.ndim != 3 or T_cam_world.ndim != 3 or K.shape[0] != T_cam_world.shape[0]:
        raise ValueError(
            f"K and T_cam_world: expected (V, 3, 3) and (V, 4, 4) with equal V, "
            f"got {K.shape} and {T_cam_world.shape}"
        )
    V = K.shape[0]
    x_world = np.asarray(x_world, dtype=np.float64)
    P = K @ T_cam_world[:, :3, :]  # (V, 3, 4)
    if per_view:
        if x_world.ndim < 3 or x_world.shape[-3] != V or x_world.shape[-1] != 3:
            raise ValueError(f"x_world: expected shape (..., {V}, N, 3) with per_view, "
                             f"got {x_world.shape}")
        h = np.einsum("vij,...vnj->...vni", P[:, :, :3], x_world) + P[:, None, :, 3]
        return _dehomogenise(h)
    if x_world.ndim < 2 or x_world.shape[-1] != 3:
        raise ValueError(f"x_world: expected shape (..., N, 3), got {x_world.shape}")
    A = P[:, :, :3].reshape(3 * V, 3).T  # (3, 3V)
    with np.errstate(invalid="ignore"):  # NaN points (unknown) stay NaN
        h = (x_world.reshape(-1, 3) @ A + P[:, :, 3].reshape(3 * V)).reshape(
            x_world.shape[:-1] + (V, 3))
    return _dehomogenise(np.swapaxes(h, -2, -3))
