"""Baseline solvers behind the :class:`~dkpmv.pose.solver.Solver` protocol.

* :class:`Min3PSolver` — the minimal 3-point generalized-camera solver (gP3P, the paper's
  Min3P) in RANSAC, from all model keypoint <-> 2D keypoint correspondences of every
  view; optionally followed by our stage 3. ``Min3PConfig.refinement`` picks the variant:
  "lo+bundle" (PoseLib's ``estimate_generalized_absolute_pose``: LO-RANSAC, i.e. a
  non-linear refinement of every new best model and of the final one, then a Cauchy
  bundle adjustment on the inliers), "lo" (the same without the final bundle
  adjustment, ``bundle_opt max_iterations=0``) or "none" (the paper's Min3P "w/o NO":
  ``poselib.gp3p`` on 3-correspondence samples in a plain MSAC RANSAC with PoseLib's
  iteration rule, no local or final refinement; PoseLib's RANSAC always runs its LO
  step, it has no option to turn it off, so this RANSAC is ours).
* :class:`PnPFusionSolver` — per-view OpenCV ``solvePnPRansac``; the per-view pose with
  the best multi-view reprojection score wins (CosyPose-style pose-level fusion),
  optionally refined by our stage 3.

With ``symmetries`` (per-view SAT-canonical keypoints, see
:func:`~dkpmv.pose.estimate_pose`) both resolve each view's symmetry element at their pose
exactly as DKPMV does (and the ``refine`` variants refine on the per-view model points);
PnP fusion scores each candidate against every view under that view's best element.

PoseLib and OpenCV are optional (extra ``baselines``) and imported on first use; a
missing package raises :class:`BaselineUnavailable` with the install hint.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from dkpmv.geometry.ransac import ransac_iterations, sample_subsets
from dkpmv.geometry.transforms import invert_transform, rotation_from_axis_angle
from dkpmv.geometry.triangulation import viewing_rays
from dkpmv.pose.refine import run_stage3
from dkpmv.pose.solver import check_model_points, finalize_estimate, resolve_and_refine
from dkpmv.pose.stage1 import reprojection_errors
from dkpmv.pose.symmetry import check_symmetries, symmetric_model_points
from dkpmv.pose.types import MultiViewKeypoints, PoseEstimate, SolverConfig

__all__ = [
    "BaselineUnavailable",
    "Min3PConfig",
    "Min3PSolver",
    "PnPFusionConfig",
    "PnPFusionSolver",
]


class BaselineUnavailable(ImportError):
    """A baseline's optional package (PoseLib or OpenCV) is not installed."""


def _import(module: str, baseline: str):
    try:
        return __import__(module)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise BaselineUnavailable(
            f"baseline {baseline!r} needs the optional package {module!r}: "
            "pip install 'dkpmv[baselines]'"
        ) from exc


MIN3P_REFINEMENTS = ("lo+bundle", "lo", "none")


@dataclass
class Min3PConfig:
    """gP3P RANSAC over all views (PoseLib), see the module docstring.

    Attributes:
        max_reproj_error_px: RANSAC inlier threshold, px.
        min_iterations, max_iterations, success_prob: PoseLib RANSAC settings
            (PoseLib's defaults: 1000, 100000, 0.9999); "none" uses the same rule
            (at least min_iterations samples, then PoseLib's adaptive count x 3).
        refinement: "lo+bundle" (PoseLib default), "lo" (no final bundle adjustment) or
            "none" (no LO, no refinement: the paper's Min3P w/o NO).
        refine: follow with our stage 3 (settings from ``stage3``).
        stage3: stage-3 settings (loss, scale, gate) when ``refine``; its tau1_px is also
            the threshold of the reported inliers.
        seed: PoseLib's RANSAC seed.
    """

    max_reproj_error_px: float = 8.0
    min_iterations: int = 1000
    max_iterations: int = 100000
    success_prob: float = 0.9999
    refine: bool = False
    stage3: SolverConfig = field(default_factory=SolverConfig)
    seed: int = 0
    refinement: str = "lo+bundle"

    def __post_init__(self) -> None:
        if self.refinement not in MIN3P_REFINEMENTS:
            raise ValueError(
                f"Min3PConfig.refinement: expected one of {MIN3P_REFINEMENTS}, "
                f"got {self.refinement!r}"
            )
        if not float(self.max_reproj_error_px) > 0:
            raise ValueError(
                f"Min3PConfig.max_reproj_error_px: expected > 0, got {self.max_reproj_error_px}"
            )


