"""Multi-view fusion of SAT keypoints: each view labels its own symmetry representative.

A network trained with symmetry-aware labels (SAT, DESIGN.md §1.5) predicts, in view v,
the keypoints of the *canonical* pose ``T_cam_obj @ S*_v``, where ``S*_v`` minimises
``||R_cam_obj · R_S − I||`` over the symmetry group. ``S*_v`` depends on the camera, so the
views of one object usually pick different group elements: keypoint i of view u and
keypoint i of view v are then different physical points. A multi-view solver that assumes
one labelling for all views keeps only the views that agree with its best pair; with
perfect SAT keypoints that loses ~15 % of the (5 mm, 10°) recall on the Gear
(``tests/test_pipeline.py``).

:class:`SymmetricFusionSolver` wraps any solver: from its pose T it computes, for every
view, the group element SAT would have chosen there (the canonical representative of an
orbit does not depend on which equivalent pose it is computed from, so ``S_v`` is the
symmetry relative to T), and re-runs the stage-3 refinement with view v's keypoints
assigned to the model points ``S_v p_i`` (one block of model points per view), a few
rounds. The result replaces the base estimate only when it explains more observations.

The ``dkpmv.pose`` solvers now resolve the per-view elements themselves when given the
group (``estimate(..., symmetries=G)``, scored on the reprojection errors), which is what
the evaluation uses (:func:`fusion_enabled` decides when; ``symmetric_fusion`` in
configs/eval_robi.yaml). This wrapper applies the SAT rule itself instead of a score, for
solvers without that argument; on perfect SAT keypoints it recovers every Gear pose from
per-view PnP but fewer than the native resolution from the DKPMV solver
(``tests/test_symmetric_fusion.py``).

NumPy/SciPy only (``dkpmv.pose`` and ``dkpmv.objects.symmetry``).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from dkpmv.objects.symmetry import canonical_pose
from dkpmv.pose import MultiViewKeypoints, PoseEstimate, SolverConfig
from dkpmv.pose.refine import gate_observations, run_stage3

__all__ = ["SymmetricFusionConfig", "SymmetricFusionSolver", "view_symmetries",
           "expand_per_view", "FUSION_MODES", "fusion_enabled", "fusion_group"]


@dataclass(frozen=True)
class SymmetricFusionConfig:
    """Options of :class:`SymmetricFusionSolver`.

    Fields:
        rounds: relabel-and-refine rounds (the labels are recomputed at each new pose).
        refine: the stage-3 settings (tau1_px gates the reported inliers).
    """

    rounds: int = 2
    refine: SolverConfig = field(default_factory=SolverConfig)

    def __post_init__(self) -> None:
        if self.rounds < 1:
            raise ValueError(f"SymmetricFusionConfig.rounds: expected >= 1, got {self.rounds}")


def view_symmetries(T_world_obj: np.ndarray, T_cam_world: np.ndarray, symmetries: np.ndarray,
                    continuous: Sequence[Mapping] | None = None) -> np.ndarray:
    """(V, 4, 4) the SAT symmetry element of each view for an object at T_world_obj (4, 4).

    ``symmetries`` (M, 4, 4) and ``continuous`` are the arguments of
    :func:`dkpmv.objects.symmetry.canonical_pose` (as ``dkpmv.data.crops.sat_group``
    builds them for training).
    """
    T = np.asarray(T_cam_world, dtype=np.float64) @ np.asarray(T_world_obj, dtype=np.float64)
    return canonical_pose(T, symmetries, continuous=continuous or None).S


def expand_per_view(obs: MultiViewKeypoints, model_points: np.ndarray, S: np.ndarray
                    ) -> tuple[MultiViewKeypoints, np.ndarray]:
    """Observations with one block of model points per view: view v sees only ``S_v p_i``.

    Returns (observations with keypoints (V, V*N, 2), model points (V*N, 3)).
    """
    V, N = obs.visible.shape
    P = np.asarray(model_points, dtype=np.float64)
    P_x = (np.einsum("vij,nj->vni", S[:, :3, :3], P) + S[:, None, :3, 3]).reshape(V * N, 3)
    kp = np.zeros((V, V * N, 2))
    vis = np.zeros((V, V * N), dtype=bool)
    w = None if obs.weights is None else np.zeros((V, V * N))
    for v in range(V):
        block = slice(v * N, (v + 1) * N)
        kp[v, block] = np.nan_to_num(obs.keypoints[v])
        vis[v, block] = obs.usable()[v]
        if w is not None:
            w[v, block] = obs.weights[v]
    return MultiViewKeypoints(kp, vis, obs.K, obs.T_cam_world, w), P_x


def _diagonal_blocks(mask: np.ndarray, V: int, N: int) -> np.ndarray:
    """(V, N) from a (V, V*N) mask: view v's own block."""
    return mask.reshape(V, V, N)[np.arange(V), np.arange(V)]


