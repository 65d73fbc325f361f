from pathlib import Path

import numpy as np
import pytest

from dkpmv.geometry.transforms import rotation_angle_deg
from dkpmv.pose import (
    SOLVER_NAMES,
    DKPMVSolver,
    Min3PConfig,
    PnPFusionConfig,
    Solver,
    SolverConfig,
    make_solver,
)
from dkpmv.pose.simulation import SimulationConfig, simulate_case

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.fixture(scope="module")
def case():
    return simulate_case(SimulationConfig(num_views=4, num_points=96, outlier_ratio=0.2),
                         np.random.default_rng(0))


@pytest.mark.parametrize("name", SOLVER_NAMES)
def test_every_solver_recovers_the_pose(name, case):
    if name.startswith("min3p"):
        pytest.importorskip("poselib")
    if name.startswith("pnp"):
        pytest.importorskip("cv2")
    solver = make_solver(name)
    assert isinstance(solver, Solver)
    est = solver.estimate(case.obs, case.model_points)
    assert est.success, est.message
    assert rotation_angle_deg(est.T_world_obj[:3, :3], case.T_world_obj[:3, :3]) < 1.5
    assert np.linalg.norm(est.T_world_obj[:3, 3] - case.T_world_obj[:3, 3]) < 1.5
    assert est.inliers.shape == case.obs.visible.shape
    assert set(est.timings_ms) == {"stage1", "stage2", "stage3"}


def test_baselines_fail_cleanly(case):
    pytest.importorskip("poselib")
    pytest.importorskip("cv2")
    o = case.obs
    vis = np.zeros_like(o.visible)
    vis[0, :2] = True
    bad = type(o)(o.keypoints, vis, o.K, o.T_cam_world)
    for name in ("min3p", "pnp_fusion"):
        est = make_solver(name).estimate(bad, case.model_points)
        assert not est.success and est.message


def test_make_solver_inputs():
    assert isinstance(make_solver(SolverConfig(refine=False)), DKPMVSolver)
    s = DKPMVSolver()
    assert make_solver(s) is s
    with pytest.raises(ValueError, match="solver"):
        make_solver("gp3p")
    with pytest.raises(ValueError, match="solver"):
        make_solver(3)
    pytest.importorskip("cv2")
    with pytest.raises(ValueError, match="method"):
        make_solver(PnPFusionConfig(method="SOLVEPNP_NOPE"))
    pytest.importorskip("poselib")
    assert make_solver(Min3PConfig(refine=True)).config.refine


@pytest.mark.parametrize("name", SOLVER_NAMES)
def test_hydra_solver_configs_instantiate(name, case):
    pytest.importorskip("hydra")
    if name.startswith("min3p"):
        pytest.importorskip("poselib")
    if name.startswith("pnp"):
        pytest.importorskip("cv2")
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    with initialize_config_dir(config_dir=str(CONFIGS / "solver"), version_base="1.3"):
        cfg = compose(config_name=name)
    solver = instantiate(cfg)
    assert isinstance(solver, Solver)
    expected_refine = name in ("dkpmv", "dkpmv_fast") or (
        name.endswith("_refine") and "no_refine" not in name
    )
    assert solver.config.refine == expected_refine
    if name == "dkpmv":
        assert solver.config == SolverConfig()  # the YAML mirrors the dataclass defaults
    if name in ("dkpmv_fast", "dkpmv_no_refine"):
        assert solver.config == make_solver(name).config  # YAML and factory agree


def test_min3p_variants_and_their_refinement_option(case):
    pytest.importorskip("poselib")
    with pytest.raises(ValueError, match="refinement"):
        Min3PConfig(refinement="bundle")
    for refinement in ("lo", "none"):
        est = make_solver(Min3PConfig(refinement=refinement)).estimate(case.obs, case.model_points)
        assert est.success, est.message
        assert rotation_angle_deg(est.T_world_obj[:3, :3], case.T_world_obj[:3, :3]) < 3
        assert np.linalg.norm(est.T_world_obj[:3, 3] - case.T_world_obj[:3, 3]) < 3
    assert make_solver("min3p_plain").config.refinement == "none"
    assert make_solver("min3p_plain_refine").config.refine


def test_plain_gp3p_ransac_is_exact_without_noise():
    poselib = pytest.importorskip("poselib")
    from dkpmv.pose.baselines import gp3p_ransac

    c = simulate_case(SimulationConfig(num_views=3, num_points=40, noise_px=0.0,
                                       outlier_ratio=0.3), np.random.default_rng(4))
    T, n_inl = gp3p_ransac(poselib, c.obs, c.model_points, Min3PConfig(min_iterations=200),
                           np.random.default_rng(0))
    assert n_inl >= c.true_inliers.sum()
    np.testing.assert_allclose(T, c.T_world_obj, atol=1e-6)
