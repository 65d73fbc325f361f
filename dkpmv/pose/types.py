"""Inputs, configuration and result of the multi-view pose solver."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dkpmv.geometry.transforms import check_rigid_transforms

__all__ = [
    "MultiViewKeypoints",
    "SolverConfig",
    "PoseEstimate",
    "check_model_points",
    "LOSSES",
    "PAIR_SCORES",
    "REFINE_METHODS",
    "LOSS_ON",
    "SAMPSON",
]

LOSSES = ("linear", "huber", "soft_l1", "cauchy")
# Tolerance of the T_cam_world rigidity check (max |R R^T - I| and |last row - 0 0 0 1|):
# loose enough for extrinsics stored with ~6 decimals, tight enough for any real scale
# or shear (a 1e-4 scale error is 0.1 px at the image border).
RIGID_ATOL = 1e-4
PAIR_SCORES = ("paper", "paper_inliers", "msac")
REFINE_METHODS = ("lm", "scipy")
LOSS_ON = ("coordinate", "norm")
SAMPSON = ("distance", "squared")


def _require(cfg, names: tuple[str, ...], ok, expected: str, show=str) -> None:
    """Raise ``ValueError("<Class>.<name>: expected <expected>, got <value>")`` for the first
    field in ``names`` whose value fails ``ok``."""
    for name in names:
        value = getattr(cfg, name)
        if not ok(value):
            raise ValueError(f"{type(cfg).__name__}.{name}: expected {expected}, "
                             f"got {show(value)}")


def _finite_array(value, name: str, shape: tuple, dtype=np.float64) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"{name}: expected a real numeric array, got dtype {arr.dtype}")
    arr = arr.astype(dtype, copy=False)
    if arr.shape != shape:
        dims = ", ".join(str(s) for s in shape)
        raise ValueError(f"{name}: expected shape ({dims}), got {arr.shape}")
    return arr


def check_model_points(
    model_points: np.ndarray, num_points: int, num_views: int | None = None
) -> np.ndarray:
    """Return model_points as float64 (N, 3) — or, when ``num_views`` is given, (N, 3) or
    per-view (V, N, 3) — raising ValueError on a bad shape or value."""
    P = np.asarray(model_points)
    if P.dtype.kind not in "fiu":
        raise ValueError(f"model_points: expected a real numeric array, got dtype {P.dtype}")
    P = P.astype(np.float64, copy=False)
    if num_views is None and P.shape != (num_points, 3):
        raise ValueError(f"model_points: expected shape ({num_points}, 3), got {P.shape}")
    if num_views is not None and P.shape not in ((num_points, 3), (num_views, num_points, 3)):
        raise ValueError(
            f"model_points: expected shape ({num_points}, 3) or ({num_views}, {num_points}, 3),"
            f" got {P.shape}"
        )
    if not np.all(np.isfinite(P)):
        raise ValueError("model_points: expected finite values")
    return P


@dataclass(frozen=True)
class MultiViewKeypoints:
    """2D keypoints of one object instance in V calibrated views.

    Attributes:
        keypoints: (V, N, 2) float pixels (OpenCV, pixel centres at integers); NaN/inf
            entries are treated as not visible.
        visible: (V, N) bool, predicted visibility / ROI bit.
        K: (V, 3, 3) intrinsics.
        T_cam_world: (V, 4, 4) world -> camera extrinsics (mm); each must be rigid
            (orthonormal rotation block with det +1, last row 0 0 0 1, within
            ``RIGID_ATOL``), else ValueError naming the view.
        weights: optional (V, N) per-keypoint confidences in [0, 1] (finite, >= 0); they
            weight the triangulation and the refinement.
    """

    keypoints: np.ndarray
    visible: np.ndarray
    K: np.ndarray
    T_cam_world: np.ndarray
    weights: np.ndarray | None = None

    def __post_init__(self) -> None:
        kp = np.asarray(self.keypoints)
        if kp.ndim != 3 or kp.shape[2] != 2:
            raise ValueError(f"keypoints: expected shape (V, N, 2), got {kp.shape}")
        V, N = kp.shape[:2]
        if V < 1 or N < 1:
            raise ValueError(f"keypoints: expected V >= 1 and N >= 1, got shape {kp.shape}")
        kp = _finite_array(kp, "keypoints", (V, N, 2))
        vis = np.asarray(self.visible)
        if vis.dtype != np.bool_:
            raise ValueError(f"visible: expected a bool array of shape ({V}, {N}), got {vis.dtype}")
        if vis.shape != (V, N):
            raise ValueError(f"visible: expected shape ({V}, {N}), got {vis.shape}")
        K = _finite_array(self.K, "K", (V, 3, 3))
        T = _finite_array(self.T_cam_world, "T_cam_world", (V, 4, 4))
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(T))):
            raise ValueError("K, T_cam_world: expected finite values")
        check_rigid_transforms(T, "T_cam_world", atol=RIGID_ATOL, index_name="view")
        if np.any(K[:, 0, 0] <= 0) or np.any(K[:, 1, 1] <= 0):
            raise ValueError("K: expected positive focal lengths K[:, 0, 0] and K[:, 1, 1]")
        w = self.weights
        if w is not None:
            w = _finite_array(w, "weights", (V, N))
            if not np.all(np.isfinite(w)) or np.any(w < 0):
                raise ValueError("weights: expected finite values >= 0")
        object.__setattr__(self, "keypoints", kp)
        object.__setattr__(self, "visible", vis)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "T_cam_world", T)
        object.__setattr__(self, "weights", w)

    @property
    def num_views(self) -> int:
        return self.keypoints.shape[0]

    @property
    def num_points(self) -> int:
        return self.keypoints.shape[1]

    def usable(self) -> np.ndarray:
        """(V, N) bool: visible, finite, and (when weighted) of positive weight (a fresh
        copy; computed once per instance)."""
        ok = self.__dict__.get("_usable")
        if ok is None:
            ok = self.visible & np.isfinite(self.keypoints[..., 0]) & np.isfinite(
                self.keypoints[..., 1])
            if self.weights is not None:
                ok &= self.weights > 0
            object.__setattr__(self, "_usable", ok)
        return ok.copy()

    def weight_array(self) -> np.ndarray:
        """(V, N) weights, ones when none were given."""
        if self.weights is None:
            return np.ones(self.visible.shape)
        return self.weights


@dataclass
class SolverConfig:
    """Configuration of the three-stage solver (:func:`dkpmv.pose.estimate_pose`).

    Attributes:
        tau1_px: stage-1 (point, view) inlier threshold on the reprojection error, px.
        pair_score: stage-1 view-pair score: "paper" (the paper's Eq. 22: inliers /
            (1 + sum of the reprojection errors over all (point, view) pairs)),
            "paper_inliers" (inliers / (1 + summed inlier error), the earlier reading) or
            "msac" (sum over observations of max(0, 1 - e²/tau1²), the default: it
            measures better, docs/benchmarks.md).
        pair_score_own_views: also score a pair on its own two views (the paper's rule);
            by default, with >= 3 views, only the other views judge a pair's points.
        max_view_pairs: pairs evaluated when V > 8 (sampled); with V <= 8 every pair is.
        stage1_score_points: points (seen in >= 2 views, drawn at random) on which the
            pairs are scored; the winning pair's inlier mask uses every point.
        stage1_complete_views: a point the winning pair cannot reconstruct is taken from
            its own best pair when that many views (0: off) agree; stage 2 rejects the
            bad ones.
        stage1_refits: re-gating/re-triangulation rounds after the first multi-view DLT.
        tau2_mm: stage-2 inlier threshold on the 3D alignment residual, mm.
        stage2_batch: 3-point hypotheses drawn and scored per batch.
        stage2_max_hypotheses: cap on the hypotheses drawn in total.
        stage2_confidence: RANSAC confidence for the adaptive stop (checked per batch).
        stage2_refits: weighted-Umeyama refits on the inliers (re-gating between them).
        refine: run stage 3 (nonlinear reprojection refinement); False is "w/o NO".
        refine_tau_px: gate for the (point, view) pairs entering stage 3, applied to the
            reprojection error at the stage-2 pose; None uses 2 * tau1_px.
        refine_rounds: refinement rounds; rounds after the first re-gate at tau1_px
            around the previous round's pose.
        refine_coarse_observations: with several rounds, the first one uses a random
            subset of at most this many gated observations (0: all).
        refine_coarse_steps: with several rounds, > 0 replaces the first round's
            ``least_squares`` by this many IRLS Gauss-Newton steps (same cost, cheaper).
        loss: robust loss of stage 3: "linear", "huber", "soft_l1" or "cauchy".
        f_scale_px: robust loss scale, px (without ``noise_adaptive``, or as the fallback
            when the noise scale cannot be estimated).
        max_nfev: cap on residual evaluations in stage 3 (per round).
        refine_step_tol_mm: the LM of stage 3 stops after a step that moves no model
            point by more than this (mm; the first of several rounds, which only prepares
            the re-gate, uses 10x it); 0 leaves only the cost criterion.
        refine_method: stage-3 optimiser: "lm" (vectorised IRLS Levenberg-Marquardt) or
            "scipy" (``scipy.optimize.least_squares``, trf; it needs
            ``loss_on="coordinate"``).
        loss_on: the robust loss acts on the residual "norm" ||e|| of each observation
            (the paper's sigma(||e||), the default: marginally better than per coordinate
            in docs/benchmarks.md) or on each residual "coordinate" (u and v separately;
            what ``refine_method="scipy"`` needs).
        noise_adaptive: estimate the noise scale sigma (px per coordinate) from the
            residuals at the current pose (robust truncated-moment estimate,
            :mod:`dkpmv.pose.noise`) and derive stage 3's gates (``gate_sigmas`` sigma) and
            loss scale (``f_scale_sigmas`` sigma) from it, re-estimated every round; False
            uses the fixed ``refine_tau_px`` / ``tau1_px`` / ``f_scale_px``. The estimate is
            reported as ``PoseEstimate.sigma_px``.
        gate_sigmas: stage-3 gate in units of the estimated sigma (the first of several
            rounds, around the stage-2 pose, uses ``first_gate_factor`` times that, as the
            fixed gates use 2 tau1 there).
        first_gate_factor: see ``gate_sigmas``.
        adaptive_floor: the noise-adaptive gates and loss scale never go below the fixed
            ones (the adaptation only loosens them).
        f_scale_sigmas: stage-3 robust loss scale in units of the estimated sigma.
        adaptive_loss_scale: with ``noise_adaptive``, whether the loss scale follows the
            noise (``f_scale_sigmas`` sigma) or stays ``f_scale_px`` while the gates adapt.
        per_view_noise: with ``noise_adaptive``, stage 3 weights each view by
            (sigma / sigma_v)², sigma_v the view's own noise scale after removing its best
            2D similarity (:func:`dkpmv.pose.refine.view_noise_weights`): network keypoints
            are not equally good in every crop, while a view misregistered as a whole (a
            per-view pose error) keeps its weight. The gates stay common.
        view_prior_count: pseudo-observations of the pooled scale in each view's estimate
            (>= 0; 0: each view's own estimate).
        tau2_sigmas: with ``noise_adaptive``, stage 2's gate is max(tau2_mm, tau2_sigmas
            sigma3), sigma3 the robust scale (mm per coordinate) of the best hypothesis'
            3D residuals.
        sigma_cut: rejection radius of the scale estimator, in sigmas.
        sigma_min_px, sigma_max_px: clip of the estimated sigma (px).
        sampson: form of the Sampson error where the solver uses one (the epipolar
            score of :func:`dkpmv.pose.symmetry.relabel_to_reference`, symmetric objects
            only): "distance" (px, MSAC with tau1) or "squared" (px², the paper's Eq. 11
            form, MSAC with tau1²).
        symmetry_pair_hypotheses: with symmetries given and a stage-2 pose that leaves a
            view unexplained (under every symmetry element, < 30 % of its keypoints score),
            stages 1-2 are also run from the 2nd..k-th best view pairs, until one explains
            every view; the best by the symmetric MSAC score is kept (1: best pair only).
        symmetry_relabel: if still no pose explains every view (possibly no two views
            share an element), also try stages 1-2 on the views relabelled to one
            reference view (:func:`dkpmv.pose.symmetry.relabel_to_reference`, nearest
            keypoints within tau2/2).
        seed: seed of all randomness (same input and seed -> same output).
    """

    tau1_px: float = 8.0
    pair_score: str = "msac"
    pair_score_own_views: bool = False
    max_view_pairs: int = 28
    stage1_score_points: int = 64
    stage1_refits: int = 0
    stage1_complete_views: int = 2
    tau2_mm: float = 4.0
    stage2_batch: int = 64
    stage2_max_hypotheses: int = 512
    stage2_confidence: float = 0.999
    stage2_refits: int = 1
    refine: bool = True
    refine_tau_px: float | None = None
    refine_rounds: int = 2
    refine_coarse_observations: int = 0
    refine_coarse_steps: int = 0
    loss: str = "huber"
    f_scale_px: float = 2.0
    max_nfev: int = 30
    refine_step_tol_mm: float = 1e-2
    symmetry_pair_hypotheses: int = 3
    symmetry_relabel: bool = True
    seed: int = 0
    refine_method: str = "lm"
    loss_on: str = "norm"
    noise_adaptive: bool = True
    gate_sigmas: float = 4.0
    f_scale_sigmas: float = 1.5
    sigma_cut: float = 3.0
    sigma_min_px: float = 0.5
    sigma_max_px: float = 20.0
    tau2_sigmas: float = 3.0
    first_gate_factor: float = 2.0
    adaptive_floor: bool = False
    adaptive_loss_scale: bool = True
    per_view_noise: bool = True
    view_prior_count: float = 16.0
    sampson: str = "distance"

    def __post_init__(self) -> None:
        _require(self, ("tau1_px", "tau2_mm", "f_scale_px", "stage2_confidence", "gate_sigmas",
                        "f_scale_sigmas", "sigma_cut", "sigma_min_px", "sigma_max_px",
                        "tau2_sigmas", "first_gate_factor"), lambda v: float(v) > 0, "> 0")
        _require(self, ("stage2_confidence",), lambda v: v < 1, "< 1")
        _require(self, ("max_view_pairs", "stage1_score_points", "stage2_batch",
                        "stage2_max_hypotheses", "max_nfev", "refine_rounds",
                        "symmetry_pair_hypotheses"), lambda v: int(v) >= 1, ">= 1")
        _require(self, ("stage1_refits", "stage2_refits", "refine_coarse_observations",
                        "stage1_complete_views", "refine_coarse_steps"),
                 lambda v: int(v) >= 0, ">= 0")
        _require(self, ("refine_tau_px",), lambda v: v is None or float(v) > 0, "> 0 or None")
        _require(self, ("view_prior_count", "refine_step_tol_mm"), lambda v: float(v) >= 0,
                 ">= 0")
        for name, allowed in (("loss", LOSSES), ("pair_score", PAIR_SCORES),
                              ("refine_method", REFINE_METHODS), ("loss_on", LOSS_ON),
                              ("sampson", SAMPSON)):
            _require(self, (name,), lambda v, a=allowed: v in a, f"one of {allowed}", repr)
        if self.sigma_max_px < self.sigma_min_px:
            raise ValueError(
                f"SolverConfig.sigma_max_px: expected >= sigma_min_px ({self.sigma_min_px}),"
                f" got {self.sigma_max_px}"
            )
        if self.refine_method == "scipy" and self.loss_on == "norm":
            raise ValueError(
                "SolverConfig.loss_on: 'norm' needs refine_method='lm' (scipy's least_squares"
                " applies its loss per residual coordinate)"
            )


@dataclass
class PoseEstimate:
    """Result of a pose solver.

    Attributes:
        success: whether a pose was found.
        T_world_obj: (4, 4) object -> world, mm; all NaN when ``success`` is False.
        inliers: (V, N) bool (point, view) observations consistent with the final pose
            (reprojection error below tau1).
        points_3d: (N, 3) stage-1 reconstructed keypoints, world mm, NaN where not
            reconstructed (all NaN for solvers without a reconstruction).
        reprojection_rmse_px: RMSE of the reprojection error over ``inliers``, px (NaN
            when there are none).
        timings_ms: wall time per stage, ms: {"stage1", "stage2", "stage3"}.
        message: why it failed (empty on success).
        view_symmetries: (V,) int, with symmetries given: each view's element (index into
            the symmetries) the final inliers refer to, -1 for unused views; None without.
        sigma_px: the observation noise scale estimated at the final pose, px per
            coordinate (robust to outliers; NaN when not estimated, e.g. without
            ``noise_adaptive`` or stage 3). ``inliers`` then use the gate
            ``gate_sigmas * sigma_px``.
        errors_px: (V, N) reprojection errors at the final pose, px, w.r.t. each view's
            model points (inf where the observation is unusable); a quality measure that,
            unlike ``inliers``, does not depend on the solver's own gates (the pipeline
            scores estimates with it). None for failures.
    """

    success: bool
    T_world_obj: np.ndarray
    inliers: np.ndarray
    points_3d: np.ndarray
    reprojection_rmse_px: float
    timings_ms: dict[str, float] = field(default_factory=dict)
    message: str = ""
    view_symmetries: np.ndarray | None = None
    sigma_px: float = float("nan")
    errors_px: np.ndarray | None = None

    @staticmethod
    def failure(num_views: int, num_points: int, message: str, timings_ms=None) -> PoseEstimate:
        """A failed estimate with NaN pose and no inliers."""
        timings = {"stage1": 0.0, "stage2": 0.0, "stage3": 0.0}
        timings.update(timings_ms or {})
        return PoseEstimate(
            success=False,
            T_world_obj=np.full((4, 4), np.nan),
            inliers=np.zeros((num_views, num_points), dtype=bool),
            points_3d=np.full((num_points, 3), np.nan),
            reprojection_rmse_px=float("nan"),
            timings_ms=timings,
            message=message,
        )