class SymmetricFusionSolver:
    """A solver whose poses are refined with per-view SAT symmetry labels.

    Args:
        base: any solver (``estimate(obs, model_points) -> PoseEstimate``).
        symmetries: (M, 4, 4) discrete group (identity included) as used for the SAT labels.
        continuous: BOP continuous symmetries solved in closed form (see ``sat_group``).
        config: :class:`SymmetricFusionConfig`.
    """

    def __init__(self, base, symmetries: np.ndarray,
                 continuous: Sequence[Mapping] | None = None,
                 config: SymmetricFusionConfig | None = None) -> None:
        G = np.asarray(symmetries, dtype=np.float64)
        if G.ndim != 3 or G.shape[1:] != (4, 4) or len(G) == 0:
            raise ValueError(f"symmetries: expected (M, 4, 4) with M >= 1, got {G.shape}")
        self.base = base
        self.symmetries = G
        self.continuous = list(continuous or [])
        self.config = config or SymmetricFusionConfig()

    def __repr__(self) -> str:
        return f"SymmetricFusionSolver({self.base!r}, M={len(self.symmetries)})"

    def estimate(self, obs: MultiViewKeypoints, model_points: np.ndarray,
                 symmetries: np.ndarray | None = None) -> PoseEstimate:
        """The base solver's estimate (``symmetries`` forwarded to it when given), then the
        per-view relabelled refinement."""
        if symmetries is None:
            est = self.base.estimate(obs, model_points)
        else:
            est = self.base.estimate(obs, model_points, symmetries=symmetries)
        if not est.success:
            return est
        t0 = time.perf_counter()
        V, N = obs.visible.shape
        cfg = self.config.refine
        T = est.T_world_obj
        best_T, best_inl = T, est.inliers
        for _ in range(self.config.rounds):
            S = view_symmetries(T, obs.T_cam_world, self.symmetries, self.continuous)
            obs_x, P_x = expand_per_view(obs, model_points, S)
            res = run_stage3(obs_x, P_x, T, cfg)
            if not res.success or not np.all(np.isfinite(res.T_world_obj)):
                break
            T = res.T_world_obj
            S = view_symmetries(T, obs.T_cam_world, self.symmetries, self.continuous)
            obs_x, P_x = expand_per_view(obs, model_points, S)
            inl = _diagonal_blocks(gate_observations(obs_x, P_x, T, cfg.tau1_px), V, N)
            if inl.sum() > best_inl.sum():
                best_T, best_inl = T, inl
        timings = dict(est.timings_ms)
        timings["symmetric_fusion"] = 1e3 * (time.perf_counter() - t0)
        if best_T is est.T_world_obj:
            return PoseEstimate(est.success, est.T_world_obj, est.inliers, est.points_3d,
                                est.reprojection_rmse_px, timings, est.message)
        S = view_symmetries(best_T, obs.T_cam_world, self.symmetries, self.continuous)
        X = np.einsum("vij,nj->vni", (best_T @ S)[:, :3, :3], model_points) \
            + (best_T @ S)[:, None, :3, 3]  # (V, N, 3) world points of each view's labels
        x_cam = np.einsum("vij,vnj->vni", obs.T_cam_world[:, :3, :3], X) \
            + obs.T_cam_world[:, None, :3, 3]
        uv = np.einsum("vij,vnj->vni", obs.K, x_cam)
        uv = uv[..., :2] / uv[..., 2:]
        err = np.linalg.norm(uv - obs.keypoints, axis=-1)
        rmse = float(np.sqrt(np.mean(err[best_inl] ** 2))) if best_inl.any() else float("nan")
        return PoseEstimate(True, best_T, best_inl, est.points_3d, rmse, timings, "")


FUSION_MODES = ("auto", "true", "false")


def fusion_enabled(mode: str | bool, symmetric: bool, trained_with_sat: bool) -> bool:
    """Whether to fuse with per-view SAT labels: ``auto`` = the object is symmetric and the
    checkpoint was trained with SAT labels; ``true`` = the object is symmetric; ``false``."""
    m = str(mode).lower()
    if m not in FUSION_MODES:
        raise ValueError(f"symmetric_fusion: expected one of {FUSION_MODES}, got {mode!r}")
    if m == "false" or not symmetric:
        return False
    return m == "true" or bool(trained_with_sat)


def fusion_group(obj, n_continuous: int = 360) -> tuple[np.ndarray, list]:
    """``(symmetries, continuous)`` of an ObjectModel, exactly as the SAT labels use them."""
    from dkpmv.data.crops import sat_group

    return sat_group(obj.symmetries_discrete, obj.symmetries_continuous, n_continuous)
