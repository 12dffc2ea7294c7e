import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from services.geometry.distance import EXACT_BELOW_PX, distance_transform


@pytest.mark.parametrize(("shape", "density"), [((150, 120), 0.02), ((240, 320), 0.001), ((37, 500), 0.05)])
def test_equals_scipys_exact_transform(shape, density):
    rng = np.random.default_rng(7)
    edges = rng.random(shape) < density
    edges[0, 0] = True
    out = distance_transform(edges)
    assert out.dtype == np.float32 and out.shape == shape
    assert np.array_equal(out, distance_transform_edt(~edges).astype(np.float32))


def test_is_the_same_wherever_the_image_sits_in_memory():
    """OpenCV alone differed by an ulp between calls on differently aligned copies of the same edges."""
    rng = np.random.default_rng(3)
    edges = rng.random((97, 131)) < 0.03
    first = distance_transform(edges)
    for offset in range(1, 9):
        buf = np.zeros(edges.size + offset, dtype=bool)
        shifted = buf[offset:].reshape(edges.shape)
        shifted[:] = edges
        assert np.array_equal(distance_transform(shifted), first)


def test_far_distances_and_empty_images():
    edges = np.zeros((40, 1200), dtype=bool)
    edges[0, 0] = True
    out = distance_transform(edges)
    assert out.max() >= EXACT_BELOW_PX and np.array_equal(out, distance_transform_edt(~edges).astype(np.float32))
    assert np.all(distance_transform(np.zeros((3, 4), bool)) == np.float32(5.0))
    with pytest.raises(ValueError, match="must be a 2-D image"):
        distance_transform(np.zeros(5, bool))
