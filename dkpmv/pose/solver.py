"""The DKPMV three-stage multi-view pose solver.

Stage 1 (:mod:`dkpmv.pose.stage1`) reconstructs an outlier-free point cloud, stage 2
(:mod:`dkpmv.pose.stage2`) aligns the model keypoints to it, stage 3
(:mod:`dkpmv.pose.refine`) refines the pose on the multi-view reprojection error.
"""

from __future__ import annotations

import time
import warnings
from typing import Protocol, runtime_checkable

import numpy as np

from dkpmv.pose.refine import run_stage3
from dkpmv.pose.stage1 import reconstruct_points, reprojection_errors
from dkpmv.pose.stage2 import align_points
from dkpmv.pose.types import MultiViewKeypoints, PoseEstimate, SolverConfig

__all__ = ["Solver", "DKPMVSolver", "estimate_pose", "check_model_points", "finalize_estimate"]


@runtime_checkable
class Solver(Protocol):
    """Anything that turns multi-view keypoints of one instance into a pose."""

    def estimate(self, obs: MultiViewKeypoints, model_points: np.ndarray) -> PoseEstimate: ...


def check_model_points(model_points: np.ndarray, num_points: int) -> np.ndarray:
    """Return model_points as float64 (N, 3), raising ValueError on a bad shape or value."""
    P = np.asarray(model_points)
    if P.dtype.kind not in "fiu":
        raise ValueError(f"model_points: expected a real numeric array, got dtype {P.dtype}")
    P = P.astype(np.float64, copy=False)
    if P.shape != (num_points, 3):
        raise ValueError(f"model_points: expected shape ({num_points}, 3), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError("model_points: expected finite values")
    return P


def finalize_estimate(
    obs: MultiViewKeypoints,
    model_points: np.ndarray,
    T_world_obj: np.ndarray,
    tau_px: float,
    points_3d: np.ndarray | None,
    timings_ms: dict[str, float],
) -> PoseEstimate:
    """A successful PoseEstimate: final inliers (error < tau_px) and their RMSE at the pose."""
    X = model_points @ T_world_obj[:3, :3].T + T_world_obj[:3, 3]
    e = reprojection_errors(obs.K, obs.T_cam_world, X, obs.keypoints, obs.usable())
    inliers = e < tau_px
    rmse = float(np.sqrt(np.mean(e[inliers] ** 2))) if inliers.any() else float("nan")
    if points_3d is None:
        points_3d = np.full((obs.num_points, 3), np.nan)
    return PoseEstimate(True, T_world_obj, inliers, points_3d, rmse, timings_ms, "")


def estimate_pose(
    obs: MultiViewKeypoints, model_points: np.ndarray, config: SolverConfig | None = None
) -> PoseEstimate:
    """Estimate T_world_obj of one instance from its keypoints in V views.

    Args:
        obs: the instance's keypoints, visibility, cameras and optional weights.
        model_points: (N, 3) model keypoints, object frame, mm (row n <-> keypoint n).
        config: solver settings (defaults: :class:`SolverConfig`).

    Returns:
        :class:`PoseEstimate`. Too few usable views or points give ``success=False`` and a
        message, never an exception.
    """
    config = config if config is not None else SolverConfig()
    if not isinstance(obs, MultiViewKeypoints):
        raise ValueError(f"obs: expected MultiViewKeypoints, got {type(obs).__name__}")
    P = check_model_points(model_points, obs.num_points)
    V, N = obs.num_views, obs.num_points
    rng = np.random.default_rng(config.seed)
    timings = {"stage1": 0.0, "stage2": 0.0, "stage3": 0.0}
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        t0 = time.perf_counter()
        s1 = reconstruct_points(obs, config, rng)
        t1 = time.perf_counter()
        timings["stage1"] = 1e3 * (t1 - t0)
        if s1.message:
            return PoseEstimate.failure(V, N, f"stage 1: {s1.message}", timings)
        idx = np.flatnonzero(s1.valid)
        point_weights = (obs.weight_array() * s1.inliers).sum(axis=0)[idx]
        s2 = align_points(P[idx], s1.points[idx], point_weights, config, rng)
        t2 = time.perf_counter()
        timings["stage2"] = 1e3 * (t2 - t1)
        if s2.message:
            est = PoseEstimate.failure(V, N, f"stage 2: {s2.message}", timings)
            est.points_3d = s1.points
            return est
        T = s2.T_world_obj
        if config.refine:
            T = run_stage3(obs, P, T, config).T_world_obj
        timings["stage3"] = 1e3 * (time.perf_counter() - t2)
        return finalize_estimate(obs, P, T, config.tau1_px, s1.points, timings)


class DKPMVSolver:
    """The three-stage solver behind the :class:`Solver` protocol."""

    def __init__(self, config: SolverConfig | None = None):
        self.config = config if config is not None else SolverConfig()

    def estimate(self, obs: MultiViewKeypoints, model_points: np.ndarray) -> PoseEstimate:
        return estimate_pose(obs, model_points, self.config)

    def __repr__(self) -> str:
        return f"DKPMVSolver({self.config!r})"
