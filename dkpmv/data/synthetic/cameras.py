"""Camera poses on a spherical cap above the bin (OpenCV axes: x right, y down, z forward)."""

from __future__ import annotations

import numpy as np

from dkpmv.data.synthetic.config import CameraConfig
from dkpmv.geometry.transforms import make_transform

__all__ = ["look_at", "sample_camera_poses"]


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Camera -> world pose T_world_cam (4, 4) at ``eye`` looking at ``target`` (mm).

    The image y axis (down) is aligned with ``-up`` as far as possible. ``up`` must not be
    parallel to the viewing direction.
    """
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    for name, a in (("eye", eye), ("target", target), ("up", up)):
        if a.shape != (3,):
            raise ValueError(f"{name}: expected shape (3,), got {a.shape}")
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    nx = np.linalg.norm(x)
    if nx < 1e-9:
        raise ValueError("up: parallel to the viewing direction")
    x /= nx
    y = np.cross(z, x)
    return make_transform(np.stack([x, y, z], axis=1), eye)


def sample_camera_poses(n: int, config: CameraConfig, rng: np.random.Generator,
                        target: np.ndarray | None = None, stratify: bool = True,
                        K: np.ndarray | None = None,
                        aim_pixel: tuple[float, float] | None = None) -> np.ndarray:
    """``n`` camera poses T_world_cam (n, 4, 4) on a cap above ``target`` (default origin).

    Viewing directions are uniform in solid angle within ``max_tilt`` of the vertical;
    with ``stratify`` the azimuths are spread over n equal sectors (a multi-view scene
    then surrounds the bin, like ROBI's robot-mounted sequences). Distances are uniform
    in [min_distance, max_distance]; the look-at point is jittered in x/y; roll is uniform.
    With ``K`` (3, 3) and ``aim_pixel`` (u, v), each camera is turned about its centre so
    the look-at point projects to that pixel (e.g. the image centre: sensors such as the
    Ensenso have their principal point far from it).
    """
    if n < 1:
        raise ValueError(f"n: expected >= 1, got {n}")
    target = np.zeros(3) if target is None else np.asarray(target, dtype=np.float64)
    if target.shape != (3,):
        raise ValueError(f"target: expected shape (3,), got {target.shape}")
    cos_max = np.cos(np.deg2rad(config.max_tilt))
    cos_t = rng.uniform(cos_max, 1.0, size=n)
    sin_t = np.sqrt(1.0 - cos_t**2)
    if stratify:
        phi = (rng.uniform(0, 1, size=n) + rng.permutation(n)) * (2 * np.pi / n)
    else:
        phi = rng.uniform(0, 2 * np.pi, size=n)
    dist = rng.uniform(config.min_distance, config.max_distance, size=n)
    jitter = rng.uniform(-config.target_jitter, config.target_jitter, size=(n, 2))
    roll = np.deg2rad(rng.uniform(-config.max_roll, config.max_roll, size=n))
    R_align = np.eye(3)
    if aim_pixel is not None:
        if K is None:
            raise ValueError("K: required with aim_pixel")
        d = np.linalg.solve(np.asarray(K, dtype=np.float64), np.r_[aim_pixel, 1.0])
        R_align = _rotation_z_to(d / np.linalg.norm(d))
    out = np.empty((n, 4, 4))
    for i in range(n):
        d = np.array([sin_t[i] * np.cos(phi[i]), sin_t[i] * np.sin(phi[i]), cos_t[i]])
        tgt = target + np.r_[jitter[i], 0.0]
        eye = tgt + dist[i] * d
        # A reference 'up' perpendicular-ish to the view, then roll about the optical axis.
        ref = np.array([np.cos(phi[i]), np.sin(phi[i]), 0.0])
        up = ref if sin_t[i] < 0.5 else np.array([0.0, 0.0, 1.0])
        if abs(np.dot(up, d)) > 0.99:
            up = np.array([1.0, 0.0, 0.0])
        T = look_at(eye, tgt, up)
        c, s = np.cos(roll[i]), np.sin(roll[i])
        R_roll = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        T[:3, :3] = T[:3, :3] @ R_roll @ R_align.T
        out[i] = T
    return out


def _rotation_z_to(d: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking the z axis to the unit vector ``d``."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, d)
    s, c = np.linalg.norm(axis), float(np.dot(z, d))
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * Kx + (1 - c) * Kx @ Kx
