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

from dkpmv.pose.refine import noise_scale, refine_pose, round_setup, run_stage3, stage3_scales
from dkpmv.pose.stage1 import reconstruct_points
from dkpmv.pose.stage2 import align_points
from dkpmv.pose.symmetry import (
    check_symmetries,
    model_point_errors,
    per_view_model_points,
    relabel_to_reference,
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
    config: SolverConfig | None = None,
) -> PoseEstimate:
    """A successful PoseEstimate: final inliers (error < tau_px) and their RMSE at the pose.

    ``model_points``: (N, 3), or (V, N, 3) per-view model points (the inliers are then
    w.r.t. each view's own points); ``view_symmetries`` (V,) is stored as given. With a
    ``config`` that is ``noise_adaptive``, the noise scale is estimated at the final pose
    (``sigma_px``) and the inliers use the gate ``gate_sigmas * sigma_px`` instead.
    """
    model_points = check_model_points(model_points, obs.num_points, obs.num_views)
    e = model_point_errors(obs, model_points, T_world_obj)
    sigma = float("nan")
    if config is not None and config.noise_adaptive:
        sigma = noise_scale(obs, model_points, T_world_obj, config, errors=e)
        tau_px = stage3_scales(config, sigma, first=False)[0] if np.isfinite(sigma) else tau_px
    inliers = e < tau_px
    rmse = float(np.sqrt(np.mean(e[inliers] ** 2))) if inliers.any() else float("nan")
    if points_3d is None:
        points_3d = np.full((obs.num_points, 3), np.nan)
    return PoseEstimate(True, T_world_obj, inliers, points_3d, rmse, timings_ms, "",
                        view_symmetries, sigma, errors_px=e)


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
        s3 = run_stage3(obs, Pv, T, config)
        T = s3.T_world_obj
        new, _ = resolve_view_symmetries(obs, sym_points, T, tau)
        if np.any(new != index):
            index, Pv = new, per_view_model_points(model_points, sym_points, new)
            setup = round_setup(obs, Pv, T, config, first=False)
            res = refine_pose(obs, Pv, T, config, observations=setup.observations,
                              f_scale_px=setup.f_scale_px, view_weights=setup.view_weights)
            if res.success:
                T = res.T_world_obj
    return SymmetryResolution(T, Pv, index)


def _symmetric_score(obs, Q, T, tau, explained_fraction=0.3):
    """Symmetric MSAC score of pose T (each view under its best element) and whether it
    explains every view: each view with >= 3 usable keypoints scores at least
    ``explained_fraction`` of its usable (weighted) keypoints."""
    best = resolve_view_symmetries(obs, Q, T, tau)[1].max(axis=1)  # (V,)
    usable = obs.usable()
    mass = (obs.weight_array() * usable).sum(axis=1)
    seen = usable.sum(axis=1) >= 3
    return float(best.sum()), bool(np.all(best[seen] >= explained_fraction * mass[seen]))


def _relabelled_pose(obs, P, G, config):
    """Stages 1-2 on the observations relabelled to one reference view (None if that fails)."""
    sub = relabel_to_reference(obs, P, G, config.tau1_px, 0.5 * config.tau2_mm,
                               config.sampson)
    if sub is None:
        return None
    rng = np.random.default_rng(config.seed)
    s1 = reconstruct_points(sub, config, rng)
    if s1.message:
        return None
    s2 = _stage2(sub, P, s1, config, rng)
    return None if s2.message else s2.T_world_obj


def _stage2(obs, P, s1, config, rng):
    """Stage 2 on the points stage 1 reconstructed (weights: their inlier weights)."""
    idx = np.flatnonzero(s1.valid)
    point_weights = (obs.weight_array() * s1.inliers).sum(axis=0)[idx]
    return align_points(P[idx], s1.points[idx], point_weights, config, rng)


