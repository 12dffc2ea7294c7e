"""The one contour pixel and the one truncated chamfer sum, against their numpy references."""

import numpy as np
import pytest

from services.render.contour import chamfer_sum, chamfer_sum_reference, contour_mask, contour_mask_reference


def test_contour_mask_matches_the_reference_for_masks_and_label_images(rng):
    for shape in ((1, 1), (1, 7), (6, 1), (31, 40)):
        mask = rng.random(shape) < 0.6
        assert np.array_equal(contour_mask(mask), contour_mask_reference(mask))
        labels = np.where(mask, rng.integers(1, 12, size=shape), 0).astype(np.uint8)
        # labels: a pixel between two parts is no contour pixel, only one next to the background
        assert np.array_equal(contour_mask(labels), contour_mask_reference(labels))
        assert np.array_equal(contour_mask(labels), contour_mask(mask))
    square = np.zeros((6, 6), bool)
    square[1:5, 1:5] = True
    assert contour_mask(square).sum() == 12 and not contour_mask(square)[2:4, 2:4].any()
    assert contour_mask(np.ones((3, 3), bool)).sum() == 8


def test_contour_mask_refuses_what_is_no_image():
    with pytest.raises(ValueError, match="mask must be a 2-D image"):
        contour_mask(np.zeros((2, 3, 4), bool))
    with pytest.raises(ValueError, match="boolean or numeric"):
        contour_mask(np.array([["a", "b"]]))


def _points(rng, n, size):
    return rng.integers(-size, size + 1, size=(n, 2)).astype(np.int16)


@pytest.mark.parametrize("dtype", [np.float32, np.uint8])
def test_chamfer_sum_equals_the_reference_bit_for_bit(rng, dtype):
    dt = (rng.uniform(0, 12, size=(30, 40)) if dtype == np.float32 else rng.integers(0, 256, size=(30, 40))).astype(
        dtype
    )
    pts = _points(rng, 200, 25)
    for _ in range(200):
        a = int(rng.integers(0, 200))
        b = int(rng.integers(a, 201))
        stride = int(rng.integers(1, 4))
        x0, y0 = int(rng.integers(-5, 45)), int(rng.integers(-5, 35))
        tau = float(rng.choice([np.inf, 8.0, 255.0, 3.5]))
        budget = [None, np.inf, float(rng.uniform(0, 400))][int(rng.integers(0, 3))]
        got = chamfer_sum(dt, pts, a, b, stride, x0, y0, tau, budget)
        assert got == chamfer_sum_reference(dt, pts, a, b, stride, x0, y0, tau, budget)


def test_the_early_exit_returns_the_running_sum_once_it_exceeds_the_budget():
    dt = np.full((10, 10), 2.0, np.float32)
    pts = np.zeros((5, 2), np.int16)
    assert chamfer_sum(dt, pts, 0, 5, 1, 3, 3, 8.0, np.inf) == 10.0
    assert chamfer_sum(dt, pts, 0, 5, 1, 3, 3, 8.0, None) == 10.0
    # a budget of 5: the sum stops after the third point (6 > 5); at or below the budget it is exact
    assert chamfer_sum(dt, pts, 0, 5, 1, 3, 3, 8.0, 5.0) == 6.0
    assert chamfer_sum(dt, pts, 0, 5, 1, 3, 3, 8.0, 10.0) == 10.0
    # truncation, points outside the image, every second point
    assert chamfer_sum(dt, pts, 0, 5, 1, 3, 3, 1.5, np.inf) == 7.5
    assert chamfer_sum(dt, pts, 0, 5, 1, -1, 3, 4.0, np.inf) == 20.0
    assert chamfer_sum(dt, pts, 0, 5, 2, 3, 3, 8.0, np.inf) == 6.0
    assert chamfer_sum(dt, pts, 2, 2, 1, 3, 3, 8.0, np.inf) == 0.0


def test_chamfer_sum_reads_nothing_outside_its_points():
    dt = np.zeros((4, 4), np.float32)
    pts = np.zeros((3, 2), np.int16)
    for a, b, stride in ((-1, 2, 1), (0, 4, 1), (2, 1, 1), (0, 3, 0)):
        assert np.isnan(chamfer_sum(dt, pts, a, b, stride, 0, 0, 8.0, np.inf))
        assert np.isnan(chamfer_sum_reference(dt, pts, a, b, stride, 0, 0, 8.0, np.inf))
