"""The DKPMV three-stage multi-view pose solver and its baselines (NumPy/SciPy only).

>>> from dkpmv.pose import MultiViewKeypoints, SolverConfig, estimate_pose
>>> est = estimate_pose(MultiViewKeypoints(kp, vis, K, T_cam_world), model_points)

For SAT-canonical keypoints of a symmetric object (each view labelled with its own
symmetry element) pass the group: ``estimate_pose(obs, model_points,
symmetries=obj.symmetry_transforms())`` (every solver's ``estimate`` takes it too).

Baselines (``min3p``, ``pnp_fusion``) import PoseLib / OpenCV lazily; pick any solver by
name or config with :func:`make_solver`.
"""

from dkpmv.pose.baselines import (
    BaselineUnavailable,
    Min3PConfig,
    Min3PSolver,
    PnPFusionConfig,
    PnPFusionSolver,
)
from dkpmv.pose.factory import SOLVER_NAMES, make_solver
from dkpmv.pose.refine import RefineResult, refine_pose
from dkpmv.pose.solver import DKPMVSolver, Solver, estimate_pose
from dkpmv.pose.types import MultiViewKeypoints, PoseEstimate, SolverConfig

__all__ = [
    "MultiViewKeypoints",
    "SolverConfig",
    "PoseEstimate",
    "estimate_pose",
    "Solver",
    "DKPMVSolver",
    "refine_pose",
    "RefineResult",
    "Min3PConfig",
    "Min3PSolver",
    "PnPFusionConfig",
    "PnPFusionSolver",
    "BaselineUnavailable",
    "make_solver",
    "SOLVER_NAMES",
]
