"""Triangulation of keypoints seen in calibrated views, batched over points.

* :func:`triangulate_two_view` — closed-form midpoint of the two viewing rays, for all N
  points (and any leading batch of view pairs) at once; exact without noise.
* :func:`triangulate_multiview` — linear multi-view DLT per point from a (V, N) mask of
  usable views and optional weights, batched over points and views: the weighted normal
  matrices of every point's rows (in normalised camera coordinates, pixels mapped by
  K^-1) are summed over its views and the finite point X_h = [X, 1] is solved for in
  closed form.
* :func:`dlt_normal_matrices` and :func:`solve_normal_equations` — the same DLT's building
  blocks: one view's normal matrices A^T A (..., N, 4, 4), which add up over views, so a
  caller can triangulate incrementally (the multi-view matcher adds one candidate view to
  a track's summed matrices), and the closed-form solve of a sum.

Why the inhomogeneous solve (X_h[3] = 1) and not the homogeneous least eigenvector: the
keypoints are finite points in front of calibrated cameras, so nothing needs the point at
infinity that the homogeneous form allows; the inhomogeneous solution is invariant to an
affine change of world frame, so it needs no preconditioning; and a batched adjugate solve
of N 3x3 systems is an order of magnitude faster than LAPACK's eigh of N 4x4 matrices,
which dominated stage 1 of the pose solver. On simulated ROBI-like keypoints the two are
equally accurate (docs/benchmarks.md, session 15).

Views are ``K`` (V, 3, 3) and ``T_cam_world`` (V, 4, 4); points are world mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dkpmv.geometry.camera import check_intrinsics
from dkpmv.geometry.transforms import check_transforms

__all__ = [
    "TriangulationResult",
    "normalized_coordinates",
    "viewing_rays",
    "triangulate_two_view",
    "triangulate_multiview",
    "dlt_normal_matrices",
    "solve_normal_equations",
    "solve3x3",
]


@dataclass(frozen=True)
class TriangulationResult:
    """Triangulated points.

    Attributes:
        points: (..., N, 3) world points, mm; NaN where not reconstructed.
        valid: (..., N) bool, True where the point was reconstructed with positive depth
            in every view that was used.
    """

    points: np.ndarray
    valid: np.ndarray


def normalized_coordinates(K: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Map pixels (..., N, 2) through K^-1 (..., 3, 3) to normalised coordinates (..., N, 2)."""
    K = check_intrinsics(K)
    x = np.asarray(x, dtype=np.float64)
    fx, fy = K[..., None, 0, 0], K[..., None, 1, 1]
    s, cx, cy = K[..., None, 0, 1], K[..., None, 0, 2], K[..., None, 1, 2]
    y = (x[..., 1] - cy) / fy
    return np.stack([(x[..., 0] - cx - s * y) / fx, y], axis=-1)


