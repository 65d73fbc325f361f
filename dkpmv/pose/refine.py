"""Stage 3: robust nonlinear refinement of the multi-view reprojection error.

Minimises the robust reprojection cost over the (point, view) observations l = (n, v),
with residual ``r_l = sqrt(w_l) (pi(K_v, T_cam_world[v] T_world_obj P_n) - x_l)`` (px):

* ``loss_on="coordinate"``: ``sum_l sum_{c in u,v} f² rho(r_lc² / f²)`` (scipy's convention);
* ``loss_on="norm"``: ``sum_l f² rho(||r_l||² / f²)``, the paper's sigma(||e||).

Solvers: a vectorised Levenberg-Marquardt with IRLS weights ``rho'`` (6 parameters,
analytic Jacobian, one 6x6 solve per iteration; the default) or
``scipy.optimize.least_squares`` (``refine_method="scipy"``, coordinate loss only); both
reach the same optimum. The pose is parametrised as R = exp([omega]) R0 (omega in
radians, world frame) and t (mm); the exact derivative uses the SO(3) left Jacobian.

With ``noise_adaptive`` the gate and the loss scale f are multiples of the noise scale
sigma (px per coordinate) estimated from the residuals at the current pose
(:func:`dkpmv.pose.noise.residual_scale`), re-estimated every round.

Why this module projects by itself and not through
:func:`dkpmv.geometry.camera.project_world_points`: the analytic Jacobian reuses the
residual pass's intermediates (normalised coordinates and depth per observation), and the
depth is clamped away from zero so that an iterate moving a point behind a camera still
has a finite residual (the geometry routine returns NaN there, as matching and stage 1
want). Why it is over 500 lines: it is one stage (the residual problem, the robust losses,
the LM solver and the stage-3 driver with its gates) whose parts share the private
``_Problem`` and loss helpers; split, each part would import the others' privates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from dkpmv.geometry.transforms import cross_rows
from dkpmv.pose.noise import residual_scale, view_residual_scales
from dkpmv.pose.stage1 import projection_errors
from dkpmv.pose.symmetry import model_point_errors, model_point_projections
from dkpmv.pose.types import MultiViewKeypoints, SolverConfig, check_model_points

__all__ = [
    "RefineResult",
    "so3_exp",
    "so3_left_jacobian",
    "gate_observations",
    "refine_pose",
    "gauss_newton_steps",
    "levenberg_marquardt",
    "robust_cost",
    "noise_scale",
    "stage3_scales",
    "similarity_residuals",
    "view_noise_weights",
    "RoundSetup",
    "round_setup",
    "run_stage3",
]


@dataclass
class RefineResult:
    """Stage-3 output.

    Attributes:
        T_world_obj: (4, 4) refined pose (the initial one if refinement was impossible).
        observations: (V, N) bool, the observations that entered the cost.
        nfev: residual evaluations used.
        success: whether the optimiser ran and converged to a finite pose.
        message: the optimiser's or the gate's message.
        sigma_px: the noise scale (px per coordinate) the last gate and loss scale were
            derived from (NaN without ``noise_adaptive`` or when it could not be estimated).
        tau_px: the last gate, px (the final inlier threshold the solvers report with).
    """

    T_world_obj: np.ndarray
    observations: np.ndarray
    nfev: int
    success: bool
    message: str = ""
    sigma_px: float = float("nan")
    tau_px: float = float("nan")


def so3_exp(omega: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation (3, 3) of the axis-angle vector omega (3,), radians."""
    x, y, z = (float(v) for v in omega)
    th2 = x * x + y * y + z * z
    if th2 < 1e-16:
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        th = th2**0.5
        a, b = np.sin(th) / th, (1.0 - np.cos(th)) / th2
    # I + a W + b W², W = [omega]_x, written out.
    return np.array([
        [1.0 - b * (y * y + z * z), -a * z + b * x * y, a * y + b * x * z],
        [a * z + b * x * y, 1.0 - b * (x * x + z * z), -a * x + b * y * z],
        [-a * y + b * x * z, a * x + b * y * z, 1.0 - b * (x * x + y * y)],
    ])


