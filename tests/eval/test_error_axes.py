"""Rotation error by principal axis (dkpmv.eval.error_axes): property tests."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dkpmv.eval.error_axes import (
    AxisErrors,
    _summary,
    format_axis_table,
    principal_axes,
    rotation_error_components,
)

seeds = st.integers(0, 2**31 - 1)


def _pose(rng) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform(-300, 300, 3)
    return T


@given(seeds)
@settings(max_examples=25, deadline=None)
def test_principal_axes_of_a_rotated_box(seed):
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=rng).as_matrix()
    local = rng.uniform(-1, 1, (4000, 3)) * [30.0, 12.0, 4.0]
    extent, axes = principal_axes(local @ R.T + rng.uniform(-50, 50, 3))
    np.testing.assert_allclose(extent, np.array([30.0, 12.0, 4.0]) / np.sqrt(3), rtol=0.05)
    np.testing.assert_allclose(np.abs(np.sum(axes * R, axis=0)), 1.0, atol=1e-2)
    assert np.all(np.diff(extent) < 0)


@given(seeds, st.floats(0.5, 40.0), st.integers(0, 2))
@settings(max_examples=40, deadline=None)
def test_an_error_about_one_axis_lands_on_that_axis(seed, angle_deg, k):
    """T_est = T_gt · exp(angle · a_k): the whole error is about axis k; a change of
    world frame and a symmetric ground truth change nothing."""
    rng = np.random.default_rng(seed)
    axes = Rotation.random(random_state=rng).as_matrix()
    T_gt = _pose(rng)
    D = np.eye(4)
    D[:3, :3] = Rotation.from_rotvec(np.radians(angle_deg) * axes[:, k]).as_matrix()
    T_est = T_gt @ D
    comp = rotation_error_components(T_est[None], T_gt[None], axes)[0]
    expected = np.zeros(3)
    expected[k] = angle_deg
    np.testing.assert_allclose(comp, expected, atol=1e-6)
    W = _pose(rng)
    np.testing.assert_allclose(rotation_error_components((W @ T_est)[None], (W @ T_gt)[None],
                                                         axes)[0], expected, atol=1e-6)
    # Ground truth given as an equivalent pose under a 6-fold symmetry about axis 2: the
    # element nearest to the estimate is used, so the error is unchanged.
    S = np.tile(np.eye(4), (6, 1, 1))
    S[:, :3, :3] = Rotation.from_rotvec(np.radians(60.0 * np.arange(6))[:, None]
                                        * axes[:, 2]).as_matrix()
    if angle_deg < 29.0 or k != 2:
        shifted = T_gt @ S[2]  # same object pose, another labelling
        got = rotation_error_components(T_est[None], shifted[None], axes, S)[0]
        np.testing.assert_allclose(got, expected, atol=1e-6)


def test_bad_arguments_and_the_summary_table():
    with pytest.raises(ValueError, match="points"):
        principal_axes(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="axes"):
        rotation_error_components(np.eye(4)[None], np.eye(4)[None], np.eye(2))
    with pytest.raises(ValueError, match="T_est and T_gt"):
        rotation_error_components(np.tile(np.eye(4), (2, 1, 1)), np.eye(4)[None], np.eye(3))
    assert rotation_error_components(np.zeros((0, 4, 4)), np.zeros((0, 4, 4)),
                                     np.eye(3)).shape == (0, 3)
    comp = np.array([[12.0, 1.0, 0.5], [2.0, 11.0, 1.0], [1.0, 1.0, 1.0], [20.0, 1.0, 1.0]])
    rot = np.linalg.norm(comp, axis=1)
    row = _summary("part", np.array([9.0, 4.0, 3.0]),
                   AxisErrors(comp, rot, np.array([1.0, 6.0, 0.5, 0.5])))
    assert row.count == 4 and row.rotation_miss == 75.0 and row.translation_miss == 25.0
    np.testing.assert_allclose(row.dominant_axis, [200 / 3, 100 / 3, 0.0])
    np.testing.assert_allclose(row.median_components_deg, [7.0, 1.0, 1.0])
    table = format_axis_table([row], "t")
    assert "| part | 9.0 / 4.0 / 3.0 | 4 | 75.0 | 25.0 | 7.0 / 1.0 / 1.0 | 67 / 33 / 0 |" in table
    assert row.as_dict()["extent_mm"] == [9.0, 4.0, 3.0]
