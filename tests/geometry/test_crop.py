"""Crop windows (dkpmv.geometry.crop): one image <-> crop map, single and batched."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.geometry.crop import (
    CropWindow,
    crop_window_from_box,
    crops_contain,
    crops_to_image,
    images_to_crops,
)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 4))
def test_round_trip_batched_equals_single_and_affine(seed, M):
    rng = np.random.default_rng(seed)
    wins = [CropWindow(*rng.uniform(0, 1000, 2), rng.uniform(5, 400), int(rng.integers(8, 257)))
            for _ in range(M)]
    arr = np.stack([w.as_array() for w in wins])
    uv = rng.uniform(-50, 1050, (M, 9, 2))
    crop = images_to_crops(uv, arr)
    np.testing.assert_allclose(crops_to_image(crop, arr), uv, atol=1e-9)
    for m, w in enumerate(wins):
        np.testing.assert_array_equal(crop[m], w.image_to_crop(uv[m]))
        np.testing.assert_array_equal(crops_contain(crop, arr)[m], w.contains_crop(crop[m]))
        np.testing.assert_array_equal(crops_to_image(crop[m:m + 1], arr[m:m + 1])[0],
                                      w.crop_to_image(crop[m]))
        A = w.affine_image_to_crop()
        np.testing.assert_allclose(uv[m] @ A[:, :2].T + A[:, 2], crop[m], atol=1e-9)
        assert CropWindow.from_array(w.as_array()) == w


def test_crop_extent_and_box_window():
    w = crop_window_from_box(np.array([10.0, 20.0, 50.0, 40.0]), size=64, enlarge=1.5)
    assert (w.cx, w.cy, w.side, w.size) == (30.0, 30.0, 60.0, 64)
    corners = w.image_to_crop(np.array([[w.x0 - 0.5, w.y0 - 0.5], [w.x0 + 59.5, w.y0 + 59.5]]))
    np.testing.assert_allclose(corners, [[-0.5, -0.5], [63.5, 63.5]])
    edge = np.array([[-0.5, 0.0], [63.5, 0.0], [np.nan, 0.0]])
    assert w.contains_crop(edge).tolist() == [True, False, False]
    assert crops_contain(edge[None], w.as_array()[None]).tolist() == [[True, False, False]]


def test_batched_shape_errors_name_the_argument():
    with pytest.raises(ValueError, match="windows"):
        crops_to_image(np.zeros((2, 3, 2)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="uv_image"):
        images_to_crops(np.zeros((3, 3, 2)), np.ones((2, 4)))
