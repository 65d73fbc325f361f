"""Pose metrics against hand-computed cases, symmetric ones included."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.eval.metrics import (
    add_error,
    adds_error,
    pose_errors,
    recall_add,
    recall_rt,
    rotation_error_deg,
    rotation_translation_errors,
    symmetric_add_error,
    translation_error_mm,
)
from dkpmv.geometry.transforms import make_transform, random_rotation, rotation_from_axis_angle


def rot_z(deg):
    return rotation_from_axis_angle(np.array([0.0, 0.0, np.radians(deg)]))


def cube_points():
    g = np.array([-1.0, 1.0]) * 10.0
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)


def z_symmetries(n, offset=(0.0, 0.0, 0.0)):
    """n rotations about z through ``offset`` (BOP form t = -R o + o), identity first."""
    o = np.asarray(offset)
    Rs = rotation_from_axis_angle(np.outer(np.arange(n) * 2 * np.pi / n, [0, 0, 1]))
    return make_transform(Rs, o - np.einsum("mij,j->mi", Rs, o))


def test_hand_computed_rotation_translation():
    T_gt = make_transform(np.eye(3), np.array([0.0, 0.0, 500.0]))
    T_est = make_transform(rot_z(7.0), np.array([3.0, 4.0, 500.0]))
    assert rotation_error_deg(T_est, T_gt) == pytest.approx(7.0)
    assert translation_error_mm(T_est, T_gt) == pytest.approx(5.0)
    # (5 mm, 10 deg) is strict: exactly 5 mm is not correct, 4.99 mm is.
    assert not recall_rt(T_est, T_gt, 10.0, 5.0)
    T_est[0, 3] = 2.99
    assert recall_rt(T_est, T_gt, 10.0, 5.0)
    assert not recall_rt(T_est, T_gt, 3.0, 5.0)


def test_add_hand_computed():
    P = cube_points()
    T_gt = np.eye(4)
    T_est = make_transform(np.eye(3), np.array([0.0, 0.0, 2.0]))
    assert add_error(T_est, T_gt, P) == pytest.approx(2.0)
    # 90 deg about z: each corner (x, y) moves to (-y, x), |(x + y, y - x)| = sqrt(2 * 200).
    T_rot = make_transform(rot_z(90.0), np.zeros(3))
    assert add_error(T_rot, T_gt, P) == pytest.approx(20.0)
    # The cube maps onto itself: ADD-S is zero although ADD is not.
    assert adds_error(T_rot, T_gt, P) == pytest.approx(0.0, abs=1e-9)


def test_symmetric_pose_has_zero_symmetric_error_but_nonzero_plain_error():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(200, 3)) * 15.0
    S = z_symmetries(4, offset=(5.0, -3.0, 0.0))
    T_gt = make_transform(random_rotation(rng), np.array([10.0, -20.0, 600.0]))
    T_est = T_gt @ S[1]  # an equivalent pose
    rot, trans = rotation_translation_errors(T_est, T_gt, S)
    assert rot.shape == (4,)
    assert rot[1] == pytest.approx(0.0, abs=1e-5) and trans[1] == pytest.approx(0.0, abs=1e-9)
    assert rotation_error_deg(T_est, T_gt) == pytest.approx(90.0)
    assert translation_error_mm(T_est, T_gt) > 1.0  # the offset moves the origin
    assert rotation_error_deg(T_est, T_gt, S) == pytest.approx(0.0, abs=1e-5)
    assert translation_error_mm(T_est, T_gt, S) == pytest.approx(0.0, abs=1e-9)
    assert recall_rt(T_est, T_gt, 3.0, 2.0, S) and not recall_rt(T_est, T_gt, 3.0, 2.0)
    assert symmetric_add_error(T_est, T_gt, P, S) == pytest.approx(0.0, abs=1e-9)
    assert add_error(T_est, T_gt, P) > 10.0
    assert recall_add(T_est, T_gt, P, diameter=60.0, symmetries=S)
    assert not recall_add(T_est, T_gt, P, diameter=60.0, mode="add")


def test_joint_rt_criterion_per_symmetry():
    """Rotation close under one S and translation close under another must not pass."""
    S = z_symmetries(2, offset=(50.0, 0.0, 0.0))  # identity and 180 deg about x=50 axis
    T_gt = np.eye(4)
    # rotation equal to S[1]'s, translation equal to the identity's: each error is 0 for
    # one S, but no single S has both small.
    T_est = make_transform(S[1][:3, :3], np.zeros(3))
    assert rotation_error_deg(T_est, T_gt, S) == pytest.approx(0.0, abs=1e-5)
    assert translation_error_mm(T_est, T_gt, S) == pytest.approx(0.0)
    assert not recall_rt(T_est, T_gt, 10.0, 5.0, S)


def test_broadcasting_matrix_and_pose_errors():
    rng = np.random.default_rng(1)
    P = rng.normal(size=(100, 3)) * 20.0
    T_gt = make_transform(random_rotation(rng, 3), rng.normal(size=(3, 3)) * 100)
    T_est = T_gt[[2, 0]] @ make_transform(np.eye(3), np.array([0.0, 1.0, 0.0]))
    m = add_error(T_est[:, None], T_gt[None], P)
    assert m.shape == (2, 3)
    assert m[0, 2] == pytest.approx(1.0) and m[1, 0] == pytest.approx(1.0)
    e = pose_errors(T_est, T_gt[[2, 0]], P, diameter=80.0)
    np.testing.assert_allclose(e.translation_mm, 1.0)
    np.testing.assert_allclose(e.add_mm, 1.0)
    assert e.rt_5_10.all() and e.rt_2_3.all() and e.add_01d.all()
    with pytest.raises(ValueError, match="T_est and T_gt"):
        add_error(T_est, T_gt, P)
    with pytest.raises(ValueError, match="model_points"):
        add_error(T_est, T_est, P[:, :2])
    with pytest.raises(ValueError, match="symmetries"):
        rotation_error_deg(T_est, T_est, np.eye(3))


def test_symmetric_add_chunks_many_symmetries():
    rng = np.random.default_rng(2)
    P = rng.normal(size=(300, 3)) * 10.0
    S = z_symmetries(360)
    T_gt = make_transform(random_rotation(rng, 40), rng.normal(size=(40, 3)) * 50)
    T_est = T_gt @ S[rng.integers(0, 360, size=40)]
    err = symmetric_add_error(T_est, T_gt, P, S)
    assert err.shape == (40,)
    np.testing.assert_allclose(err, 0.0, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_property_adds_le_add_and_symmetric_le_plain(seed):
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(60, 3)) * 10.0
    S = z_symmetries(int(rng.integers(1, 7)))
    T_gt = make_transform(random_rotation(rng, 5), rng.normal(size=(5, 3)) * 30)
    T_est = make_transform(random_rotation(rng, 5), rng.normal(size=(5, 3)) * 30)
    add = add_error(T_est, T_gt, P)
    assert np.all(adds_error(T_est, T_gt, P) <= add + 1e-9)
    assert np.all(symmetric_add_error(T_est, T_gt, P, S) <= add + 1e-9)
    assert np.all(rotation_error_deg(T_est, T_gt, S) <= rotation_error_deg(T_est, T_gt) + 1e-9)


def test_symmetric_add_screening_is_exact_below_the_bound():
    rng = np.random.default_rng(5)
    P = rng.normal(size=(150, 3)) * 10.0
    S = z_symmetries(36)
    T_gt = make_transform(random_rotation(rng, 30), rng.normal(size=(30, 3)) * 5)
    T_est = T_gt @ make_transform(np.repeat(np.eye(3)[None], 30, 0), rng.normal(size=(30, 3)) * 4)
    exact = symmetric_add_error(T_est[:, None], T_gt[None], P, S)
    fast = symmetric_add_error(T_est[:, None], T_gt[None], P, S, max_error=6.0)
    below = exact < 6.0
    assert below.any() and (~below).any()
    np.testing.assert_allclose(fast[below], exact[below])
    assert np.all(fast[~below] >= 6.0) and np.all(fast <= exact + 1e-9)
