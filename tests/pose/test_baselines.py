
import numpy as np
import pytest
from shipped_solvers import SHIPPED_SOLVERS, compose_solver, shipped_solver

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
from dkpmv.pose.factory import SOLVERS
from dkpmv.pose.simulation import SimulationConfig, simulate_case


@pytest.fixture(scope="module")
def case():
    return simulate_case(SimulationConfig(num_views=4, num_points=96, outlier_ratio=0.2),
                         np.random.default_rng(0))


@pytest.mark.parametrize("name", SHIPPED_SOLVERS)
def test_every_solver_recovers_the_pose(name, case):
    if name.startswith("min3p"):
        pytest.importorskip("poselib")
    if name.startswith("pnp"):
        pytest.importorskip("cv2")
    solver = shipped_solver(name)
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


@pytest.mark.parametrize("name", SHIPPED_SOLVERS)
def test_hydra_solver_configs_instantiate(name, case):
    if name.startswith("min3p"):
        pytest.importorskip("poselib")
    if name.startswith("pnp"):
        pytest.importorskip("cv2")
    node = compose_solver(name)
    assert node.name in SOLVER_NAMES  # a yaml selects a registered solver by name
    solver = shipped_solver(name)
    assert isinstance(solver, SOLVERS[node.name].solver)
    expected_refine = name != "dkpmv_no_refine" if name.startswith("dkpmv") \
        else name.endswith("_refine")
    assert solver.config.refine == expected_refine
    if name in SOLVER_NAMES:  # the base yamls are the dataclass defaults
        assert solver.config == SOLVERS[name].config()
    if name == "dkpmv_fast":
        assert solver.config == SolverConfig(refine_rounds=1)


def test_solver_yaml_overrides_are_typed():
    assert shipped_solver("dkpmv", ["solver.config.tau1_px=6.5"]).config.tau1_px == 6.5
    with pytest.raises(Exception, match="tau1"):
        compose_solver("dkpmv", ["solver.config.tau1=6.5"])


def test_make_solver_from_a_name_and_overrides():
    assert make_solver("dkpmv", refine=False).config == SolverConfig(refine=False)
    assert make_solver("dkpmv", {"tau1_px": 5.0}, refine=False).config.tau1_px == 5.0
    with pytest.raises(ValueError, match=r"solver 'dkpmv' config: unknown key\(s\) \['tau1'\]"):
        make_solver("dkpmv", tau1=5.0)
    pytest.importorskip("poselib")
    solver = make_solver("min3p", {"refine": True, "stage3": {"loss": "cauchy"}})
    assert solver.config.refine and solver.config.stage3 == SolverConfig(loss="cauchy")


def test_min3p_variants_and_their_refinement_option(case):
    pytest.importorskip("poselib")
    with pytest.raises(ValueError, match="refinement"):
        Min3PConfig(refinement="bundle")
    for refinement in ("lo", "none"):
        est = make_solver(Min3PConfig(refinement=refinement)).estimate(case.obs, case.model_points)
        assert est.success, est.message
        assert rotation_angle_deg(est.T_world_obj[:3, :3], case.T_world_obj[:3, :3]) < 3
        assert np.linalg.norm(est.T_world_obj[:3, 3] - case.T_world_obj[:3, 3]) < 3
    assert shipped_solver("min3p_plain").config.refinement == "none"
    assert shipped_solver("min3p_plain_refine").config.refine


def test_plain_gp3p_ransac_is_exact_without_noise():
    poselib = pytest.importorskip("poselib")
    from dkpmv.pose.baselines import gp3p_ransac

    c = simulate_case(SimulationConfig(num_views=3, num_points=40, noise_px=0.0,
                                       outlier_ratio=0.3), np.random.default_rng(4))
    T, n_inl = gp3p_ransac(poselib, c.obs, c.model_points, Min3PConfig(min_iterations=200),
                           np.random.default_rng(0))
    assert n_inl >= c.true_inliers.sum()
    np.testing.assert_allclose(T, c.T_world_obj, atol=1e-6)
