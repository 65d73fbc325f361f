import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.geometry.transforms import make_transform, random_rotation
from dkpmv.geometry.umeyama import umeyama
from dkpmv.pose import SolverConfig
from dkpmv.pose.stage2 import align_points, align_triplets


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 5.0))
def test_triplet_alignment_is_the_least_squares_one(seed, noise):
    rng = np.random.default_rng(seed)
    src = rng.normal(0, 20, (200, 3, 3))
    R = random_rotation(rng, 200)
    dst = src @ np.swapaxes(R, 1, 2) + rng.uniform(-500, 500, (200, 1, 3))
    dst += rng.normal(0, noise, dst.shape)
    np.testing.assert_allclose(align_triplets(src, dst), umeyama(src, dst), atol=1e-8)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.5, 6.0))
def test_adaptive_gate_follows_the_reconstruction_error(seed, noise):
    rng = np.random.default_rng(seed)
    P = rng.normal(0, 20, (150, 3))
    T = make_transform(random_rotation(rng), rng.uniform(-100, 100, 3))
    X = P @ T[:3, :3].T + T[:3, 3] + rng.normal(0, noise, P.shape)
    out = rng.random(150) < 0.3
    X[out] += rng.uniform(-60, 60, (out.sum(), 3))
    res = align_points(P, X, np.ones(150), SolverConfig(), rng)
    assert not res.message
    assert 0.7 * noise < res.sigma_mm < 1.4 * noise + 0.5
    assert res.tau2_mm >= SolverConfig().tau2_mm
    assert res.inliers[~out].mean() > 0.85  # 3 sigma3 keeps 97 % of Maxwell inliers
    fixed = align_points(P, X, np.ones(150), SolverConfig(noise_adaptive=False), rng)
    assert fixed.tau2_mm == SolverConfig().tau2_mm and np.isnan(fixed.sigma_mm)
