import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.geometry.transforms import check_rigid_transforms, make_transform, random_rotation


def _rigid(rng, n):
    return make_transform(random_rotation(rng, n), rng.uniform(-500, 500, (n, 3)))


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_rigid_transforms_pass_and_come_back_as_float64(seed):
    T = _rigid(np.random.default_rng(seed), 5)
    out = check_rigid_transforms(T.astype(np.float32).astype(np.float64), "T")
    assert out.dtype == np.float64 and out.shape == (5, 4, 4)


@pytest.mark.parametrize("kind, match", [
    ("scale", "not orthonormal"),
    ("shear", "not orthonormal"),
    ("reflection", "det"),
    ("last_row", "last row"),
    ("nan", "finite"),
])
def test_non_rigid_transform_names_the_index(kind, match):
    T = _rigid(np.random.default_rng(0), 4)
    bad = T[2]
    if kind == "scale":
        bad[:3, :3] *= 1.01
    elif kind == "shear":
        bad[:3, :3] = bad[:3, :3] @ np.array([[1, 0.05, 0], [0, 1, 0], [0, 0, 1]])
    elif kind == "reflection":
        bad[:3, 0] *= -1
    elif kind == "last_row":
        bad[3] = [0, 0, 0.1, 1]
    else:
        bad[0, 3] = np.nan
    with pytest.raises(ValueError, match=rf"T_cam_world\[view=2\].*{match}"):
        check_rigid_transforms(T, "T_cam_world", index_name="view")


def test_bad_shape_raises():
    with pytest.raises(ValueError, match="T: expected shape"):
        check_rigid_transforms(np.eye(3))
