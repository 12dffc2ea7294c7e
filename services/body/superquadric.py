"""Tapered superquadrics: surface points, inside-outside function, triangle meshes.

A superquadric in its own frame (Barr 1981; Gavrila & Davis 1996 use the same primitive for
body parts)::

    x = a1 C(eta, e1) C(omega, e2),  y = a2 C(eta, e1) S(omega, e2),  z = a3 S(eta, e1)

with ``C(w, e) = sign(cos w) |cos w|^e`` and ``S`` likewise, ``eta`` in [-pi/2, pi/2], ``omega``
in [-pi, pi). Linear tapering along z then scales x and y by ``1 + tx z / a3`` and
``1 + ty z / a3``: a positive taper makes the +z end wider. Lengths are metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Superquadric:
    """Shape parameters of one tapered superquadric.

    Parameters
    ----------
    a1, a2, a3 : float, metres
        Half extents along x, y and z (z is the long axis of a limb).
    e1, e2 : float
        Squareness in the latitude (along z) and longitude (cross-section); 1 is round, smaller
        is boxier. Both must lie in (0, 2] so that the shape stays convex.
    tx, ty : float
        Linear taper of x and y along z, in (-1, 1).
    """

    a1: float
    a2: float
    a3: float
    e1: float = 1.0
    e2: float = 1.0
    tx: float = 0.0
    ty: float = 0.0

    def __post_init__(self) -> None:
        for name in ("a1", "a2", "a3"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"superquadric {name} must be a positive length in metres, got {v!r}")
        for name in ("e1", "e2"):
            v = getattr(self, name)
            if not np.isfinite(v) or not 0 < v <= 2:
                raise ValueError(f"superquadric {name} must lie in (0, 2], got {v!r}")
        for name in ("tx", "ty"):
            v = getattr(self, name)
            if not np.isfinite(v) or not -1 < v < 1:
                raise ValueError(f"superquadric taper {name} must lie in (-1, 1), got {v!r}")

    def scaled(self, s: float) -> Superquadric:
        """The same shape scaled uniformly by ``s``."""
        return Superquadric(self.a1 * s, self.a2 * s, self.a3 * s, self.e1, self.e2, self.tx, self.ty)

    @property
    def bounding_radius(self) -> float:
        """Radius of a sphere about the origin that holds the whole shape (metres)."""
        grow = 1.0 + max(abs(self.tx), abs(self.ty))
        return float(np.sqrt((self.a1 * grow) ** 2 + (self.a2 * grow) ** 2 + self.a3**2))


def _spow(base: FloatArray, e: float) -> FloatArray:
    out: FloatArray = np.sign(base) * np.abs(base) ** e
    return out


def surface_points(sq: Superquadric, n_eta: int, n_omega: int) -> FloatArray:
    """Points on the surface on a regular ``(eta, omega)`` grid, poles included.

    Returns
    -------
    (n_eta * n_omega, 3) float array, metres, in the superquadric's frame.
        Row ``i * n_omega + j`` is latitude ``i`` (from the -z pole to the +z pole), longitude ``j``.
    """
    if n_eta < 2 or n_omega < 3:
        raise ValueError(f"need n_eta >= 2 and n_omega >= 3, got {n_eta} and {n_omega}")
    eta = np.linspace(-np.pi / 2, np.pi / 2, n_eta)
    omega = np.linspace(-np.pi, np.pi, n_omega, endpoint=False)
    E, W = np.meshgrid(eta, omega, indexing="ij")
    return surface_at(sq, E.ravel(), W.ravel())


def surface_at(sq: Superquadric, eta: FloatArray, omega: FloatArray) -> FloatArray:
    """Surface points ``(N, 3)`` (metres, the superquadric's frame) at surface coordinates ``eta (N,)``
    (latitude, ``[-pi/2, pi/2]``) and ``omega (N,)`` (longitude, radians)."""
    E = np.asarray(eta, dtype=np.float64)
    W = np.asarray(omega, dtype=np.float64)
    if E.shape != W.shape:
        raise ValueError(f"eta and omega must have the same shape, got {E.shape} and {W.shape}")
    ce = _spow(np.cos(E), sq.e1)
    x = sq.a1 * ce * _spow(np.cos(W), sq.e2)
    y = sq.a2 * ce * _spow(np.sin(W), sq.e2)
    z = sq.a3 * _spow(np.sin(E), sq.e1)
    x = x * (1.0 + sq.tx * z / sq.a3)
    y = y * (1.0 + sq.ty * z / sq.a3)
    return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)


def mesh_faces(n_eta: int, n_omega: int) -> NDArray[np.int32]:
    """Triangles ``(F, 3)`` over the grid of :func:`surface_points`, outward facing (counter-clockwise).

    The pole rows collapse to single points, so their triangles are fans; the degenerate
    triangles this leaves have zero area and are harmless to rasterisers.
    """
    faces = []
    for i in range(n_eta - 1):
        for j in range(n_omega):
            a = i * n_omega + j
            b = i * n_omega + (j + 1) % n_omega
            c = (i + 1) * n_omega + j
            d = (i + 1) * n_omega + (j + 1) % n_omega
            if i > 0:
                faces.append((a, b, d))
            if i < n_eta - 2:
                faces.append((a, d, c))
    return np.asarray(faces, dtype=np.int32)


def inside_outside(sq: Superquadric, points: FloatArray) -> FloatArray:
    """The inside-outside function ``F``: < 1 inside, 1 on the surface, > 1 outside.

    Parameters
    ----------
    points : (..., 3) float array, metres, in the superquadric's frame

    Returns
    -------
    (...) float array
        ``F`` with the taper undone; points beyond the tapered ends (``|z| >= a3``) are outside.
    """
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    fx = 1.0 + sq.tx * z / sq.a3
    fy = 1.0 + sq.ty * z / sq.a3
    with np.errstate(divide="ignore", invalid="ignore"):
        x0 = np.abs(x / fx) / sq.a1
        y0 = np.abs(y / fy) / sq.a2
        zz = np.abs(z) / sq.a3
        f = (x0 ** (2.0 / sq.e2) + y0 ** (2.0 / sq.e2)) ** (sq.e2 / sq.e1) + zz ** (2.0 / sq.e1)
    out: FloatArray = np.where((fx > 0) & (fy > 0), f, np.inf)
    return out
