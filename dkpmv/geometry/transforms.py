"""Rigid transforms in SE(3) and rotations in SO(3).

All transforms are 4x4 homogeneous matrices acting on column vectors, named by frames:
``T_cam_obj = T_cam_world @ T_world_obj``. Functions accept stacked inputs (*, 4, 4).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "check_transforms",
    "check_rigid_transforms",
    "make_transform",
    "invert_transform",
    "transform_points",
    "rotation_from_axis_angle",
    "rotation_angle_deg",
    "random_rotation",
    "canonical_symmetry_index",
    "cross_rows",
]


def check_transforms(T: np.ndarray, name: str = "T") -> np.ndarray:
    """Return ``T`` as float64, raising ``ValueError`` unless its shape is (*, 4, 4)."""
    T = np.asarray(T, dtype=np.float64)
    if T.ndim < 2 or T.shape[-2:] != (4, 4):
        raise ValueError(f"{name}: expected shape (*, 4, 4), got {T.shape}")
    return T


def check_rigid_transforms(
    T: np.ndarray, name: str = "T", atol: float = 1e-6, index_name: str = "index"
) -> np.ndarray:
    """Return ``T`` (*, 4, 4) as float64, raising ``ValueError`` unless every transform is
    rigid: finite, rotation block orthonormal with det +1 (no scale or shear, within
    ``atol``) and last row exactly ``0 0 0 1`` (within ``atol``).

    The message names the first offending transform by its (flat) index as
    ``{name}[{index_name}=i]`` and what is wrong with it, e.g.
    ``T_cam_world[view=2]: rotation block is not orthonormal (scaled or sheared) ...``.
    """
    T = check_transforms(T, name)
    flat = T.reshape(-1, 4, 4)
    if not np.all(np.isfinite(flat)):
        i = int(np.flatnonzero(~np.all(np.isfinite(flat), axis=(1, 2)))[0])
        raise ValueError(f"{name}[{index_name}={i}]: expected finite values")
    R = flat[:, :3, :3]
    ortho = np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    last = np.abs(flat[:, 3] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
    bad = (ortho > atol) | (det < 0) | (last > atol)
    if not np.any(bad):
        return T
    i = int(np.flatnonzero(bad)[0])
    if ortho[i] > atol:
        raise ValueError(
            f"{name}[{index_name}={i}]: rotation block is not orthonormal (scaled or "
            f"sheared; max |R R^T - I| = {ortho[i]:.3g} > {atol:g}); expected a rigid "
            "transform"
        )
    if det[i] < 0:
        raise ValueError(
            f"{name}[{index_name}={i}]: rotation block has det {det[i]:.3g} (a "
            "reflection); expected a rigid transform with det +1"
        )
    raise ValueError(
        f"{name}[{index_name}={i}]: last row is {flat[i, 3].tolist()}, expected [0, 0, 0, 1]"
    )


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Build (*, 4, 4) transforms from rotations (*, 3, 3) and translations (*, 3)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"R: expected shape (*, 3, 3), got {R.shape}")
    if t.shape[-1:] != (3,) or t.shape[:-1] != R.shape[:-2]:
        raise ValueError(f"t: expected shape {R.shape[:-2] + (3,)}, got {t.shape}")
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Invert rigid transforms (*, 4, 4) in closed form: T_b_a from T_a_b."""
    T = check_transforms(T)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return make_transform(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products (L, 3) of (L, 3) arrays: ``np.cross`` without its axis
    handling, which costs more than the product itself on the pose solver's small
    batches."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def transform_points(T_a_b: np.ndarray, x_b: np.ndarray) -> np.ndarray:
    """Map points (..., N, 3) in frame b into frame a with T_a_b (..., 4, 4)."""
    T_a_b = check_transforms(T_a_b, "T_a_b")
    x_b = np.asarray(x_b, dtype=np.float64)
    if x_b.shape[-1] != 3:
        raise ValueError(f"x_b: expected shape (..., N, 3), got {x_b.shape}")
    R = T_a_b[..., :3, :3]
    t = T_a_b[..., None, :3, 3]
    return np.einsum("...ij,...nj->...ni", R, x_b) + t


def rotation_from_axis_angle(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrices (*, 3, 3) from axis-angle vectors (*, 3) in radians."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    flat = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix()
    return flat.reshape(rotvec.shape[:-1] + (3, 3))


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Geodesic angle (degrees) between rotations (*, 3, 3), numerically safe."""
    R_a = np.asarray(R_a, dtype=np.float64)
    R_b = np.asarray(R_b, dtype=np.float64)
    trace = np.einsum("...ij,...ij->...", R_a, R_b)  # trace(R_a^T R_b)
    cos = np.clip((trace - 1.0) / 2.0, -1.0, 1.0)
    return np.degrees(np.arccos(cos))


def random_rotation(rng: np.random.Generator, size: int | None = None) -> np.ndarray:
    """Uniformly random rotations, (3, 3) or (size, 3, 3), from an explicit RNG."""
    n = 1 if size is None else size
    q = rng.normal(size=(n, 4))
    R = Rotation.from_quat(q / np.linalg.norm(q, axis=1, keepdims=True)).as_matrix()
    return R[0] if size is None else R


def canonical_symmetry_index(R_cam_obj: np.ndarray, symmetries: np.ndarray) -> np.ndarray:
    """SAT element per pose (DESIGN.md §1 step 5): argmax_S trace(R_cam_obj · R_S), i.e.
    argmin_S ||R·R_S − I||_F, the one discrete choice behind every SAT label.

    Args:
        R_cam_obj: (..., 3, 3) rotations; symmetries: (M, 4, 4) object-frame symmetries
            (only their rotation blocks count).

    Returns:
        (...) int index into ``symmetries`` (the first on ties).
    """
    R = np.asarray(R_cam_obj, dtype=np.float64)
    G = np.asarray(symmetries, dtype=np.float64)
    tr = np.einsum("...ij,mji->...m", R, G[:, :3, :3])
    return np.argmax(tr, axis=-1)
