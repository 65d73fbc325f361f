import numpy as np
import pytest

from dkpmv.data.boxes import (
    box_from_binary_mask,
    box_iou,
    box_sizes,
    boxes_from_mask,
    boxes_from_projection,
    clip_boxes,
)
from dkpmv.geometry.transforms import make_transform


def test_boxes_from_mask_extents():
    m = np.zeros((20, 30), np.int32)
    m[2:5, 3:8] = 4  # rows 2..4, cols 3..7
    m[10, 20] = 1
    b = boxes_from_mask(m, [4, 1, 9])
    np.testing.assert_array_equal(b[0], [2.5, 1.5, 7.5, 4.5])
    np.testing.assert_array_equal(b[1], [19.5, 9.5, 20.5, 10.5])
    assert np.isnan(b[2]).all()
    np.testing.assert_array_equal(box_sizes(b[:2]), [[5, 3], [1, 1]])
    with pytest.raises(ValueError, match="ids"):
        boxes_from_mask(m, [0])
    with pytest.raises(ValueError, match="mask"):
        boxes_from_mask(m.astype(float), [1])


def test_boxes_from_projection_of_a_cube():
    v = np.array([[x, y, z] for x in (-5, 5) for y in (-5, 5) for z in (-5, 5)], float)
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    T = make_transform(np.eye(3)[None].repeat(2, 0), np.array([[0, 0, 100.0], [0, 0, -50.0]]))
    b = boxes_from_projection(v, K, T)
    # nearest face at z = 95: +-5 mm -> +-100*5/95 px
    np.testing.assert_allclose(b[0], [50 - 500 / 95, 40 - 500 / 95, 50 + 500 / 95, 40 + 500 / 95])
    assert np.isnan(b[1]).all()  # behind the camera
    clipped = boxes_from_projection(v, K, T[:1], image_size=(52, 200))
    assert clipped[0, 2] == 51.5


def test_clip_boxes_drops_outside():
    b = clip_boxes(np.array([[-20.0, -20, -10, -10], [5, 5, 500, 10]]), (100, 50))
    assert np.isnan(b[0]).all()
    np.testing.assert_array_equal(b[1], [5, 5, 99.5, 10])


def test_mask_and_projection_boxes_agree_on_renders(rendered_gear):
    """The two ways of boxing an unoccluded instance agree to pixel sampling."""
    from dkpmv.geometry.transforms import invert_transform
    from dkpmv.objects import get_object

    mesh = get_object("gear").mesh
    _, piles = rendered_gear
    checked = 0
    for pile in piles:
        T_cam_obj = invert_transform(pile.T_world_cam) @ pile.T_world_obj
        proj = boxes_from_projection(mesh.vertices, pile.K, T_cam_obj, (320, 256))
        for m in range(len(T_cam_obj)):
            full = boxes_from_mask(pile.full[m].astype(np.int32), [1])[0]
            np.testing.assert_allclose(proj[m], full, atol=1.5)  # pixel sampling of tips
            checked += 1
    assert checked >= 9


def test_binary_mask_box_matches_labelled():
    rng = np.random.default_rng(0)
    m = (rng.random((30, 40)) > 0.97).astype(np.int32) * 3
    np.testing.assert_array_equal(box_from_binary_mask(m == 3), boxes_from_mask(m, [3])[0])
    assert np.isnan(box_from_binary_mask(np.zeros((4, 4), bool))).all()


def test_box_iou_exact():
    a = np.array([[0, 0, 10, 10]], float)
    b = np.array([[5, 0, 15, 10], [0, 0, 10, 10], [20, 20, 30, 30], [np.nan] * 4])
    np.testing.assert_allclose(box_iou(a, b), [[50 / 150, 1.0, 0.0, 0.0]])
    assert box_iou(np.zeros((0, 4)), b).shape == (0, 4)
    with pytest.raises(ValueError, match="a: expected shape"):
        box_iou(np.zeros((2, 3)), b)
