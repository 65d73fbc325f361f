"""The DKPMV three-stage multi-view pose solver.

Stage 1 (:mod:`dkpmv.pose.stage1`) reconstructs an outlier-free point cloud, stage 2
(:mod:`dkpmv.pose.stage2`) aligns the model keypoints to it, stage 3
(:mod:`dkpmv.pose.refine`) refines the pose on the multi-view reprojection error.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from dkpmv.pose.refine import gate_observations, refine_pose, run_stage3
from dkpmv.pose.stage1 import reconstruct_points
from dkpmv.pose.stage2 import align_points
from dkpmv.pose.symmetry import (
    check_symmetries,
    model_point_errors,
    per_view_model_points,
    resolve_view_symmetries,
    symmetric_model_points,
)
from dkpmv.pose.types import MultiViewKeypoints, PoseEstimate, SolverConfig, check_model_points

__all__ = [
    "Solver",
    "DKPMVSolver",
    "estimate_pose",
    "check_model_points",
    "finalize_estimate",
    "SymmetryResolution",
    "resolve_and_refine",
]


@runtime_checkable
class Solver(Protocol):
    """Anything that turns multi-view keypoints of one instance into a pose."""

    def estimate(
        self, obs: MultiViewKeypoints, model_points: np.ndarray,
        symmetries: np.ndarray | None = None,
    ) -> PoseEstimate:
        """Pose of one instance; ``symmetries`` (M, 4, 4) object-frame group (identity
        included) when the keypoints are SAT-canonical per view (see estimate_pose)."""
        ...


def finalize_estimate(
    obs: MultiViewKeypoints,
    model_points: np.ndarray,
    T_world_obj: np.ndarray,
    tau_px: float,
    points_3d: np.ndarray | None,
    timings_ms: dict[str, float],
    view_symmetries: np.ndarray | None = None,
) -> PoseEstimate:
    """A successful PoseEstimate: final inliers (error < tau_px) and their RMSE at the pose.

    ``model_points``: (N, 3), or (V, N, 3) per-view model points (the inliers are then
    w.r.t. each view's own points); ``view_symmetries`` (V,) is stored as given.
    """
    model_points = check_model_points(model_points, obs.num_points, obs.num_views)
    e = model_point_errors(obs, model_points, T_world_obj)
    inliers = e < tau_px
    rmse = float(np.sqrt(np.mean(e[inliers] ** 2))) if inliers.any() else float("nan")
    if points_3d is None:
        points_3d = np.full((obs.num_points, 3), np.nan)
    return PoseEstimate(True, T_world_obj, inliers, points_3d, rmse, timings_ms, "",
                        view_symmetries)


@dataclass
class SymmetryResolution:
    """Per-view symmetry elements at a pose and the pose refined with them.

    Attributes:
        T_world_obj: (4, 4) the (refined) pose.
        model_points: (V, N, 3) per-view model points ``S_v · p``.
        view_symmetries: (V,) int index into the symmetries, -1 for views no element
            explains (they keep the plain model points).
    """

    T_world_obj: np.ndarray
    model_points: np.ndarray
    view_symmetries: np.ndarray


def resolve_and_refine(
    obs: MultiViewKeypoints, model_points: np.ndarray, sym_points: np.ndarray,
    T_world_obj: np.ndarray, config: SolverConfig, refine: bool,
) -> SymmetryResolution:
    """Resolve each view's element at T_world_obj (score with ``config.tau1_px``); with
    ``refine``, run stage 3 on the per-view model points, re-resolve at the refined pose
    and, if any view changed its element, refine once more (one round, gated at tau1).

    Args:
        model_points: (N, 3) model keypoints; sym_points: (M, N, 3) their images under the
            symmetry group (:func:`~dkpmv.pose.symmetry.symmetric_model_points`).
    """
    tau = config.tau1_px
    index, _ = resolve_view_symmetries(obs, sym_points, T_world_obj, tau)
    Pv = per_view_model_points(model_points, sym_points, index)
    T = T_world_obj
    if refine:
        T = run_stage3(obs, Pv, T, config).T_world_obj
        new, _ = resolve_view_symmetries(obs, sym_points, T, tau)
        if np.any(new != index):
            index, Pv = new, per_view_model_points(model_points, sym_points, new)
            res = refine_pose(obs, Pv, T, config, observations=gate_observations(obs, Pv, T, tau))
            if res.success:
                T = res.T_world_obj
    return SymmetryResolution(T, Pv, index)


def estimate_pose(
    obs: MultiViewKeypoints, model_points: np.ndarray, config: SolverConfig | None = None,
    symmetries: np.ndarray | None = None,
) -> PoseEstimate:
    """Estimate T_world_obj of one instance from its keypoints in V views.

    Args:
        obs: the instance's keypoints, visibility, cameras and optional weights.
        model_points: (N, 3) model keypoints, object frame, mm (row n <-> keypoint n).
        config: solver settings (defaults: :class:`SolverConfig`).
        symmetries: optional (M, 4, 4) object-frame symmetry group, identity included (e.g.
            ``ObjectModel.symmetry_transforms()``), for SAT-canonical keypoints: view v's
            keypoint n may be the projection of ``S_v · p_n`` with S_v chosen per view.
            With M > 1, each view's S_v is resolved at the stage-2 pose (batched MSAC
            score over all (view, S)), stage 3 runs on the per-view model points
            ``S_v · p`` and the elements are re-resolved once at the refined pose.

    Returns:
        :class:`PoseEstimate`; with symmetries its ``view_symmetries`` (V,) indexes them
        and its inliers are w.r.t. the per-view model points; the pose is one of the
        equivalent ones. Too few usable views or points give ``success=False`` and a
        message, never an exception.
    """
    config = config if config is not None else SolverConfig()
    if not isinstance(obs, MultiViewKeypoints):
        raise ValueError(f"obs: expected MultiViewKeypoints, got {type(obs).__name__}")
    P = check_model_points(model_points, obs.num_points)
    G = check_symmetries(symmetries)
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
            est = PoseEstimate.failure(V, N, f"stage 1: {s1.message}", timings)
            est.view_symmetries = None if G is None else np.full(V, -1)
            return est
        idx = np.flatnonzero(s1.valid)
        point_weights = (obs.weight_array() * s1.inliers).sum(axis=0)[idx]
        s2 = align_points(P[idx], s1.points[idx], point_weights, config, rng)
        t2 = time.perf_counter()
        timings["stage2"] = 1e3 * (t2 - t1)
        if s2.message:
            est = PoseEstimate.failure(V, N, f"stage 2: {s2.message}", timings)
            est.points_3d = s1.points
            est.view_symmetries = None if G is None else np.full(V, -1)
            return est
        T = s2.T_world_obj
        if G is not None and len(G) > 1:
            sym = resolve_and_refine(obs, P, symmetric_model_points(P, G), T, config,
                                     config.refine)
            timings["stage3"] = 1e3 * (time.perf_counter() - t2)
            return finalize_estimate(obs, sym.model_points, sym.T_world_obj, config.tau1_px,
                                     s1.points, timings, sym.view_symmetries)
        if config.refine:
            T = run_stage3(obs, P, T, config).T_world_obj
        timings["stage3"] = 1e3 * (time.perf_counter() - t2)
        view_sym = None
        if G is not None:  # the trivial group: every view that has usable keypoints uses it
            view_sym = np.where(obs.usable().any(axis=1), 0, -1)
        return finalize_estimate(obs, P, T, config.tau1_px, s1.points, timings, view_sym)


class DKPMVSolver:
    """The three-stage solver behind the :class:`Solver` protocol."""

    def __init__(self, config: SolverConfig | None = None):
        self.config = config if config is not None else SolverConfig()

    def estimate(
        self, obs: MultiViewKeypoints, model_points: np.ndarray,
        symmetries: np.ndarray | None = None,
    ) -> PoseEstimate:
        return estimate_pose(obs, model_points, self.config, symmetries)

    def __repr__(self) -> str:
        return f"DKPMVSolver({self.config!r})"