def so3_left_jacobian(omega: np.ndarray) -> np.ndarray:
    """Left Jacobian J_l(omega) (3, 3): d(exp(omega) q)/d omega = -[exp(omega) q]_x J_l."""
    x, y, z = (float(v) for v in omega)
    th2 = x * x + y * y + z * z
    if th2 < 1e-12:
        a, b = 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0
    else:
        th = th2**0.5
        a, b = (1.0 - np.cos(th)) / th2, (th - np.sin(th)) / (th2 * th)
    # I + a W + b W².
    return np.array([
        [1.0 - b * (y * y + z * z), -a * z + b * x * y, a * y + b * x * z],
        [a * z + b * x * y, 1.0 - b * (x * x + z * z), -a * x + b * y * z],
        [-a * y + b * x * z, a * x + b * y * z, 1.0 - b * (x * x + y * y)],
    ])


def gate_observations(
    obs: MultiViewKeypoints, model_points: np.ndarray, T_world_obj: np.ndarray, tau_px: float
) -> np.ndarray:
    """(V, N) usable observations whose reprojection error at T_world_obj is below tau_px.

    ``model_points``: (N, 3), or (V, N, 3) per-view model points (symmetric objects).
    """
    model_points = check_model_points(model_points, obs.num_points, obs.num_views)
    return model_point_errors(obs, model_points, T_world_obj) < tau_px


class _Problem:
    """Residuals (2L,) and Jacobian (2L, 6) of the reprojection cost on L observations.

    With (N, 3) model points the cameras are applied to all N points in one GEMM and the
    observed (view, point) entries gathered; with per-view (V, N, 3) model points each
    observation's own point is rotated and mapped by its own camera. The Jacobian reuses
    the residual pass's intermediates (it only needs each observation's rotated point).
    """

    def __init__(self, obs, model_points, observations, R0, view_weights=None):
        self.v, self.n = np.nonzero(observations)
        self.R0 = R0
        self.per_view = model_points.ndim == 3
        self.P = model_points[self.v, self.n] if self.per_view else model_points
        Rc = obs.T_cam_world[:, :3, :3]
        self.A_all = Rc.reshape(-1, 3).T  # (3, 3V): stacked camera rotations, transposed
        self.t_all = obs.T_cam_world[:, :3, 3].reshape(-1)  # (3V,)
        self.Rv = Rc[self.v]  # (L, 3, 3)
        self.tv = obs.T_cam_world[self.v, :3, 3]  # (L, 3)
        Kv = obs.K[self.v]
        self.fx, self.fy = Kv[:, 0, 0], Kv[:, 1, 1]
        self.s, self.cx, self.cy = Kv[:, 0, 1], Kv[:, 0, 2], Kv[:, 1, 2]
        self.x = obs.keypoints[self.v, self.n]  # (L, 2)
        w = obs.weight_array()[self.v, self.n]
        if view_weights is not None:
            w = w * view_weights[self.v]
        self.sw = np.sqrt(w)  # (L,)
        self.V = Rc.shape[0]
        # How far a unit rotation step moves the farthest model point (mm per radian).
        self.radius_mm = float(np.sqrt((self.P * self.P).sum(axis=-1).max()))
        self._key = None
        self._C0 = self._C1 = self._R2 = None

    def _forward(self, params):
        key = params.tobytes()
        if key == self._key:
            return
        self._key = key
        omega, t = params[:3], params[3:]
        self.R = so3_exp(omega) @ self.R0
        q = self.P @ self.R.T  # (N, 3) or, per view, (L, 3) rotated model points
        if self.per_view:
            xc = np.einsum("lij,lj->li", self.Rv, q + t) + self.tv
            self.q = q
        else:
            xc = ((q + t) @ self.A_all + self.t_all).reshape(len(q), self.V, 3)[self.n, self.v]
            self.q = q[self.n]
        z = xc[:, 2]
        self.z = np.where(np.abs(z) > 1e-9, z, 1e-9)
        self.a, self.b = xc[:, 0] / self.z, xc[:, 1] / self.z
        u = self.fx * self.a + self.s * self.b + self.cx
        w = self.fy * self.b + self.cy
        res = np.empty((len(u), 2))
        res[:, 0] = self.sw * (u - self.x[:, 0])
        res[:, 1] = self.sw * (w - self.x[:, 1])
        self.res = res.reshape(-1)

    def residuals(self, params):
        self._forward(params)
        return self.res

    def jacobian(self, params):
        self._forward(params)
        if self._C0 is None:
            # Constant per observation: sqrt(w) (fx R_v[0] + s R_v[1]), sqrt(w) fy R_v[1].
            sw = self.sw[:, None]
            Rv = self.Rv
            self._C0 = sw * (self.fx[:, None] * Rv[:, 0] + self.s[:, None] * Rv[:, 1])
            self._C1 = sw * (self.fy[:, None] * Rv[:, 1])
            self._R2 = sw * Rv[:, 2]
        iz = (1.0 / self.z)[:, None]
        # Rows of d pi / d xc @ R_v (scaled by sqrt(w)): derivatives w.r.t. the world point.
        du = iz * (self._C0 - (self.fx * self.a + self.s * self.b)[:, None] * self._R2)
        dv = iz * (self._C1 - (self.fy * self.b)[:, None] * self._R2)
        J = np.empty((len(self.z), 2, 6))
        J[:, 0, 3:] = du
        J[:, 1, 3:] = dv
        # d(world point)/d omega = -[q]_x J_l: row g -> -(g x q) J_l (g^T [q]_x = (g x q)^T).
        nJl = -so3_left_jacobian(params[:3])
        J[:, 0, :3] = cross_rows(du, self.q) @ nJl
        J[:, 1, :3] = cross_rows(dv, self.q) @ nJl
        return J.reshape(-1, 6)


