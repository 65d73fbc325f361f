"""Simulated ROBI-like multi-view keypoint observations, for tests and the solver benchmark.

A small part (a flanged tube a few cm long) lies in a bin; V Ensenso-like cameras
(1280x1024, f = 1083 px) look at the bin from 350-600 mm above it. Each view's keypoints
are the projections of N model keypoints, corrupted by any mix of: Gaussian pixel noise,
per-view pose-structured errors (the view's keypoints agree with a slightly wrong pose,
mostly wrong in depth, as a single-view network's do), gross outliers (uniform in the
instance's crop), occluded regions (a spatially coherent group of keypoints displaced
by a large common offset yet flagged visible) and visibility dropouts. Self-occluded
keypoints (surface normal facing away) are flagged not visible.

With ``symmetry_order = k >= 2`` the flange has k lobes (the part's symmetry group is the
k rotations about its axis) and each view is labelled as a SAT-trained network would
label it: view v's keypoint n is the projection of ``T_world_obj · S_v · p_n``, with
S_v = argmax_S trace(R_cam_obj_v · R_S) chosen per view in the camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from dkpmv.geometry.camera import make_intrinsics, project_world_points
from dkpmv.geometry.transforms import (
    canonical_symmetry_index,
    invert_transform,
    make_transform,
    random_rotation,
    rotation_from_axis_angle,
)
from dkpmv.pose.types import MultiViewKeypoints

__all__ = [
    "SimulationConfig",
    "SimulatedCase",
    "part_keypoints",
    "part_symmetries",
    "simulate_case",
]


@dataclass
class SimulationConfig:
    """Corruptions and scene geometry of one simulated setting (px, mm, degrees).

    Attributes:
        num_views, num_points: V and N.
        part_size_mm: length of the part.
        noise_px: standard deviation of the Gaussian pixel noise.
        outlier_ratio: fraction of visible observations replaced by gross outliers.
        occlusion_prob: per-view probability of an occluded region.
        occlusion_fraction: fraction of the keypoints in an occluded region.
        occlusion_offset_px: (min, max) magnitude of a region's common offset.
        dropout: probability that a visible keypoint is flagged not visible.
        structured_rot_deg, structured_trans_mm: standard deviations of the per-view pose
            error (rotation about a random axis; translation in the camera frame, the
            depth component 3x the lateral ones).
        image_size: (width, height) px; f_px, principal point c_px.
        height_mm: (min, max) camera height above the bin floor.
        lateral_mm: maximum horizontal camera offset from the bin centre.
        symmetry_order: k >= 2: a k-lobed flange (k-fold symmetry about the part's z axis)
            and per-view SAT-canonical labels; 0 or 1: the plain (asymmetric labels) part.
    """

    num_views: int = 4
    num_points: int = 256
    part_size_mm: float = 40.0
    noise_px: float = 1.0
    outlier_ratio: float = 0.0
    occlusion_prob: float = 0.0
    occlusion_fraction: float = 0.2
    occlusion_offset_px: tuple[float, float] = (10.0, 40.0)
    dropout: float = 0.0
    structured_rot_deg: float = 0.0
    structured_trans_mm: float = 0.0
    image_size: tuple[int, int] = (1280, 1024)
    f_px: float = 1083.097046
    c_px: tuple[float, float] = (379.326874, 509.437195)
    height_mm: tuple[float, float] = (350.0, 600.0)
    lateral_mm: float = 250.0
    symmetry_order: int = 0


@dataclass
class SimulatedCase:
    """One simulated instance.

    Attributes:
        obs: the corrupted observations.
        model_points: (N, 3) model keypoints, object frame, mm.
        T_world_obj: (4, 4) ground-truth pose.
        true_inliers: (V, N) bool, visible observations carrying only noise and the
            structured error (not outliers, not occluded).
        diameter: model keypoints' diameter, mm.
        symmetries: (M, 4, 4) the part's symmetry group (identity first), None when the
            labels are not symmetric.
        view_symmetries: (V,) int, each view's SAT element (index into symmetries);
            None without symmetries.
    """

    obs: MultiViewKeypoints
    model_points: np.ndarray
    T_world_obj: np.ndarray
    true_inliers: np.ndarray
    diameter: float
    symmetries: np.ndarray | None = None
    view_symmetries: np.ndarray | None = None

    @property
    def view_model_points(self) -> np.ndarray:
        """(V, N, 3) the model points each view's keypoints are projections of."""
        V = self.obs.num_views
        if self.symmetries is None:
            return np.broadcast_to(self.model_points, (V,) + self.model_points.shape).copy()
        S = self.symmetries[self.view_symmetries]
        return self.model_points @ np.swapaxes(S[:, :3, :3], 1, 2) + S[:, None, :3, 3]


@lru_cache(maxsize=16)
def _part_surface(
    size: float, samples: int = 4096, lobes: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 3) and outward normals on a flanged tube along z, centred, mm.

    ``lobes`` k >= 2 modulates the flange radius by (1 + 0.2 cos(k phi)): k-fold symmetric
    about z (centred along z only, so the axis stays the z axis).
    """
    rng = np.random.default_rng(12345)
    r, L, rf, hf = 0.18 * size, size, 0.38 * size, 0.12 * size
    areas = np.array([2 * np.pi * r * L, 2 * np.pi * rf * hf, 2 * np.pi * (rf**2 - r**2),
                      np.pi * r**2])
    kind = rng.choice(4, size=samples, p=areas / areas.sum())
    phi = rng.uniform(0, 2 * np.pi, samples)
    cs, sn = np.cos(phi), np.sin(phi)
    pts = np.zeros((samples, 3))
    nrm = np.zeros((samples, 3))
    m = kind == 0  # tube wall
    pts[m] = np.stack([r * cs[m], r * sn[m], rng.uniform(0, L, m.sum())], 1)
    nrm[m] = np.stack([cs[m], sn[m], np.zeros(m.sum())], 1)
    k = lobes if lobes >= 2 else 0
    rfp = rf * (1 + 0.2 * np.cos(k * phi)) if k else np.full(samples, rf)  # flange radius
    drf = -rf * 0.2 * k * np.sin(k * phi) if k else np.zeros(samples)  # d rfp / d phi
    m = kind == 1  # flange rim
    pts[m] = np.stack([rfp[m] * cs[m], rfp[m] * sn[m], rng.uniform(-hf, 0, m.sum())], 1)
    rim_n = np.stack([drf * sn + rfp * cs, -drf * cs + rfp * sn, np.zeros(samples)], 1)
    nrm[m] = (rim_n / np.linalg.norm(rim_n, axis=1, keepdims=True))[m]
    m = kind == 2  # flange faces (top and bottom)
    u = rng.uniform(0, 1, m.sum())
    rho = np.sqrt(r**2 + u * (rfp[m] ** 2 - r**2))
    top = rng.random(m.sum()) < 0.5
    pts[m] = np.stack([rho * cs[m], rho * sn[m], np.where(top, 0.0, -hf)], 1)
    nrm[m] = np.stack([np.zeros(m.sum()), np.zeros(m.sum()), np.where(top, 1.0, -1.0)], 1)
    m = kind == 3  # tube end cap
    rho = np.sqrt(rng.uniform(0, r**2, m.sum()))
    pts[m] = np.stack([rho * cs[m], rho * sn[m], np.full(m.sum(), L)], 1)
    nrm[m] = np.array([0.0, 0.0, 1.0])
    if k:
        pts[:, 2] -= pts[:, 2].mean()
    else:
        pts -= pts.mean(axis=0)
    return pts, nrm


@lru_cache(maxsize=16)
def part_keypoints(
    num_points: int, size: float = 40.0, symmetry_order: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """N farthest-point-sampled keypoints (N, 3) and normals (N, 3) of the simulated part
    (k-lobed flange when ``symmetry_order`` k >= 2)."""
    pts, nrm = _part_surface(size, lobes=symmetry_order)
    idx = np.zeros(num_points, dtype=np.int64)
    d = np.linalg.norm(pts - pts[0], axis=1)
    for i in range(1, num_points):
        idx[i] = int(np.argmax(d))
        d = np.minimum(d, np.linalg.norm(pts - pts[idx[i]], axis=1))
    return pts[idx].copy(), nrm[idx].copy()


def part_symmetries(symmetry_order: int) -> np.ndarray:
    """(k, 4, 4) the k rotations about z of the k-lobed part, identity first."""
    k = max(int(symmetry_order), 1)
    G = np.tile(np.eye(4), (k, 1, 1))
    for j in range(1, k):
        G[j, :3, :3] = rotation_from_axis_angle(np.array([0.0, 0.0, 2 * np.pi * j / k]))
    return G


def _look_at(center: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    """T_cam_world (4, 4) of an OpenCV camera at ``center`` looking at ``target``."""
    z = target - center
    z /= np.linalg.norm(z)
    up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R_world_cam = np.stack([x, y, z], axis=1)
    c, s = np.cos(roll), np.sin(roll)
    R_world_cam = R_world_cam @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return invert_transform(make_transform(R_world_cam, center))


def simulate_case(config: SimulationConfig, rng: np.random.Generator) -> SimulatedCase:
    """Draw one instance: a random pose in the bin, V random cameras, corrupted keypoints."""
    V, N = config.num_views, config.num_points
    sym_k = config.symmetry_order if config.symmetry_order >= 2 else 0
    P, normals = part_keypoints(N, config.part_size_mm, sym_k)
    T_world_obj = make_transform(
        random_rotation(rng),
        np.array([rng.uniform(-80, 80), rng.uniform(-80, 80), rng.uniform(10, 60)]),
    )
    K = np.broadcast_to(make_intrinsics(config.f_px, config.f_px, *config.c_px), (V, 3, 3)).copy()
    T_cw = np.empty((V, 4, 4))
    for v in range(V):
        rad = config.lateral_mm * np.sqrt(rng.random())
        az = rng.uniform(0, 2 * np.pi)
        center = np.array([rad * np.cos(az), rad * np.sin(az), rng.uniform(*config.height_mm)])
        target = T_world_obj[:3, 3] + rng.normal(0, 20, 3)
        T_cw[v] = _look_at(center, target, rng.uniform(-np.pi, np.pi))

    centers = -np.einsum("vji,vj->vi", T_cw[:, :3, :3], T_cw[:, :3, 3])
    G = view_sym = None
    if sym_k:
        # SAT labels: view v sees keypoint n at the projection of S_v p_n (per-view S_v).
        G = part_symmetries(sym_k)
        view_sym = canonical_symmetry_index(T_cw[:, :3, :3] @ T_world_obj[:3, :3], G)
        Rs = G[view_sym, :3, :3]  # (V, 3, 3)
        Xv = (P @ np.swapaxes(Rs, 1, 2)) @ T_world_obj[:3, :3].T + T_world_obj[:3, 3]
        uv_true = project_world_points(Xv, K, T_cw, per_view=True)[0]  # (V, N, 2)
        n_world = (normals @ np.swapaxes(Rs, 1, 2)) @ T_world_obj[:3, :3].T  # (V, N, 3)
        facing = np.einsum("vnj,vnj->vn", n_world, centers[:, None, :] - Xv) > 0
    else:
        X = P @ T_world_obj[:3, :3].T + T_world_obj[:3, 3]
        uv_true = project_world_points(X, K, T_cw)[0]  # (V, N, 2)
        # Self-occlusion: visible when the surface faces the camera.
        n_world = normals @ T_world_obj[:3, :3].T
        facing = np.einsum("nj,vnj->vn", n_world, centers[:, None, :] - X[None]) > 0
    W, H = config.image_size
    inside = (uv_true[..., 0] >= 0) & (uv_true[..., 0] < W) & (uv_true[..., 1] >= 0)
    inside &= uv_true[..., 1] < H
    visible = facing & inside

    # Per-view pose-structured error: the view sees the part at a slightly wrong pose.
    uv = np.empty((V, N, 2))
    for v in range(V):
        dR = np.eye(3)
        if config.structured_rot_deg > 0:
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            ang = np.radians(rng.normal(0, config.structured_rot_deg))
            dR = rotation_from_axis_angle(axis * ang)
        dt_cam = rng.normal(0, 1, 3) * np.array([1.0, 1.0, 3.0]) * config.structured_trans_mm
        T_cam_obj = T_cw[v] @ T_world_obj
        T_err = T_cam_obj.copy()
        T_err[:3, :3] = T_cam_obj[:3, :3] @ dR
        T_err[:3, 3] += dt_cam
        Xw = Xv[v] if sym_k else X
        uv[v] = project_world_points(Xw, K[v : v + 1],
                                     (T_err @ invert_transform(T_world_obj))[None])[0][0]
    uv += rng.normal(0, config.noise_px, uv.shape)

    clean = visible.copy()
    # Occluded regions: a coherent group of keypoints with a large common offset.
    n_occ = int(round(config.occlusion_fraction * N))
    for v in range(V):
        if n_occ and rng.random() < config.occlusion_prob:
            seed_pt = P[rng.integers(N)]
            region = np.argsort(np.linalg.norm(P - seed_pt, axis=1))[:n_occ]
            ang = rng.uniform(0, 2 * np.pi)
            mag = rng.uniform(*config.occlusion_offset_px)
            uv[v, region] += mag * np.array([np.cos(ang), np.sin(ang)])
            uv[v, region] += rng.normal(0, 3.0, (n_occ, 2))
            visible[v, region] = True
            clean[v, region] = False
    # Gross outliers: uniform in the instance's (1.5x enlarged) box.
    if config.outlier_ratio > 0:
        for v in range(V):
            box_uv = uv_true[v][np.isfinite(uv_true[v, :, 0])]
            lo, hi = box_uv.min(axis=0), box_uv.max(axis=0)
            mid, half = (lo + hi) / 2, 0.75 * np.max(hi - lo)
            out = visible[v] & (rng.random(N) < config.outlier_ratio)
            uv[v, out] = rng.uniform(mid - half, mid + half, (int(out.sum()), 2))
            clean[v, out] = False
    if config.dropout > 0:
        drop = rng.random((V, N)) < config.dropout
        visible &= ~drop
    clean &= visible
    diam = float(np.max(np.linalg.norm(P[:, None] - P[None], axis=-1)))
    obs = MultiViewKeypoints(keypoints=uv, visible=visible, K=K, T_cam_world=T_cw)
    return SimulatedCase(obs, P, T_world_obj, clean, diam, G, view_sym)
