import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.geometry.transforms import make_transform, random_rotation
from dkpmv.objects.symmetry import (
    canonical_pose,
    continuous_rotation,
    dedupe_transforms,
    discrete_from_bop,
    discrete_to_bop,
    enumerate_symmetries,
    rotation_symmetries,
)

_FLIP_X = make_transform(np.diag([1.0, -1.0, -1.0]), np.zeros(3))


def _dihedral(n):
    rot = rotation_symmetries(n)
    return list(rot[1:]) + list(rot @ _FLIP_X)


def _closed(G):
    """Every product of two elements is (numerically) an element of G."""
    prod = np.einsum("aij,bjk->abik", G, G).reshape(-1, 1, 4, 4)
    return bool((np.abs(prod - G[None]).max(axis=(2, 3)) < 1e-9).any(axis=1).all())


def _random_poses(rng, b):
    return make_transform(random_rotation(rng, b), rng.uniform(-300, 300, (b, 3)))


def test_enumerate_discrete_group():
    G = enumerate_symmetries(_dihedral(6))
    assert G.shape == (12, 4, 4)
    np.testing.assert_array_equal(G[0], np.eye(4))
    assert _closed(G)
    # Identity or duplicates passed in are removed.
    G2 = enumerate_symmetries([np.eye(4)] + _dihedral(6) + _dihedral(6)[:3])
    assert G2.shape == (12, 4, 4)


def test_enumerate_continuous_follows_bop():
    sym = {"axis": [0, 0, 1], "offset": [1.0, 2.0, 0.0]}
    G = enumerate_symmetries([_FLIP_X], [sym], n_continuous=8)
    assert G.shape == (16, 4, 4)
    np.testing.assert_array_equal(G[0], np.eye(4))
    # Rotations about an axis through `offset` fix the offset point: t = -R·offset + offset.
    C = continuous_rotation(sym, np.array([0.3, 2.0]))
    off = np.array([1.0, 2.0, 0.0, 1.0])
    np.testing.assert_allclose(C @ off, np.stack([off, off]), atol=1e-12)
    np.testing.assert_allclose(C[:, :3, 3], off[:3] - C[:, :3, :3] @ off[:3], atol=1e-12)


def test_bop_round_trip_and_dedupe():
    D = _dihedral(4)
    back = discrete_from_bop(discrete_to_bop(D))
    np.testing.assert_allclose(np.stack(back), np.stack(D))
    assert all(len(e) == 16 for e in discrete_to_bop(D))
    with pytest.raises(ValueError, match="16"):
        discrete_from_bop([[1.0] * 9])
    T = np.stack([np.eye(4), np.eye(4) + 1e-9, rotation_symmetries(2)[1]])
    assert dedupe_transforms(T).shape == (2, 4, 4)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([1, 2, 6, 14]), st.booleans())
