"""A Kalman filter per texel over time, vectorised over all texels.

Each texel's colour (normalised RGB) is a random walk, ``x_t = x_{t-1} + w`` with ``w ~ N(0, q I)``,
observed as ``z = x + v`` with ``v ~ N(0, r I)``; its three channels share one variance. A texel never
observed has infinite variance (unknown); its first observation sets it to the measurement with variance
``r`` (the limit of the update from an infinite prior). :func:`kalman_step` is the pure function;
:class:`TexelFilter` is a thin stateful wrapper over it (tested to agree).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def kalman_step(
    mean: ArrayLike, var: ArrayLike, z: ArrayLike, seen: ArrayLike, q: float, r: float
) -> tuple[FloatArray, FloatArray]:
    """One predict-and-update step of every texel's filter.

    Parameters
    ----------
    mean : (T, 3) float array
        The texels' colour estimates (ignored where unknown).
    var : (T,) float array
        Their variances; ``inf`` for an unknown texel.
    z : (T, 3) float array
        This step's measurements (ignored where not ``seen``).
    seen : (T,) bool array
        Which texels were measured.
    q, r : float
        Process (>= 0) and measurement (> 0) variances.

    Returns
    -------
    mean : (T, 3) float array
    var : (T,) float array
    """
    m = np.asarray(mean, dtype=np.float64)
    P = np.asarray(var, dtype=np.float64)
    Z = np.asarray(z, dtype=np.float64)
    s = np.asarray(seen, dtype=bool)
    T = P.shape[0] if P.ndim == 1 else -1
    if P.ndim != 1 or m.shape != (T, 3) or Z.shape != (T, 3) or s.shape != (T,):
        raise ValueError(
            f"need mean (T, 3), var (T,), z (T, 3) and seen (T,), got {m.shape}, {P.shape}, {Z.shape} and {s.shape}"
        )
    if not (q >= 0 and r > 0):
        raise ValueError(f"need q >= 0 and r > 0, got q={q!r}, r={r!r}")
    known = np.isfinite(P)
    prior = np.where(known, P + q, np.inf)
    # an unknown texel's gain is 1 (the limit from an infinite prior); its own ratio would be inf / inf
    gain = np.ones_like(prior)
    gain[known] = prior[known] / (prior[known] + r)
    update = s[:, None]
    out_mean = np.where(update, np.where(known[:, None], m + gain[:, None] * (Z - m), Z), m)
    posterior = np.full_like(prior, r)
    posterior[known] = (1.0 - gain[known]) * prior[known]
    out_var = np.where(s, posterior, prior)
    return out_mean, out_var


class TexelFilter:
    """Every texel's filter as one stateful object: a thin wrapper over :func:`kalman_step`.

    Parameters
    ----------
    n : int
        Number of texels (all unknown at first).
    q, r : float
        Process and measurement variances.
    """

    def __init__(self, n: int, q: float, r: float) -> None:
        self.q, self.r = float(q), float(r)
        self.mean = np.zeros((n, 3))
        self.var = np.full(n, np.inf)

    @property
    def known(self) -> NDArray[np.bool_]:
        """(T,) whether each texel has been observed."""
        out: NDArray[np.bool_] = np.isfinite(self.var)
        return out

    def step(self, z: ArrayLike, seen: ArrayLike) -> None:
        """Predict every texel one step and update the ``seen`` ones with ``z (T, 3)``."""
        self.mean, self.var = kalman_step(self.mean, self.var, z, seen, self.q, self.r)
