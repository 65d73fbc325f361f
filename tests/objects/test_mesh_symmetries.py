"""Declared symmetries map every procedural mesh onto itself; undeclared ones do not."""

import numpy as np
import pytest
import trimesh

from dkpmv.geometry.transforms import make_transform, rotation_from_axis_angle
from dkpmv.objects import OBJECT_NAMES, get_object
from dkpmv.objects.checks import point_surface_distance, symmetry_errors
from dkpmv.objects.symmetry import continuous_rotation, enumerate_symmetries

PAPER_SYMMETRIC = {"tube_fitting", "chrome_screw", "eye_bolt", "gear", "dsub_connector"}


def _rot(axis, deg):
    return make_transform(rotation_from_axis_angle(np.radians(deg) * np.asarray(axis, float)),
                          np.zeros(3))


def test_point_surface_distance_is_exact_on_a_box():
    box = trimesh.creation.box(extents=[2.0, 4.0, 6.0])
    p = np.random.default_rng(0).uniform(-5, 5, (400, 3))
    q = np.abs(p) - np.array([1.0, 2.0, 3.0])
    inside = (q <= 0).all(axis=1)
    ref = np.where(inside, -q.max(axis=1), np.linalg.norm(np.maximum(q, 0), axis=1))
    np.testing.assert_allclose(point_surface_distance(p, box.vertices, box.faces), ref,
                               atol=1e-12)


@pytest.mark.parametrize("name", list(OBJECT_NAMES))
def test_declared_symmetries_hold(name):
    obj = get_object(name)
    assert obj.symmetric == (name in PAPER_SYMMETRIC)
    G = obj.symmetry_transforms()
    errs = symmetry_errors(obj.mesh.vertices, obj.mesh.faces, G, n_points=150, seed=1)
    assert max(e.max_mm for e in errs) < 1e-4 * obj.diameter, [e.max_mm for e in errs]


@pytest.mark.parametrize("name", list(OBJECT_NAMES))
def test_undeclared_rotations_fail(name):
    """The check can fail: rotations outside the declared group move the surface."""
    obj = get_object(name)
    G = obj.symmetry_transforms()
    candidates = [_rot(a, d) for a in ([1, 0, 0], [0, 1, 0], [0, 0, 1]) for d in (90, 180)]
    candidates += [_rot([1, 1, 0], 180), _rot([0, 0, 1], 360.0 / (2 * len(G)))]

    def in_group(S):
        return (np.abs(G - S).max(axis=(1, 2)) < 1e-9).any()

    outside = np.stack([S for S in candidates if not in_group(S)])
    errs = symmetry_errors(obj.mesh.vertices, obj.mesh.faces, outside, n_points=150, seed=2)
    assert min(e.max_mm for e in errs) > 0.01 * obj.diameter, [e.max_mm for e in errs]


def test_continuous_symmetry_check_on_a_cylinder():
    """Sampled continuous rotations of a finely tessellated cylinder stay on its surface
    (up to the tessellation's sagitta); a tilt does not."""
    r, sections = 10.0, 256
    cyl = trimesh.creation.cylinder(radius=r, height=30.0, sections=sections)
    sym = {"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]}
    G = enumerate_symmetries([_rot([1, 0, 0], 180)], [sym], n_continuous=7)
    errs = symmetry_errors(cyl.vertices, cyl.faces, G, n_points=100)
    sagitta = r * (1 - np.cos(np.pi / sections))
    assert max(e.max_mm for e in errs) <= sagitta + 1e-9
    C = continuous_rotation(sym, np.array([0.123, 1.0, 2.5]))
    assert max(e.max_mm for e in symmetry_errors(cyl.vertices, cyl.faces, C)) <= sagitta + 1e-9
    tilt = symmetry_errors(cyl.vertices, cyl.faces, _rot([1, 0, 0], 30)[None])[0]
    assert tilt.max_mm > 1.0