def _pose_from_params(x: np.ndarray, R0: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = so3_exp(x[:3]) @ R0
    T[:3, 3] = x[3:]
    return T


def _rho(z: np.ndarray, loss: str) -> np.ndarray:
    """scipy's robust losses rho(z), z = (r / f)²."""
    if loss == "huber":
        return np.where(z <= 1.0, z, 2.0 * np.sqrt(np.maximum(z, 1.0)) - 1.0)
    if loss == "soft_l1":
        return 2.0 * (np.sqrt(1.0 + z) - 1.0)
    if loss == "cauchy":
        return np.log1p(z)
    return z


def _squares(r: np.ndarray, loss_on: str) -> np.ndarray:
    """Squared residuals the loss acts on: per coordinate (2L,) or per observation (L,)."""
    if loss_on == "norm":
        r2 = r.reshape(-1, 2)
        return r2[:, 0] ** 2 + r2[:, 1] ** 2
    return r * r


def robust_cost(r: np.ndarray, loss: str, f: float, loss_on: str = "coordinate") -> float:
    """Robust cost of stacked residuals r (2L,) px: ``sum f² rho(s / f²)`` over the
    squared coordinates (``loss_on="coordinate"``) or squared norms (``"norm"``)."""
    return float(f * f * _rho(_squares(r, loss_on) / (f * f), loss).sum())


def _rho_derivatives(z: np.ndarray, loss: str) -> tuple[np.ndarray, np.ndarray]:
    """(rho'(z), rho''(z)) of scipy's robust losses, z = (r / f)²."""
    if loss == "huber":
        lin = z > 1.0
        zs = np.where(lin, z, 1.0)
        return np.where(lin, zs**-0.5, 1.0), np.where(lin, -0.5 * zs**-1.5, 0.0)
    if loss == "soft_l1":
        t = 1.0 / (1.0 + z)
        st = np.sqrt(t)
        return st, -0.5 * t * st
    if loss == "cauchy":
        t = 1.0 / (1.0 + z)
        return t, -t * t
    return np.ones_like(z), np.zeros_like(z)


def _normal_equations(
    J: np.ndarray, r: np.ndarray, loss: str, f: float, loss_on: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gradient g (6,) and two Hessians (6, 6) of the (halved) robust cost.

    ``H_irls = Jᵀ diag(rho') J`` is the reweighted (IRLS) one: for losses concave in z its
    step is a majorise-minimise step, a descent step however far from the optimum.
    ``H_newton`` keeps the second-order term of the loss along each residual,
    ``rho' + 2 rho'' z`` clipped at a small positive value (as scipy's ``least_squares``
    does, Triggs et al.), and converges like Newton near the optimum, where IRLS is only
    linear (e.g. Huber's down-weighted residuals get no curvature along themselves).
    """
    eps = 1e-10
    if loss_on == "norm":
        rr = r.reshape(-1, 2)
        s = rr[:, 0] ** 2 + rr[:, 1] ** 2
        d1, d2 = _rho_derivatives(s / (f * f), loss)
        Jl = J.reshape(-1, 2, 6)
        a = Jl[:, 0] * rr[:, :1] + Jl[:, 1] * rr[:, 1:]  # (L, 6) J_l^T r_l
        g = d1 @ a
        kappa = np.maximum(d1 + 2.0 * d2 * s / (f * f), eps)
        c = np.where(s > 0, (kappa - d1) / np.maximum(s, 1e-300), 0.0)
        H_irls = (J * np.repeat(d1, 2)[:, None]).T @ J
        return g, H_irls, H_irls + (a * c[:, None]).T @ a
    z = r * r / (f * f)
    d1, d2 = _rho_derivatives(z, loss)
    kappa = np.maximum(d1 + 2.0 * d2 * z, eps)
    return (d1 * r) @ J, (J * d1[:, None]).T @ J, (J * kappa[:, None]).T @ J


_DIAG = (np.arange(6), np.arange(6))


def _damped_solve(Hs: np.ndarray, g: np.ndarray, lam: float) -> np.ndarray | None:
    """Steps -(H_k + lam diag(H_k))^-1 g (K, 6) for stacked Hessians Hs (K, 6, 6), in one
    LAPACK call; None if one is singular."""
    A = Hs.copy()
    d = A[:, _DIAG[0], _DIAG[1]]
    A[:, _DIAG[0], _DIAG[1]] = d + lam * np.maximum(d, 1e-12 * max(float(d.max()), 1e-300)) + 1e-12
    try:
        return -np.linalg.solve(A, np.repeat(g[None, :, None], len(A), axis=0))[..., 0]
    except np.linalg.LinAlgError:
        return None


def levenberg_marquardt(
    prob: _Problem,
    x0: np.ndarray,
    loss: str,
    f_scale: float,
    loss_on: str = "coordinate",
    max_iter: int = 30,
    tol: float = 1e-8,
    step_tol_mm: float = 0.0,
) -> tuple[np.ndarray, int, str]:
    """Minimise the robust cost of ``prob`` from x0 (6,) by IRLS Levenberg-Marquardt.

    Each iteration weights the residuals by the loss derivatives at the current point
    (IRLS: gradient ``Jᵀ rho' r``, Hessian ``Jᵀ diag(rho' + 2 rho'' z) J`` with the
    curvature clipped positive, see :func:`_normal_equations`), solves the damped 6x6
    system ``(H + λ diag(H)) dx = -g`` and accepts the step only if the robust cost
    decreases (λ /= 10, else λ *= 10 and re-solve with the same Jacobian). Every accepted
    step lowers the cost, so the iteration converges to a stationary point of it, the one
    ``least_squares`` finds from the same start.

    Stops when the actual or the predicted (quadratic-model) cost decrease is below
    ``0.01 tol`` times the cost, when an accepted step moves no model point by more than
    ``step_tol_mm`` (bounded by ``|d omega| max|P| + |dt|``; 0 turns this off), or after
    ``max_iter`` residual evaluations. Both criteria are independent of the world frame's
    origin and of the parameters' units.

    Returns:
        ``(x, nfev, message)``.
    """
    x = np.asarray(x0, dtype=np.float64).copy()
    radius = prob.radius_mm
    r = prob.residuals(x).copy()
    c = robust_cost(r, loss, f_scale, loss_on)
    nfev, lam, msg = 1, 1e-4, "max iterations"
    if not np.isfinite(c):
        return x, nfev, "non-finite initial cost"
    while nfev < max_iter:
        J = prob.jacobian(x)
        g, H_irls, H_newton = _normal_equations(J, r, loss, f_scale, loss_on)
        if not (np.isfinite(H_newton.sum()) and np.isfinite(g.sum())):
            msg = "non-finite Jacobian"
            break
        accepted = converged = False
        Hs = np.stack([H_newton, H_irls])
        while nfev < max_iter:
            steps = _damped_solve(Hs, g, lam)
            if steps is None or not np.isfinite(steps.sum()):
                lam *= 10.0
                if lam > 1e8:
                    break
                continue
            dx, H = steps[0], H_newton
            if dx @ dx > 4.0 * (steps[1] @ steps[1]):
                # Far from the optimum (many residuals in the loss' flat part) the Newton
                # curvature vanishes and its step overshoots: take the IRLS step.
                dx, H = steps[1], H_irls
            # Reduction of the quadratic model; below 0.01 tol * cost the remaining
            # decrease is negligible: converged without another evaluation.
            pred = -(g @ dx) - 0.5 * (dx @ H @ dx)
            if pred <= 0.01 * tol * c:
                converged = True
                break
            x_new = x + dx
            r_new = prob.residuals(x_new).copy()
            nfev += 1
            c_new = robust_cost(r_new, loss, f_scale, loss_on)
            if np.isfinite(c_new) and c_new <= c:
                accepted = True
                break
            lam *= 10.0
            if lam > 1e8:
                break
        if converged:
            msg = "converged"
            break
        if not accepted:
            msg = "no further decrease"
            break
        drop = c - c_new
        x, r, c = x_new, r_new, c_new
        lam = max(lam / 10.0, 1e-12)
        moved = np.sqrt(dx[:3] @ dx[:3]) * radius + np.sqrt(dx[3:] @ dx[3:])
        if drop <= 0.01 * tol * c or moved <= step_tol_mm:
            msg = "converged"
            break
    return x, nfev, msg


def refine_pose(
    obs: MultiViewKeypoints,
    model_points: np.ndarray,
    T_init: np.ndarray,
    config: SolverConfig,
    observations: np.ndarray | None = None,
    tol: float = 1e-8,
    f_scale_px: float | None = None,
    view_weights: np.ndarray | None = None,
    step_tol_mm: float | None = None,
) -> RefineResult:
    """Refine T_init (4, 4) on ``observations`` (V, N) bool (default: gated at T_init).

    ``model_points``: (N, 3), or (V, N, 3) per-view model points (view v's keypoints are
    the projections of ``model_points[v]``, as with per-view symmetry elements).

    The default gate keeps usable observations within ``config.refine_tau_px`` (default
    2 tau1) of the initial pose's reprojection. Needs >= 3 observations (6 residuals);
    otherwise T_init is returned with ``success=False``. ``tol`` is the optimiser's
    tolerance (ftol/xtol/gtol for scipy) and ``step_tol_mm`` the LM's step tolerance
    (default ``config.refine_step_tol_mm``). ``f_scale_px`` overrides ``config.f_scale_px``
    (the noise-adaptive scale). ``view_weights`` (V,) >= 0 multiply each view's
    observation weights (the per-view noise model, :func:`round_setup`). The optimiser is
    ``config.refine_method`` ("lm": IRLS Levenberg-Marquardt, "scipy": ``least_squares``
    trf), the loss ``config.loss`` on ``config.loss_on`` ("coordinate" or "norm").
    """
    model_points = check_model_points(model_points, obs.num_points, obs.num_views)
    if observations is None:
        tau = config.refine_tau_px if config.refine_tau_px is not None else 2 * config.tau1_px
        observations = gate_observations(obs, model_points, T_init, tau)
    observations = observations & obs.usable()
    if observations.sum() < 3:
        msg = "fewer than 3 observations to refine on"
        return RefineResult(T_init, observations, 0, False, msg)
    f = float(config.f_scale_px if f_scale_px is None else f_scale_px)
    prob = _Problem(obs, model_points, observations, T_init[:3, :3], view_weights)
    x0 = np.concatenate([np.zeros(3), T_init[:3, 3]])
    if config.refine_method == "scipy":
        sol = least_squares(
            prob.residuals, x0, jac=prob.jacobian, method="trf", loss=config.loss,
            f_scale=f, max_nfev=config.max_nfev, x_scale="jac",
            ftol=tol, xtol=tol, gtol=tol,
        )
        x, nfev, msg = sol.x, int(sol.nfev), str(sol.message)
    else:
        step_tol = config.refine_step_tol_mm if step_tol_mm is None else step_tol_mm
        x, nfev, msg = levenberg_marquardt(prob, x0, config.loss, f, config.loss_on,
                                           config.max_nfev, tol, step_tol)
    if not np.all(np.isfinite(x)):
        return RefineResult(T_init, observations, nfev, False, "non-finite solution")
    return RefineResult(_pose_from_params(x, T_init[:3, :3]), observations, nfev, True, msg)


def gauss_newton_steps(
    obs: MultiViewKeypoints,
    model_points: np.ndarray,
    T_init: np.ndarray,
    observations: np.ndarray,
    config: SolverConfig,
    steps: int,
    f_scale_px: float | None = None,
    view_weights: np.ndarray | None = None,
) -> np.ndarray:
    """A few damped IRLS steps of the stage-3 cost (a coarse round), (4, 4).

    :func:`levenberg_marquardt` capped at ``steps`` + 1 residual evaluations; arguments
    as :func:`refine_pose`'s.
    """
    observations = observations & obs.usable()
    if observations.sum() < 3 or steps < 1:
        return T_init
    prob = _Problem(obs, model_points, observations, T_init[:3, :3], view_weights)
    f = float(config.f_scale_px if f_scale_px is None else f_scale_px)
    x0 = np.concatenate([np.zeros(3), T_init[:3, 3]])
    x, _, _ = levenberg_marquardt(prob, x0, config.loss, f, config.loss_on, steps + 1, 1e-8)
    return _pose_from_params(x, T_init[:3, :3])


def noise_scale(
    obs: MultiViewKeypoints, model_points: np.ndarray, T_world_obj: np.ndarray,
    config: SolverConfig, errors: np.ndarray | None = None,
) -> float:
    """Noise scale sigma (px per coordinate) of the usable observations' reprojection
    errors at T_world_obj (robust to outliers, :func:`~dkpmv.pose.noise.residual_scale`),
    clipped to [sigma_min_px, sigma_max_px]; NaN if too few observations."""
    e = model_point_errors(obs, model_points, T_world_obj) if errors is None else errors
    s = residual_scale(e, dof=2, cut=config.sigma_cut)
    if not np.isfinite(s):
        return float("nan")
    return float(np.clip(s, config.sigma_min_px, config.sigma_max_px))


def stage3_scales(config: SolverConfig, sigma_px: float, first: bool) -> tuple[float, float]:
    """(gate px, loss scale px) of a stage-3 round.

    Fixed values: first round ``refine_tau_px`` (default 2 tau1), later rounds tau1, loss
    scale ``f_scale_px``. With ``noise_adaptive`` and an estimate sigma_px: gate
    ``gate_sigmas`` sigma (first of several rounds: ``first_gate_factor`` times that), loss scale
    ``f_scale_sigmas`` sigma (``f_scale_px`` without ``adaptive_loss_scale``); with
    ``adaptive_floor`` neither goes below its fixed value.
    """
    if first:
        tau = config.refine_tau_px if config.refine_tau_px is not None else 2 * config.tau1_px
    else:
        tau = config.tau1_px
    f = config.f_scale_px
    if config.noise_adaptive and np.isfinite(sigma_px):
        factor = config.first_gate_factor if first and config.refine_rounds > 1 else 1.0
        gate = config.gate_sigmas * sigma_px * factor
        scale = config.f_scale_sigmas * sigma_px if config.adaptive_loss_scale else f
        if config.adaptive_floor:
            return max(gate, tau), max(scale, f)
        return gate, scale
    return tau, f


def similarity_residuals(
    obs: MultiViewKeypoints, model_points: np.ndarray, T_world_obj: np.ndarray,
    fit: np.ndarray, projections: np.ndarray | None = None,
) -> np.ndarray:
    """(V, N) residual norms (px) after each view's best 2D similarity of the projections.

    For every view the similarity (scale, rotation, translation in the image) that maps the
    projected model points at T_world_obj onto the observed keypoints is fitted by least
    squares on the observations ``fit`` (V, N) bool, and the residuals of all usable
    observations are taken after it; inf where unusable and in every view with fewer than
    3 fitted points. What is left is the keypoints' own noise, without the view's rigid
    misregistration. The fit is closed form, batched over views: with centred points x, y
    (as complex numbers, so the 2D similarity is one complex factor) y = c x,
    c = sum conj(x) y / sum |x|².
    ``projections``: the (V, N, 2)
    :func:`~dkpmv.pose.symmetry.model_point_projections` at T_world_obj, when
    the caller has them.
    """
    uv = (model_point_projections(obs, model_points, T_world_obj) if projections is None
          else projections)
    # Pixels as complex numbers u + iv: (V, N) views of the (V, N, 2) arrays, no copies.
    x = np.ascontiguousarray(uv, dtype=np.float64).view(np.complex128)[..., 0]
    y = np.ascontiguousarray(obs.keypoints, dtype=np.float64).view(np.complex128)[..., 0]
    use = obs.usable() & np.isfinite(x)
    m = fit & use
    cnt = m.sum(axis=1)
    n = np.maximum(cnt, 1)
    x = np.where(use, x, 0.0)
    y = np.where(use, y, 0.0)
    x = x - (np.where(m, x, 0.0).sum(axis=1) / n)[:, None]
    y = y - (np.where(m, y, 0.0).sum(axis=1) / n)[:, None]
    xm = np.where(m, x, 0.0)
    c = (xm.conj() * y).sum(axis=1) / np.maximum((xm.real**2 + xm.imag**2).sum(axis=1), 1e-12)
    r = np.abs(y - c[:, None] * x)
    r[~use | (cnt < 3)[:, None]] = np.inf
    return r


def view_noise_weights(
    obs: MultiViewKeypoints, model_points: np.ndarray, T_world_obj: np.ndarray,
    fit: np.ndarray, config: SolverConfig, projections: np.ndarray | None = None,
) -> np.ndarray | None:
    """(V,) per-view weights (sigma / sigma_v)² of stage 3's per-view noise model.

    sigma_v is view v's noise scale measured after its best 2D similarity
    (:func:`similarity_residuals` on the observations ``fit``, then
    :func:`~dkpmv.pose.noise.view_residual_scales` shrunk to the pooled scale sigma with
    ``config.view_prior_count`` pseudo-observations). A crop whose keypoints are noisier
    than the others' weighs less, one predicted more sharply weighs more; a view that is
    only misregistered as a whole (a per-view pose error, which averages out across views)
    keeps its weight. sigma_v / sigma is clipped to [1/4, 8]. None when no pooled scale
    can be estimated. ``projections`` as in :func:`similarity_residuals`.
    """
    r = similarity_residuals(obs, model_points, T_world_obj, fit, projections)
    ref = residual_scale(r, dof=2, cut=config.sigma_cut)
    if not (np.isfinite(ref) and ref > 0):
        return None
    sv = view_residual_scales(r, ref, cut=config.sigma_cut, prior_count=config.view_prior_count)
    return np.clip(sv / ref, 0.25, 8.0) ** -2


@dataclass
class RoundSetup:
    """What a stage-3 round refines on, measured at its start pose.

    Attributes:
        errors: (V, N) reprojection errors at the start pose, px (inf where unusable).
        sigma_px: the common noise scale there (NaN without ``noise_adaptive`` or when it
            cannot be estimated).
        tau_px: the round's gate, px (:func:`stage3_scales`).
        observations: (V, N) bool, the usable observations within the gate.
        view_weights: (V,) per-view weights (:func:`view_noise_weights`) or None.
        f_scale_px: the round's robust loss scale, px.
    """

    errors: np.ndarray
    sigma_px: float
    tau_px: float
    observations: np.ndarray
    view_weights: np.ndarray | None
    f_scale_px: float


def round_setup(
    obs: MultiViewKeypoints, model_points: np.ndarray, T_world_obj: np.ndarray,
    config: SolverConfig, first: bool,
) -> RoundSetup:
    """Gate, view weights and loss scale of a stage-3 round starting at T_world_obj (4, 4).

    One projection of the model points (N, 3) or per-view (V, N, 3) serves the errors, the
    noise scale (with ``noise_adaptive``) and, with ``per_view_noise`` and a finite
    scale, the per-view weights; the gates are the common ones either way.
    """
    uv = model_point_projections(obs, model_points, T_world_obj)
    e = projection_errors(uv, obs.keypoints, obs.usable())
    sigma = (noise_scale(obs, model_points, T_world_obj, config, e) if config.noise_adaptive
             else float("nan"))
    gate, f = stage3_scales(config, sigma, first)
    observations = e < gate
    weights = None
    if config.per_view_noise and config.noise_adaptive and np.isfinite(sigma):
        weights = view_noise_weights(obs, model_points, T_world_obj, observations, config, uv)
    return RoundSetup(e, sigma, gate, observations, weights, f)


def run_stage3(
    obs: MultiViewKeypoints, model_points: np.ndarray, T_init: np.ndarray, config: SolverConfig
) -> RefineResult:
    """Stage 3 as the solvers run it: ``config.refine_rounds`` rounds of :func:`refine_pose`.

    Round 1 gates the observations around T_init; each later round re-gates around the
    previous round's pose and refines on every observation within the gate, so those the
    first pose could not yet tell apart are decided by the better one. With
    ``noise_adaptive`` each round's gate and loss scale are ``gate_sigmas`` and
    ``f_scale_sigmas`` times the noise scale estimated at the round's start pose
    (:func:`round_setup`); otherwise the fixed ``refine_tau_px`` (default 2 tau1) /
    ``tau1_px`` gates and ``f_scale_px``.

    With more than one round and ``refine_coarse_observations`` > 0 the first round uses
    a random subset of at most that many gated observations, and with
    ``refine_coarse_steps`` > 0 it is capped at that many IRLS steps (it only has to
    prepare the re-gate).
    """
    model_points = check_model_points(model_points, obs.num_points, obs.num_views)
    setup = round_setup(obs, model_points, T_init, config, first=True)
    gate, f, vw = setup.observations, setup.f_scale_px, setup.view_weights
    coarse = config.refine_coarse_observations
    if config.refine_rounds > 1 and coarse and gate.sum() > coarse:
        # The first round only has to bring the pose close enough for the re-gate:
        # a random subset of the gated observations does that at a fraction of the cost.
        rng = np.random.default_rng(config.seed)
        keep = rng.choice(int(gate.sum()), size=coarse, replace=False)
        sub = np.zeros(gate.size, dtype=bool)
        sub[np.flatnonzero(gate.reshape(-1))[keep]] = True
        gate = sub.reshape(gate.shape)
    if config.refine_rounds > 1 and config.refine_coarse_steps > 0:
        T1 = gauss_newton_steps(obs, model_points, T_init, gate, config,
                                config.refine_coarse_steps, f_scale_px=f, view_weights=vw)
        res = RefineResult(T1, gate, config.refine_coarse_steps, True, "coarse IRLS")
    else:
        # A coarse first round (before a re-gate) needs no tight convergence.
        several = config.refine_rounds > 1
        res = refine_pose(obs, model_points, T_init, config, observations=gate,
                          tol=1e-5 if several else 1e-8, f_scale_px=f, view_weights=vw,
                          step_tol_mm=config.refine_step_tol_mm * (10.0 if several else 1.0))
    res.sigma_px, res.tau_px = setup.sigma_px, setup.tau_px
    for _ in range(config.refine_rounds - 1):
        if not res.success:
            break
        setup = round_setup(obs, model_points, res.T_world_obj, config, first=False)
        nxt = refine_pose(obs, model_points, res.T_world_obj, config,
                          observations=setup.observations, f_scale_px=setup.f_scale_px,
                          view_weights=setup.view_weights)
        if not nxt.success:
            break
        res = RefineResult(nxt.T_world_obj, nxt.observations, res.nfev + nxt.nfev, True,
                           nxt.message, setup.sigma_px, setup.tau_px)
    return res
