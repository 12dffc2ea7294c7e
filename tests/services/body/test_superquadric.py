import numpy as np
import pytest

from services.body.superquadric import Superquadric, inside_outside, mesh_faces, surface_points

SHAPES = [
    Superquadric(0.1, 0.2, 0.3),
    Superquadric(0.11, 0.165, 0.27, e1=0.6, e2=0.9, tx=0.1, ty=0.15),
    Superquadric(0.05, 0.05, 0.165, e1=0.7, e2=1.0, tx=0.2, ty=0.2),
]


@pytest.mark.parametrize("sq", SHAPES)
def test_surface_points_lie_on_the_surface(sq):
    pts = surface_points(sq, 12, 16)
    np.testing.assert_allclose(inside_outside(sq, pts), 1.0, atol=1e-9)
    assert inside_outside(sq, np.zeros(3)) == 0.0
    assert (inside_outside(sq, pts * 0.9) < 1).all()
    assert (inside_outside(sq, pts * 1.1) > 1).all()


def test_ellipsoid_matches_its_equation(rng):
    sq = Superquadric(0.1, 0.2, 0.3)
    p = rng.normal(size=(100, 3)) * 0.2
    expected = (p[:, 0] / 0.1) ** 2 + (p[:, 1] / 0.2) ** 2 + (p[:, 2] / 0.3) ** 2
    np.testing.assert_allclose(inside_outside(sq, p), expected)


def test_taper_widens_the_positive_end():
    sq = Superquadric(0.1, 0.1, 0.3, tx=0.5, ty=0.5)
    pts = surface_points(sq, 21, 16)
    top = pts[pts[:, 2] > 0.25]
    bottom = pts[pts[:, 2] < -0.25]
    assert np.abs(top[:, 0]).max() > 2 * np.abs(bottom[:, 0]).max()


def test_mesh_faces_point_outwards():
    sq = Superquadric(0.1, 0.15, 0.3)
    pts = surface_points(sq, 10, 14)
    f = mesh_faces(10, 14)
    a, b, c = pts[f[:, 0]], pts[f[:, 1]], pts[f[:, 2]]
    n = np.cross(b - a, c - a)
    area = np.linalg.norm(n, axis=1)
    centroid = (a + b + c) / 3
    good = area > 1e-12
    assert good.sum() > 0.9 * len(f)
    assert ((n[good] * centroid[good]).sum(1) > 0).all()
    assert f.max() == len(pts) - 1 and f.min() == 0


@pytest.mark.parametrize(
    ("kw", "msg"), [({"a1": 0}, "positive length"), ({"e1": 2.5}, r"\(0, 2\]"), ({"tx": 1.0}, r"\(-1, 1\)")]
)
def test_bad_parameters(kw, msg):
    base = {"a1": 0.1, "a2": 0.1, "a3": 0.1}
    base.update(kw)
    with pytest.raises(ValueError, match=msg):
        Superquadric(**base)
