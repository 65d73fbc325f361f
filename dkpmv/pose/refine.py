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
from dkpmv.pose.stage1 import reprojection_errors
from dkpmv.pose.types import MultiViewKeypoints, SolverConfig

__all__ = ["RefineResult", "so3_exp", "so3_left_jacobian", "refine_pose", "gate_observations"]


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
    """(V, N) usable observations whose reprojection error at T_world_obj is below tau_px."""
    X = model_points @ T_world_obj[:3, :3].T + T_world_obj[:3, 3]
    e = reprojection_errors(obs.K, obs.T_cam_world, X, obs.keypoints, obs.usable())
    return e < tau_px


class _Problem:
    """Residuals and Jacobian of the reprojection cost, sharing work between the two."""

    def __init__(self, obs, model_points, observations, R0):
        v, n = np.nonzero(observations)
        self.R0 = R0
        self.P = model_points[n]  # (L, 3)
        self.Rv = obs.T_cam_world[v, :3, :3]  # (L, 3, 3)
        self.tv = obs.T_cam_world[v, :3, 3]  # (L, 3)
        Kv = obs.K[v]
        self.fx, self.fy = Kv[:, 0, 0], Kv[:, 1, 1]
        self.s, self.cx, self.cy = Kv[:, 0, 1], Kv[:, 0, 2], Kv[:, 1, 2]
        self.x = obs.keypoints[v, n]  # (L, 2)
        self.sw = np.sqrt(obs.weight_array()[v, n])  # (L,)
        self._key = None

    def _eval(self, params):
        key = params.tobytes()
        if key == self._key:
            return
        self._key = key
        omega, t = params[:3], params[3:]
        R = so3_exp(omega) @ self.R0
        q = self.P @ R.T  # rotated model points (L, 3)
        xc = np.einsum("lij,lj->li", self.Rv, q + t) + self.tv
        z = np.where(np.abs(xc[:, 2]) > 1e-9, xc[:, 2], 1e-9)
        a, b = xc[:, 0] / z, xc[:, 1] / z
        u = self.fx * a + self.s * b + self.cx
        w = self.fy * b + self.cy
        res = np.empty((len(u), 2))
        res[:, 0] = self.sw * (u - self.x[:, 0])
        res[:, 1] = self.sw * (w - self.x[:, 1])
        self._res = res.reshape(-1)
        # d pi / d xc (L, 2, 3), then through R_v: A = J_pi R_v.
        Jpi = np.zeros((len(u), 2, 3))
        Jpi[:, 0, 0] = self.fx / z
        Jpi[:, 0, 1] = self.s / z
        Jpi[:, 0, 2] = -(self.fx * a + self.s * b) / z
        Jpi[:, 1, 1] = self.fy / z
        Jpi[:, 1, 2] = -self.fy * b / z
        A = np.einsum("lij,ljk->lik", Jpi, self.Rv) * self.sw[:, None, None]
        J = np.empty((len(u), 2, 6))
        J[:, :, 3:] = A
        J[:, :, :3] = -np.cross(A, q[:, None, :]) @ so3_left_jacobian(omega)
        self._jac = J.reshape(-1, 6)

    def residuals(self, params):
        self._eval(params)
        return self._res

    def jacobian(self, params):
        self._eval(params)
        return self._jac


def refine_pose(
    obs: MultiViewKeypoints,
    model_points: np.ndarray,
    T_init: np.ndarray,
    config: SolverConfig,
    observations: np.ndarray | None = None,
) -> RefineResult:
    """Refine T_init (4, 4) on ``observations`` (V, N) bool (default: gated at T_init).

    The gate keeps usable observations within ``config.refine_tau_px`` (default 2 tau1)
    of the initial pose's reprojection. Needs >= 3 observations (6 residuals); otherwise
    T_init is returned with ``success=False``.
    """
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
        ftol=1e-10, xtol=1e-10, gtol=1e-10,
    )
    if not np.all(np.isfinite(sol.x)):
        return RefineResult(T_init, observations, int(sol.nfev), False, "non-finite solution")
    T = np.eye(4)
    T[:3, :3] = so3_exp(sol.x[:3]) @ T_init[:3, :3]
    T[:3, 3] = sol.x[3:]
    return RefineResult(T, observations, int(sol.nfev), True, str(sol.message))
