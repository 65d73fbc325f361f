"""Stage 3: robust nonlinear refinement of the multi-view reprojection error.

Minimises ``sum_l rho(w_l || pi(K_v, T_cam_world[v] T_world_obj P_n) - x_l ||^2)`` over
the (point, view) observations l = (n, v) with ``scipy.optimize.least_squares`` and an
analytic Jacobian. The pose is parametrised as R = exp([omega]) R0 (omega in radians,
world frame) and t (mm); the exact derivative uses the SO(3) left Jacobian.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from dkpmv.geometry.epipolar import skew
from dkpmv.pose.symmetry import model_point_errors
from dkpmv.pose.types import MultiViewKeypoints, SolverConfig, check_model_points

__all__ = [
    "RefineResult",
    "so3_exp",
    "so3_left_jacobian",
    "gate_observations",
    "refine_pose",
    "gauss_newton_steps",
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
    """

    T_world_obj: np.ndarray
    observations: np.ndarray
    nfev: int
    success: bool
    message: str = ""


def so3_exp(omega: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation (3, 3) of the axis-angle vector omega (3,), radians."""
    theta = float(np.linalg.norm(omega))
    W = skew(omega)
    if theta < 1e-8:
        return np.eye(3) + W + 0.5 * W @ W
    return np.eye(3) + (np.sin(theta) / theta) * W + ((1 - np.cos(theta)) / theta**2) * (W @ W)


def so3_left_jacobian(omega: np.ndarray) -> np.ndarray:
    """Left Jacobian J_l(omega) (3, 3): d(exp(omega) q)/d omega = -[exp(omega) q]_x J_l."""
    theta = float(np.linalg.norm(omega))
    W = skew(omega)
    if theta < 1e-6:
        return np.eye(3) + 0.5 * W + (W @ W) / 6.0
    return (
        np.eye(3)
        + ((1 - np.cos(theta)) / theta**2) * W
        + ((theta - np.sin(theta)) / theta**3) * (W @ W)
    )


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

    def __init__(self, obs, model_points, observations, R0):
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
        self.sw = np.sqrt(obs.weight_array()[self.v, self.n])  # (L,)
        self.V = Rc.shape[0]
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
        J[:, 0, :3] = np.cross(du, self.q) @ nJl
        J[:, 1, :3] = np.cross(dv, self.q) @ nJl
        return J.reshape(-1, 6)


def refine_pose(
    obs: MultiViewKeypoints,
    model_points: np.ndarray,
    T_init: np.ndarray,
    config: SolverConfig,
    observations: np.ndarray | None = None,
    tol: float = 1e-8,
) -> RefineResult:
    """Refine T_init (4, 4) on ``observations`` (V, N) bool (default: gated at T_init).

    ``model_points``: (N, 3), or (V, N, 3) per-view model points (view v's keypoints are
    the projections of ``model_points[v]``, as with per-view symmetry elements).

    The gate keeps usable observations within ``config.refine_tau_px`` (default 2 tau1)
    of the initial pose's reprojection. Needs >= 3 observations (6 residuals); otherwise
    T_init is returned with ``success=False``. ``tol`` is the optimiser's ftol/xtol/gtol.
    """
    model_points = check_model_points(model_points, obs.num_points, obs.num_views)
    if observations is None:
        tau = config.refine_tau_px if config.refine_tau_px is not None else 2 * config.tau1_px
        observations = gate_observations(obs, model_points, T_init, tau)
    observations = observations & obs.usable()
    if observations.sum() < 3:
        msg = "fewer than 3 observations to refine on"
        return RefineResult(T_init, observations, 0, False, msg)
    prob = _Problem(obs, model_points, observations, T_init[:3, :3])
    x0 = np.concatenate([np.zeros(3), T_init[:3, 3]])
    sol = least_squares(
        prob.residuals, x0, jac=prob.jacobian, method="trf", loss=config.loss,
        f_scale=config.f_scale_px, max_nfev=config.max_nfev, x_scale="jac",
        ftol=tol, xtol=tol, gtol=tol,
    )
    if not np.all(np.isfinite(sol.x)):
        return RefineResult(T_init, observations, int(sol.nfev), False, "non-finite solution")
    T = np.eye(4)
    T[:3, :3] = so3_exp(sol.x[:3]) @ T_init[:3, :3]
    T[:3, 3] = sol.x[3:]
    return RefineResult(T, observations, int(sol.nfev), True, str(sol.message))


def _irls_weights(r: np.ndarray, loss: str, f: float) -> np.ndarray:
    """IRLS weights rho'(z), z = (r / f)^2, of scipy's robust losses, per residual."""
    z = (r / f) ** 2
    if loss == "huber":
        return np.where(z <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(z, 1.0)))
    if loss == "soft_l1":
        return 1.0 / np.sqrt(1.0 + z)
    if loss == "cauchy":
        return 1.0 / (1.0 + z)
    return np.ones_like(z)


def gauss_newton_steps(
    obs: MultiViewKeypoints,
    model_points: np.ndarray,
    T_init: np.ndarray,
    observations: np.ndarray,
    config: SolverConfig,
    steps: int,
) -> np.ndarray:
    """A few damped IRLS Gauss-Newton steps of the stage-3 cost (coarse round), (4, 4).

    Uses the same residuals and analytic Jacobian as :func:`refine_pose`; a step that
    does not lower the robust cost is rejected and the iteration stops.
    """
    observations = observations & obs.usable()
    if observations.sum() < 3 or steps < 1:
        return T_init
    prob = _Problem(obs, model_points, observations, T_init[:3, :3])
    f = config.f_scale_px

    def cost(r):
        z = (r / f) ** 2
        if config.loss == "huber":
            rho = np.where(z <= 1, z, 2 * np.sqrt(z) - 1)
        elif config.loss == "soft_l1":
            rho = 2 * (np.sqrt(1 + z) - 1)
        elif config.loss == "cauchy":
            rho = np.log1p(z)
        else:
            rho = z
        return float(rho.sum())

    x = np.concatenate([np.zeros(3), T_init[:3, 3]])
    r = prob.residuals(x).copy()
    c = cost(r)
    for _ in range(steps):
        J = prob.jacobian(x)
        w = _irls_weights(r, config.loss, f)
        JW = J * w[:, None]
        H = JW.T @ J + 1e-9 * np.eye(6)
        try:
            dx = -np.linalg.solve(H, JW.T @ r)
        except np.linalg.LinAlgError:
            break
        x_new = x + dx
        r_new = prob.residuals(x_new).copy()
        c_new = cost(r_new)
        if not np.isfinite(c_new) or c_new >= c:
            break
        x, r, c = x_new, r_new, c_new
    T = np.eye(4)
    T[:3, :3] = so3_exp(x[:3]) @ T_init[:3, :3]
    T[:3, 3] = x[3:]
    return T


def run_stage3(
    obs: MultiViewKeypoints, model_points: np.ndarray, T_init: np.ndarray, config: SolverConfig
) -> RefineResult:
    """Stage 3 as the solvers run it: ``config.refine_rounds`` rounds of :func:`refine_pose`.

    Round 1 gates the observations at ``refine_tau_px`` (default 2 tau1) around T_init
    (with more than one round: a coarse round on a random subset of at most
    ``refine_coarse_observations`` of them, by ``refine_coarse_steps`` IRLS Gauss-Newton
    steps, or by a loose ``least_squares`` when that is 0); each later round re-gates at
    tau1 around the previous round's pose and runs ``least_squares`` on all observations
    within it, so those the coarse pose could not yet tell apart are decided by the
    better one.
    """
    model_points = check_model_points(model_points, obs.num_points, obs.num_views)
    tau = config.refine_tau_px if config.refine_tau_px is not None else 2 * config.tau1_px
    gate = gate_observations(obs, model_points, T_init, tau)
    coarse = config.refine_coarse_observations
    if config.refine_rounds > 1 and coarse and gate.sum() > coarse:
        # The first round only has to bring the pose close enough for the tau1 re-gate:
        # a random subset of the gated observations does that at a fraction of the cost.
        rng = np.random.default_rng(config.seed)
        keep = rng.choice(int(gate.sum()), size=coarse, replace=False)
        sub = np.zeros(gate.size, dtype=bool)
        sub[np.flatnonzero(gate.reshape(-1))[keep]] = True
        gate = sub.reshape(gate.shape)
    if config.refine_rounds > 1 and config.refine_coarse_steps > 0:
        # The coarse round only prepares the re-gate: a few IRLS Gauss-Newton steps.
        T1 = gauss_newton_steps(obs, model_points, T_init, gate, config,
                                config.refine_coarse_steps)
        res = RefineResult(T1, gate, config.refine_coarse_steps, True, "coarse IRLS")
    else:
        # A coarse first round (before a re-gate) needs no tight convergence.
        first_tol = 1e-5 if config.refine_rounds > 1 else 1e-8
        res = refine_pose(obs, model_points, T_init, config, observations=gate, tol=first_tol)
    for _ in range(config.refine_rounds - 1):
        if not res.success:
            break
        gate = gate_observations(obs, model_points, res.T_world_obj, config.tau1_px)
        nxt = refine_pose(obs, model_points, res.T_world_obj, config, observations=gate)
        if not nxt.success:
            break
        res = RefineResult(nxt.T_world_obj, nxt.observations, res.nfev + nxt.nfev, True,
                           nxt.message)
    return res