def test_canonical_pose_is_invariant_and_minimal(seed, order, flip):
    rng = np.random.default_rng(seed)
    D = _dihedral(order) if flip else list(rotation_symmetries(order)[1:])
    G = enumerate_symmetries(D)
    T = _random_poses(rng, 16)
    k = rng.integers(0, len(G), 16)
    a = canonical_pose(T, G)
    b = canonical_pose(T @ G[k], G)
    np.testing.assert_allclose(a.T_canon, b.T_canon, atol=1e-9)
    np.testing.assert_allclose(a.T_canon, T @ a.S, atol=1e-9)
    # S* maximises trace(R·R_S) over the group (i.e. minimises ||R·R_S − I||_F).
    err = np.linalg.norm(T[:, None, :3, :3] @ G[None, :, :3, :3] - np.eye(3), axis=(2, 3))
    best = np.linalg.norm(a.T_canon[:, :3, :3] - np.eye(3), axis=(1, 2))
    np.testing.assert_allclose(best, err.min(axis=1), atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_continuous_closed_form(seed, flip):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    sym = {"axis": list(axis), "offset": list(rng.uniform(-5, 5, 3))}
    # A flip about an axis perpendicular to the symmetry axis, through the offset.
    u = np.cross(axis, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    F = continuous_rotation({"axis": list(u), "offset": sym["offset"]}, np.array(np.pi))
    D = enumerate_symmetries([F] if flip else [])
    T = _random_poses(rng, 8)
    a = canonical_pose(T, D, continuous=[sym])
    # An equivalent pose: T @ C(phi) @ D_k for any angle phi and discrete element.
    k = rng.integers(0, len(D), 8)
    S = continuous_rotation(sym, rng.uniform(-np.pi, np.pi, 8)) @ D[k]
    b = canonical_pose(T @ S, D, continuous=[sym])
    np.testing.assert_allclose(a.T_canon, b.T_canon, atol=1e-8)
    # Closed form beats (or ties) a fine discretisation of the group.
    fine = canonical_pose(T, enumerate_symmetries(list(D[1:]), [sym], n_continuous=3600))
    tr_closed = np.trace(a.T_canon[:, :3, :3], axis1=1, axis2=2)
    tr_fine = np.trace(fine.T_canon[:, :3, :3], axis1=1, axis2=2)
    assert np.all(tr_closed >= tr_fine - 1e-12)
    np.testing.assert_allclose(tr_closed, tr_fine, atol=1e-5)
    assert np.abs(a.T_canon[:, :3, :3] - fine.T_canon[:, :3, :3]).max() < 5e-3


def test_canonical_pose_single_and_shape_errors():
    G = enumerate_symmetries(_dihedral(2))
    T = _random_poses(np.random.default_rng(3), 1)[0]
    out = canonical_pose(T, G)
    assert out.T_canon.shape == (4, 4) and out.S.shape == (4, 4)
    # Identity group leaves poses unchanged.
    np.testing.assert_allclose(canonical_pose(T, np.eye(4)[None]).T_canon, T)
    with pytest.raises(ValueError, match="T_cam_obj"):
        canonical_pose(np.eye(3), G)
    with pytest.raises(ValueError, match="symmetries"):
        canonical_pose(T, np.eye(4))
    with pytest.raises(ValueError, match="continuous"):
        canonical_pose(T, G, continuous=[{"axis": [0, 0, 0]}])


def test_object_canonical_pose_uses_its_group():
    from dkpmv.objects import get_object

    rng = np.random.default_rng(5)
    T = _random_poses(rng, 10)
    for name in ("gear", "zigzag"):
        obj = get_object(name)
        G = obj.symmetry_transforms()
        k = rng.integers(0, len(G), 10)
        a, b = obj.canonical_pose(T), obj.canonical_pose(T @ G[k])
        np.testing.assert_allclose(a.T_canon, b.T_canon, atol=1e-9)
        if name == "zigzag":  # no symmetry: the pose is kept
            np.testing.assert_allclose(a.T_canon, T)


def test_object_canonical_pose_continuous_axis_with_and_without_a_flip():
    """A pose turned about an object's continuous symmetry axis has the same canonical pose
    (exact, closed form), also combined with a discrete flip; an asymmetric object keeps its
    pose exactly."""
    import trimesh

    from dkpmv.geometry.transforms import rotation_from_axis_angle
    from dkpmv.objects.catalog import ObjectModel

    rng = np.random.default_rng(3)
    axis = np.array([0.0, 0.0, 1.0])
    cont = [{"axis": axis.tolist(), "offset": [0.0, 0.0, 2.0]}]
    flip = make_transform(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, 4.0]))
    T = make_transform(random_rotation(rng, 5), rng.uniform(-50, 50, (5, 3)))
    box = trimesh.creation.box()
    for discrete in ([], [flip]):
        obj = ObjectModel("part", "Part", 1, box, discrete, cont)
        base = obj.canonical_pose(T).T_canon
        for angle in (0.3, 2.0, -1.1):
            R = rotation_from_axis_angle(angle * axis)
            C = make_transform(R, cont[0]["offset"] - R @ cont[0]["offset"])
            moved = T @ C @ (flip if discrete else np.eye(4))
            np.testing.assert_allclose(obj.canonical_pose(moved).T_canon, base, atol=1e-8)
    plain = ObjectModel("part", "Part", 1, box)
    np.testing.assert_array_equal(plain.canonical_pose(T).T_canon, T)


def test_every_continuous_discretisation_defaults_to_the_one_constant():
    """The steps per continuous axis are written once (CONTINUOUS_STEPS): the metric group,
    SAT labels of crops, the oracle and training all default to it (they had drifted to
    36 in one place and 360 in others)."""
    import dataclasses
    import inspect

    from dkpmv.data.crops import CropConfig
    from dkpmv.eval.protocol import EvalObject
    from dkpmv.objects.catalog import ObjectModel
    from dkpmv.objects.symmetry import CONTINUOUS_STEPS
    from dkpmv.oracle import OracleConfig
    from dkpmv.training.config import DataConfig

    def default(fn, name):
        return inspect.signature(fn).parameters[name].default

    assert default(enumerate_symmetries, "n_continuous") == CONTINUOUS_STEPS
    assert default(ObjectModel.symmetry_transforms, "n_continuous") == CONTINUOUS_STEPS
    assert default(ObjectModel.canonical_pose, "n_continuous") == CONTINUOUS_STEPS
    assert default(EvalObject.from_object_model, "n_continuous") == CONTINUOUS_STEPS
    for cls in (CropConfig, OracleConfig, DataConfig):
        field = {f.name: f for f in dataclasses.fields(cls)}["n_continuous"]
        assert field.default == CONTINUOUS_STEPS, cls.__name__