def viewing_rays(
    K: np.ndarray, T_cam_world: np.ndarray, x: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Camera centres (..., 3) and world ray directions (..., N, 3) through pixels (..., N, 2).

    Directions have unit camera-z component, so the ray parameter is the depth in mm.
    """
    T_cam_world = check_transforms(T_cam_world, "T_cam_world")
    xn = normalized_coordinates(K, x)
    R = T_cam_world[..., :3, :3]
    t = T_cam_world[..., :3, 3]
    centers = -np.einsum("...ji,...j->...i", R, t)
    d_cam = np.concatenate([xn, np.ones(xn.shape[:-1] + (1,))], axis=-1)
    dirs = d_cam @ R  # rows (R^T d)^T
    return centers, dirs


def triangulate_two_view(
    K_a: np.ndarray,
    T_a_world: np.ndarray,
    x_a: np.ndarray,
    K_b: np.ndarray,
    T_b_world: np.ndarray,
    x_b: np.ndarray,
) -> TriangulationResult:
    """Midpoint triangulation of N correspondences between two views, all at once.

    Args:
        K_a, K_b: (..., 3, 3) intrinsics; a leading batch (e.g. view pairs) is allowed.
        T_a_world, T_b_world: (..., 4, 4) world -> camera.
        x_a, x_b: (..., N, 2) pixels.

    Returns:
        :class:`TriangulationResult` with points (..., N, 3); invalid (NaN) where the rays
        are (near) parallel, a pixel is not finite, or the point lies behind a camera.
    """
    x_a = np.asarray(x_a, dtype=np.float64)
    x_b = np.asarray(x_b, dtype=np.float64)
    if x_a.shape[-1:] != (2,) or x_a.shape != x_b.shape:
        raise ValueError(
            f"x_a, x_b: expected equal shapes (..., N, 2), got {x_a.shape} and {x_b.shape}"
        )
    c_a, d_a = viewing_rays(K_a, T_a_world, x_a)
    c_b, d_b = viewing_rays(K_b, T_b_world, x_b)
    w = (c_a - c_b)[..., None, :]
    a = np.sum(d_a * d_a, axis=-1)
    b = np.sum(d_a * d_b, axis=-1)
    c = np.sum(d_b * d_b, axis=-1)
    d = np.sum(d_a * w, axis=-1)
    e = np.sum(d_b * w, axis=-1)
    den = a * c - b * b
    ok = den > 1e-12 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(ok, (b * e - c * d) / den, np.nan)  # depth in view a
        u = np.where(ok, (a * e - b * d) / den, np.nan)  # depth in view b
    points = 0.5 * (c_a[..., None, :] + s[..., None] * d_a + c_b[..., None, :] + u[..., None] * d_b)
    valid = ok & (s > 0) & (u > 0) & np.all(np.isfinite(points), axis=-1)
    points = np.where(valid[..., None], points, np.nan)
    return TriangulationResult(points=points, valid=valid)


def triangulate_multiview(
    K: np.ndarray,
    T_cam_world: np.ndarray,
    x: np.ndarray,
    mask: np.ndarray | None = None,
    weights: np.ndarray | None = None,
) -> TriangulationResult:
    """Weighted linear (DLT) triangulation of N points, each from its own subset of views.

    Args:
        K: (V, 3, 3) intrinsics.
        T_cam_world: (V, 4, 4) world -> camera.
        x: (V, N, 2) pixels; non-finite entries are ignored.
        mask: (V, N) bool, which (view, point) observations to use (default: all finite).
        weights: (V, N) non-negative weights; each observation's two DLT rows are scaled
            by sqrt(weight), i.e. weighted least squares on the algebraic error.

    Returns:
        :class:`TriangulationResult` with points (N, 3); a point is valid when it has at
        least two used views with positive weight, a non-singular system (not all rays
        parallel) and lies in front of all of them.
    """
    K = check_intrinsics(K)
    T_cam_world = check_transforms(T_cam_world, "T_cam_world")
    x = np.asarray(x, dtype=np.float64)
    if K.ndim != 3 or T_cam_world.shape != (K.shape[0], 4, 4):
        raise ValueError(
            f"K, T_cam_world: expected (V, 3, 3) and (V, 4, 4), got {K.shape} and "
            f"{T_cam_world.shape}"
        )
    V = K.shape[0]
    if x.ndim != 3 or x.shape[0] != V or x.shape[2] != 2:
        raise ValueError(f"x: expected shape ({V}, N, 2), got {x.shape}")
    N = x.shape[1]
    use = np.all(np.isfinite(x), axis=-1)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (V, N):
            raise ValueError(f"mask: expected shape ({V}, {N}), got {mask.shape}")
        use &= mask
    w = np.ones((V, N))
    if weights is not None:
        weights = np.asarray(weights, dtype=np.float64)
        if weights.shape != (V, N):
            raise ValueError(f"weights: expected shape ({V}, {N}), got {weights.shape}")
        w = np.where(np.isfinite(weights) & (weights > 0), weights, 0.0)
    w = np.where(use, w, 0.0)

    # One (N, 4, 4) normal matrix per point over all its views (rows in normalised
    # camera coordinates, so every view's rows have the same scale), solved for the
    # finite point X_h = [X, 1] in closed form.
    R = T_cam_world[:, :3, :3]
    t = T_cam_world[:, :3, 3]
    M = _summed_normal_matrices(x, w, K, T_cam_world[:, :3, :])  # (N, 4, 4)
    points = solve_normal_equations(M)
    count = np.sum(w > 0, axis=0)
    with np.errstate(invalid="ignore"):
        depth = R[:, 2] @ points.T + t[:, 2:3]  # (V, N) camera z
    front = np.all((depth > 0) | (w <= 0), axis=0)
    valid = (count >= 2) & front & np.all(np.isfinite(points), axis=1)
    points = np.where(valid[:, None], points, np.nan)
    return TriangulationResult(points=points, valid=valid)


def _dlt_rows(x: np.ndarray, w: np.ndarray, K: np.ndarray, P: np.ndarray) -> np.ndarray:
    """The two DLT rows (..., N, 2, 4) of pixels x (..., N, 2) in a view with K (..., 3, 3)
    and camera matrix P = [R | t] (..., 3, 4), scaled by sqrt(w) (w (..., N), zero =
    unused, its pixel ignored): x_n P_2 - P_0 and y_n P_2 - P_1 (normalised coordinates
    x_n = K^-1 [u, v, 1])."""
    x = np.where((w > 0)[..., None], x, 0.0)
    xn = normalized_coordinates(K, x)
    rows = xn[..., :, None] * P[..., None, 2, :] - P[..., :2, :]  # (..., N, 2, 4)
    return rows * np.sqrt(w)[..., None, None]


def _normal_matrices(x: np.ndarray, w: np.ndarray, K: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Weighted normal matrices (..., N, 4, 4) of pixels x (..., N, 2) in one view: the sum
    of w a a^T over the view's two :func:`_dlt_rows` a."""
    A = _dlt_rows(x, w, K, P)
    return np.swapaxes(A, -1, -2) @ A


def _summed_normal_matrices(x: np.ndarray, w: np.ndarray, K: np.ndarray,
                            P: np.ndarray) -> np.ndarray:
    """Normal matrices (N, 4, 4) of N points summed over V views: x (V, N, 2), w (V, N),
    K (V, 3, 3), P (V, 3, 4); one (N, 4, 2V) @ (N, 2V, 4) product over every view's rows."""
    A = _dlt_rows(x, w, K, P[:, None])  # (V, N, 2, 4)
    A = A.transpose(1, 0, 2, 3).reshape(A.shape[1], -1, 4)  # (N, 2V, 4)
    return np.swapaxes(A, 1, 2) @ A


def dlt_normal_matrices(
    K: np.ndarray, T_cam_world: np.ndarray, x: np.ndarray, visible: np.ndarray
) -> np.ndarray:
    """DLT normal matrices A^T A (..., N, 4, 4) of keypoints seen in one view.

    Args:
        K: (3, 3) intrinsics; T_cam_world: (4, 4) world -> camera of the view.
        x: (..., N, 2) pixels.
        visible: (..., N) bool; unseen (False or non-finite pixel) keypoints give zero.

    The rows use normalised camera coordinates (K^-1 [u, v, 1]) and the world frame, so
    matrices of different views add up: :func:`solve_normal_equations` of the sum over a
    point's views is its multi-view DLT point.
    """
    K = check_intrinsics(K)
    T_cam_world = check_transforms(T_cam_world, "T_cam_world")
    if K.shape != (3, 3) or T_cam_world.shape != (4, 4):
        raise ValueError(f"K, T_cam_world: expected (3, 3) and (4, 4), got {K.shape} and "
                         f"{T_cam_world.shape}")
    x = np.asarray(x, dtype=np.float64)
    vis = np.asarray(visible, dtype=bool) & np.all(np.isfinite(x), axis=-1)
    return _normal_matrices(x, vis.astype(np.float64), K, T_cam_world[:3, :])


def solve_normal_equations(Q: np.ndarray) -> np.ndarray:
    """World points (..., 3), mm, of summed DLT normal matrices Q (..., 4, 4), solving the
    inhomogeneous system (X_h = [X, 1]) in closed form; non-finite where Q is singular
    (fewer than two views, or parallel rays)."""
    Q = np.asarray(Q, dtype=np.float64)
    return solve3x3(Q[..., :3, :3], -Q[..., :3, 3])


def solve3x3(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve batched 3x3 systems M x = b, (..., 3, 3) and (..., 3), by the adjugate.

    Much faster than LAPACK for many tiny systems; singular systems give non-finite x.
    """
    m = [[M[..., i, j] for j in range(3)] for i in range(3)]
    # Columns of adj(M): r1 x r2, r2 x r0, r0 x r1 (r_i the rows of M).
    c0 = (
        m[1][1] * m[2][2] - m[1][2] * m[2][1],
        m[1][2] * m[2][0] - m[1][0] * m[2][2],
        m[1][0] * m[2][1] - m[1][1] * m[2][0],
    )
    c1 = (
        m[2][1] * m[0][2] - m[2][2] * m[0][1],
        m[2][2] * m[0][0] - m[2][0] * m[0][2],
        m[2][0] * m[0][1] - m[2][1] * m[0][0],
    )
    c2 = (
        m[0][1] * m[1][2] - m[0][2] * m[1][1],
        m[0][2] * m[1][0] - m[0][0] * m[1][2],
        m[0][0] * m[1][1] - m[0][1] * m[1][0],
    )
    det = m[0][0] * c0[0] + m[0][1] * c0[1] + m[0][2] * c0[2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    adj_b = np.stack([c0[k] * b0 + c1[k] * b1 + c2[k] * b2 for k in range(3)], axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return adj_b / det[..., None]
