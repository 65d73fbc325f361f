import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.geometry.transforms import make_transform, random_rotation, transform_points
from dkpmv.geometry.umeyama import umeyama


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(3, 40))
def test_noise_free_umeyama_is_exact(seed, M):
    rng = np.random.default_rng(seed)
    T = make_transform(random_rotation(rng), rng.uniform(-500, 500, 3))
    src = rng.uniform(-30, 30, (M, 3))
    dst = transform_points(T, src)
    np.testing.assert_allclose(umeyama(src, dst), T, atol=1e-8)
    np.testing.assert_allclose(umeyama(src, dst, rng.uniform(0.1, 2.0, M)), T, atol=1e-8)


def test_batched_samples_and_weights():
    rng = np.random.default_rng(0)
    Ts = make_transform(random_rotation(rng, 100), rng.normal(0, 100, (100, 3)))
    src = rng.normal(0, 20, (100, 3, 3))
    dst = np.einsum("hij,hmj->hmi", Ts[:, :3, :3], src) + Ts[:, None, :3, 3]
    out = umeyama(src, dst)
    assert out.shape == (100, 4, 4)
    np.testing.assert_allclose(out, Ts, atol=1e-8)
    assert np.allclose(np.linalg.det(out[:, :3, :3]), 1.0)
    # A zero weight removes an outlier exactly.
    src1 = rng.normal(0, 20, (10, 3))
    dst1 = transform_points(Ts[0], src1)
    dst1[3] += 50.0
    w = np.ones(10)
    w[3] = 0.0
    np.testing.assert_allclose(umeyama(src1, dst1, w), Ts[0], atol=1e-8)


def test_reflection_is_never_returned():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(8, 3))
    dst = src * np.array([1.0, 1.0, -1.0])  # a mirror image: best proper rotation only
    T = umeyama(src, dst)
    assert np.isclose(np.linalg.det(T[:3, :3]), 1.0)


def test_shape_errors():
    with pytest.raises(ValueError, match="src"):
        umeyama(np.zeros((4, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="dst"):
        umeyama(np.zeros((4, 3)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="weights"):
        umeyama(np.zeros((4, 3)), np.zeros((4, 3)), np.ones(3))