def gp3p_ransac(
    poselib, obs: MultiViewKeypoints, P: np.ndarray, config: Min3PConfig,
    rng: np.random.Generator, batch: int = 128,
) -> tuple[np.ndarray | None, int]:
    """Plain MSAC RANSAC with PoseLib's minimal gP3P solver: no LO, no refinement.

    Correspondences are all usable (view, keypoint) pairs: the world ray through the
    pixel from the view's centre and the model point. Samples are drawn in batches;
    ``poselib.gp3p`` solves each (up to 4 poses; it has no batched entry point, so this
    one call per sample is the only per-hypothesis Python step) and all hypotheses of a
    batch are scored at once by MSAC, ``sum min(e², tau²)`` over every correspondence's
    reprojection error e (px) in its own view. At least ``min_iterations`` samples are
    drawn, then PoseLib's adaptive count (3 x the standard one) for the best inlier
    ratio, capped at ``max_iterations``.

    The scoring does not go through :func:`~dkpmv.geometry.camera.project_world_points`:
    it is the loop's hot path, so each view's camera is composed with all H hypotheses
    (``P_v [R | t]`` with P_v = K_v [R_v | t_v]; H small matrices) and that view's own
    model points mapped in one batched GEMM, instead of transforming the L points by every
    hypothesis and then projecting all of them into all V views (V times the work, of
    which only each point's own view is kept); squared errors come straight from the
    homogeneous coordinates (as :class:`dkpmv.pose.refine._Problem` does for its
    residuals).

    Returns:
        ``(T_world_obj (4, 4) or None, number of inliers)``.
    """
    vi, ni = np.nonzero(obs.usable())
    L = len(vi)
    if L < 3:
        return None, 0
    centers, dirs = viewing_rays(obs.K[vi], obs.T_cam_world[vi], obs.keypoints[vi, ni][:, None])
    dirs = dirs[:, 0] / np.linalg.norm(dirs[:, 0], axis=1, keepdims=True)
    X = P[ni]
    uv = obs.keypoints[vi, ni]
    obs_P = obs.K @ obs.T_cam_world[:, :3, :]  # (V, 3, 4) camera matrices
    starts = np.searchsorted(vi, np.arange(obs.num_views + 1))  # vi is sorted by view
    views = [(v, slice(starts[v], starts[v + 1])) for v in range(obs.num_views)
             if starts[v + 1] > starts[v]]
    tau2 = config.max_reproj_error_px**2
    best_cost, best_T, best_inl = np.inf, None, 0
    drawn, needed = 0, config.max_iterations
    while drawn < config.max_iterations and (drawn < config.min_iterations or drawn < needed):
        idx = sample_subsets(rng, L, 3, min(batch, config.max_iterations - drawn))
        drawn += len(idx)
        poses = [pose for s in idx for pose in poselib.gp3p(centers[s], dirs[s], X[s])]
        if not poses:
            continue
        R = np.stack([q.R for q in poses])  # (H, 3, 3)
        t = np.stack([q.t for q in poses])  # (H, 3)
        # Each view's camera composed with every hypothesis: one GEMM per view (V <= a
        # few dozen) maps that view's model points for all H hypotheses at once.
        e2 = np.empty((len(R), L))
        for v, sl in views:
            M = obs_P[v][:, :3] @ R  # (H, 3, 3): K_v R_cw,v R
            m = obs_P[v][:, :3] @ t[..., None] + obs_P[v][:, 3:]  # (H, 3, 1)
            h = np.matmul(M, X[sl].T) + m  # (H, 3, L_v)
            z = h[:, 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                d2 = (h[:, 0] / z - uv[sl, 0]) ** 2 + (h[:, 1] / z - uv[sl, 1]) ** 2
            e2[:, sl] = np.where((z > 0) & np.isfinite(d2), d2, np.inf)
        cost = np.minimum(e2, tau2).sum(axis=1)
        k = int(np.argmin(cost))
        if cost[k] < best_cost:
            best_cost = float(cost[k])
            best_T = np.eye(4)
            best_T[:3, :3], best_T[:3, 3] = R[k], t[k]
            best_inl = int((e2[k] < tau2).sum())
            needed = 3 * ransac_iterations(best_inl / L, 3, config.success_prob)
    return best_T, best_inl


@dataclass
class PnPFusionConfig:
    """Per-view OpenCV PnP RANSAC with pose-level fusion.

    Attributes:
        reproj_error_px: per-view RANSAC threshold, px; also the fusion score's tau.
        iterations, confidence: ``solvePnPRansac`` settings.
        method: OpenCV PnP flag name used inside RANSAC, e.g. "SOLVEPNP_AP3P", "SOLVEPNP_EPNP",
            "SOLVEPNP_ITERATIVE", "SOLVEPNP_SQPNP".
        refine: follow the fused pose with our stage 3 (settings from ``stage3``).
        stage3: stage-3 settings when ``refine``; its tau1_px thresholds the reported inliers.
    """

    reproj_error_px: float = 8.0
    iterations: int = 200
    confidence: float = 0.999
    method: str = "SOLVEPNP_AP3P"
    refine: bool = False
    stage3: SolverConfig = field(default_factory=SolverConfig)


def _finish(obs, P, G, T, cfg_refine: bool, stage3: SolverConfig, timings, t_start):
    """Optional stage 3 (per-view symmetry resolution first when G has M > 1) and the
    final PoseEstimate; stage-3 time is measured from t_start."""
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        if G is not None and len(G) > 1:
            sym = resolve_and_refine(obs, P, symmetric_model_points(P, G), T, stage3, cfg_refine)
            timings["stage3"] = 1e3 * (time.perf_counter() - t_start)
            return finalize_estimate(obs, sym.model_points, sym.T_world_obj, stage3.tau1_px,
                                     None, timings, sym.view_symmetries,
                                     stage3 if cfg_refine else None)
        if cfg_refine:
            T = run_stage3(obs, P, T, stage3).T_world_obj
            timings["stage3"] = 1e3 * (time.perf_counter() - t_start)
    view_sym = None if G is None else np.where(obs.usable().any(axis=1), 0, -1)
    return finalize_estimate(obs, P, T, stage3.tau1_px, None, timings, view_sym,
                             stage3 if cfg_refine else None)


class Min3PSolver:
    """gP3P RANSAC over all views' 2D-3D correspondences (PoseLib), see module doc."""

    def __init__(self, config: Min3PConfig | None = None):
        self.config = config if config is not None else Min3PConfig()
        self._poselib = _import("poselib", "min3p")

    def estimate(
        self, obs: MultiViewKeypoints, model_points: np.ndarray,
        symmetries: np.ndarray | None = None,
    ) -> PoseEstimate:
        cfg = self.config
        P = check_model_points(model_points, obs.num_points)
        G = check_symmetries(symmetries)
        V, N = obs.num_views, obs.num_points
        pl = self._poselib
        usable = obs.usable()
        t0 = time.perf_counter()
        views = [v for v in range(V) if usable[v].any()]
        if len(views) < 1 or usable.sum() < 3:
            return PoseEstimate.failure(V, N, "min3p: fewer than 3 usable correspondences")
        if cfg.refinement == "none":
            T, n_inl = gp3p_ransac(pl, obs, P, cfg, np.random.default_rng(cfg.seed))
            t1 = time.perf_counter()
            timings = {"stage1": 1e3 * (t1 - t0), "stage2": 0.0, "stage3": 0.0}
            if T is None or n_inl < 3:
                return PoseEstimate.failure(V, N, "min3p: RANSAC found no pose", timings)
            return _finish(obs, P, G, T, cfg.refine, cfg.stage3, timings, t1)
        pts2d, pts3d, exts, cams = [], [], [], []
        for v in views:
            m = usable[v]
            pts2d.append(np.ascontiguousarray(obs.keypoints[v, m]))
            pts3d.append(np.ascontiguousarray(P[m]))
            ext = pl.CameraPose()
            ext.R = obs.T_cam_world[v, :3, :3]
            ext.t = obs.T_cam_world[v, :3, 3]
            exts.append(ext)
            K = obs.K[v]
            cams.append({
                "model": "PINHOLE", "width": 0, "height": 0,
                "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]],
            })
        ransac = {
            "max_reproj_error": cfg.max_reproj_error_px, "min_iterations": cfg.min_iterations,
            "max_iterations": cfg.max_iterations, "success_prob": cfg.success_prob,
            "seed": cfg.seed,
        }
        bundle = {"max_iterations": 0} if cfg.refinement == "lo" else {}
        pose, info = pl.estimate_generalized_absolute_pose(pts2d, pts3d, exts, cams, ransac,
                                                           bundle)
        t1 = time.perf_counter()
        T = np.eye(4)
        T[:3, :3] = pose.R
        T[:3, 3] = pose.t
        timings = {"stage1": 1e3 * (t1 - t0), "stage2": 0.0, "stage3": 0.0}
        if info.get("num_inliers", 0) < 3 or not np.all(np.isfinite(T)):
            return PoseEstimate.failure(V, N, "min3p: RANSAC found no pose", timings)
        return _finish(obs, P, G, T, cfg.refine, cfg.stage3, timings, t1)


class PnPFusionSolver:
    """Per-view ``cv2.solvePnPRansac`` + pose-level fusion, see module doc."""

    def __init__(self, config: PnPFusionConfig | None = None):
        self.config = config if config is not None else PnPFusionConfig()
        self._cv2 = _import("cv2", "pnp_fusion")
        if not hasattr(self._cv2, self.config.method):
            raise ValueError(f"PnPFusionConfig.method: unknown OpenCV flag {self.config.method!r}")

    def estimate(
        self, obs: MultiViewKeypoints, model_points: np.ndarray,
        symmetries: np.ndarray | None = None,
    ) -> PoseEstimate:
        cfg = self.config
        cv2 = self._cv2
        P = check_model_points(model_points, obs.num_points)
        G = check_symmetries(symmetries)
        V, N = obs.num_views, obs.num_points
        usable = obs.usable()
        t0 = time.perf_counter()
        flag = getattr(cv2, cfg.method)
        candidates = []
        for v in range(V):
            m = usable[v]
            if m.sum() < 6:
                continue
            ok, rvec, tvec, _ = cv2.solvePnPRansac(
                P[m], obs.keypoints[v, m], obs.K[v], None, iterationsCount=cfg.iterations,
                reprojectionError=cfg.reproj_error_px, confidence=cfg.confidence, flags=flag,
            )
            if not ok:
                continue
            T_cam_obj = np.eye(4)
            T_cam_obj[:3, :3] = rotation_from_axis_angle(rvec.reshape(3))
            T_cam_obj[:3, 3] = tvec.reshape(3)
            candidates.append(invert_transform(obs.T_cam_world[v]) @ T_cam_obj)
        t1 = time.perf_counter()
        timings = {"stage1": 1e3 * (t1 - t0), "stage2": 0.0, "stage3": 0.0}
        if not candidates:
            return PoseEstimate.failure(V, N, "pnp_fusion: no view gave a PnP pose", timings)
        Ts = np.stack(candidates)  # (C, 4, 4)
        Q = P[None] if G is None or len(G) < 2 else symmetric_model_points(P, G)  # (M, N, 3)
        X = np.einsum("cij,mnj->cmni", Ts[:, :3, :3], Q) + Ts[:, None, None, :3, 3]
        with np.errstate(all="ignore"):
            e = reprojection_errors(obs.K, obs.T_cam_world, X, obs.keypoints, usable)
        # (C, M, V, N): each view scored under its best element (the only one without G).
        tau = cfg.reproj_error_px
        per_view = np.where(e < tau, 1.0 - (e / tau) ** 2, 0.0).sum(axis=-1).max(axis=1)
        T = Ts[int(np.argmax(per_view.sum(axis=-1)))]
        t2 = time.perf_counter()
        timings["stage2"] = 1e3 * (t2 - t1)
        return _finish(obs, P, G, T, cfg.refine, cfg.stage3, timings, t2)