def _consistent_views_pose(obs, P, Q, T, config, rng):
    """Stages 1-2 again on the largest set (>= 2) of views sharing one element at T (T if
    all views share it, no two do, or the re-run fails)."""
    index, score = resolve_view_symmetries(obs, Q, T, config.tau1_px)
    used = index >= 0
    if used.sum() < 2:
        return T
    counts = np.bincount(index[used], minlength=len(Q))
    support = np.bincount(index[used], weights=score[used, index[used]], minlength=len(Q))
    ref = int(np.lexsort((-support, -counts))[0])  # most views, then the best score
    other = (index != ref) & obs.usable().any(axis=1)
    if counts[ref] < 2 or not other.any():
        return T
    sub = MultiViewKeypoints(obs.keypoints, obs.visible & ~other[:, None], obs.K,
                             obs.T_cam_world, obs.weights)
    s1 = reconstruct_points(sub, config, rng)
    if s1.message:
        return T
    s2 = _stage2(sub, P, s1, config, rng)
    return T if s2.message else s2.T_world_obj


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
        cache: dict = {}
        s1 = reconstruct_points(obs, config, rng, cache=cache)
        t1 = time.perf_counter()
        timings["stage1"] = 1e3 * (t1 - t0)
        if s1.message:
            est = PoseEstimate.failure(V, N, f"stage 1: {s1.message}", timings)
            est.view_symmetries = None if G is None else np.full(V, -1)
            return est
        s2 = _stage2(obs, P, s1, config, rng)
        t2 = time.perf_counter()
        timings["stage2"] = 1e3 * (t2 - t1)
        if s2.message:
            est = PoseEstimate.failure(V, N, f"stage 2: {s2.message}", timings)
            est.points_3d = s1.points
            est.view_symmetries = None if G is None else np.full(V, -1)
            return est
        T = s2.T_world_obj
        if G is not None and len(G) > 1:
            Q = symmetric_model_points(P, G)
            # Per-view labels can make an inconsistent pair win stage 1: the next-best
            # pairs give further hypotheses, each scored over all views under each view's
            # best element (the symmetric MSAC score).
            best, explained = _symmetric_score(obs, Q, T, config.tau1_px)
            for rank in range(1, config.symmetry_pair_hypotheses):
                if explained:
                    break  # every view is explained: no further hypotheses needed
                r_rng = np.random.default_rng(config.seed + rank)
                s1_r = reconstruct_points(obs, config, r_rng, pair_rank=rank, cache=cache)
                if s1_r.message or s1_r.pair == s1.pair:
                    continue
                s2_r = _stage2(obs, P, s1_r, config, r_rng)
                if s2_r.message:
                    continue
                sc, expl = _symmetric_score(obs, Q, s2_r.T_world_obj, config.tau1_px)
                if sc > best:
                    best, explained, T, s1 = sc, expl, s2_r.T_world_obj, s1_r
            if not explained and config.symmetry_relabel:
                # Maybe no two views share an element: relabel every view to one
                # reference view's labelling (nearest keypoint under the element that
                # best fits the epipolar geometry) and run stages 1-2 on that.
                T_r = _relabelled_pose(obs, P, G, config)
                if T_r is not None:
                    # Only a hypothesis that explains every view replaces the best pair's:
                    # with per-view elements a wrong pose can still collect a high score.
                    sc, expl = _symmetric_score(obs, Q, T_r, config.tau1_px)
                    if expl and sc > best:
                        best, T = sc, T_r
            t2 = time.perf_counter()
            timings["stage2"] = 1e3 * (t2 - t1)
            if not config.refine:
                # Without stage 3 the pose is stage 2's: redo stages 1-2 on the views that
                # share one element, so near-symmetric observations of the other views
                # (within tau1 by chance) do not bias the reconstruction.
                T = _consistent_views_pose(obs, P, Q, T, config, rng)
            sym = resolve_and_refine(obs, P, Q, T, config, config.refine)
            timings["stage3"] = 1e3 * (time.perf_counter() - t2)
            return finalize_estimate(obs, sym.model_points, sym.T_world_obj, config.tau1_px,
                                     s1.points, timings, sym.view_symmetries,
                                     config if config.refine else None)
        if config.refine:
            T = run_stage3(obs, P, T, config).T_world_obj
        timings["stage3"] = 1e3 * (time.perf_counter() - t2)
        view_sym = None
        if G is not None:  # the trivial group: every view that has usable keypoints uses it
            view_sym = np.where(obs.usable().any(axis=1), 0, -1)
        return finalize_estimate(obs, P, T, config.tau1_px, s1.points, timings, view_sym,
                                 config if config.refine else None)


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
