"""Gamma distributions of matching distances, fitted by maximum likelihood (paper section 3.5).

The paper models ``p(D_s)`` and ``p(D_t)`` each by a gamma distribution fitted on training data.
We fit the per-camera distance ``D_c`` (``Gamma(k, theta)``); the multi-view sum of Eq. 6 over
``K`` cameras is then ``Gamma(K k, theta)`` (a sum of independent gammas of one scale), so one fit
serves rigs with any number of cameras and people seen by fewer cameras.

A gamma density with ``k > 1`` rises from zero to its mode: taken literally it would rank a
hypothesis that matches the edges better than the typical true pose *below* one at the mode.
:meth:`Gamma.log_likelihood` therefore evaluates the density at ``max(x, mode)``: equal to the
fitted density from the mode on, flat below it (ranking by it is ranking by distance, and the
values stay comparable between shape and texture).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import digamma, gammaln, polygamma

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Gamma:
    """A gamma distribution with shape ``k`` and scale ``theta`` (mean ``k theta``).

    Attributes
    ----------
    k : float
        Shape, positive.
    theta : float
        Scale, positive, in the unit of the distance (pixels for shape, normalised RGB for texture).
    n : int
        Number of samples it was fitted on (0 when given by hand).
    """

    k: float
    theta: float
    n: int = 0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.k) and self.k > 0 and np.isfinite(self.theta) and self.theta > 0):
            raise ValueError(
                f"gamma shape and scale must be positive and finite, got k={self.k!r}, theta={self.theta!r}"
            )

    @property
    def mean(self) -> float:
        return self.k * self.theta

    @property
    def mode(self) -> float:
        return max(self.k - 1.0, 0.0) * self.theta

    def summed(self, count: int) -> Gamma:
        """The distribution of the sum of ``count`` independent draws: ``Gamma(count k, theta)``."""
        if count < 1:
            raise ValueError(f"count must be at least 1, got {count}")
        return Gamma(self.k * count, self.theta, self.n)

    def logpdf(self, x: ArrayLike) -> FloatArray:
        """Log density at ``x`` (``-inf`` for ``x <= 0`` when ``k > 1``)."""
        a = np.asarray(x, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            out: FloatArray = (
                (self.k - 1.0) * np.log(a) - a / self.theta - gammaln(self.k) - self.k * np.log(self.theta)
            )
        return np.where(a > 0, out, -np.inf if self.k > 1 else np.inf)

    def log_likelihood(self, x: ArrayLike) -> FloatArray:
        """Log density at ``max(x, mode)``: non-increasing in ``x`` (see the module notes)."""
        a = np.maximum(np.asarray(x, dtype=np.float64), max(self.mode, 1e-12))
        return self.logpdf(a)

    def to_dict(self) -> dict[str, Any]:
        return {"k": float(self.k), "theta": float(self.theta), "n": int(self.n)}

    @classmethod
    def from_dict(cls, d: Any) -> Gamma:
        if not isinstance(d, dict) or not {"k", "theta"} <= set(d):
            raise ValueError(f"a gamma needs 'k' and 'theta', got {d!r}")
        return cls(float(d["k"]), float(d["theta"]), int(d.get("n", 0)))


def fit_gamma(samples: ArrayLike, iterations: int = 50) -> Gamma:
    """Maximum-likelihood gamma fit (location 0).

    Solves ``log k - digamma(k) = log(mean x) - mean(log x)`` by Newton's method from Minka's
    closed-form start; ``theta = mean x / k``.

    Parameters
    ----------
    samples : (N,) float array
        Positive, finite values; at least 2 distinct ones.
    """
    x = np.asarray(samples, dtype=np.float64).ravel()
    if x.size < 2:
        raise ValueError(f"a gamma fit needs at least 2 samples, got {x.size}")
    if not np.all(np.isfinite(x)) or np.any(x <= 0):
        raise ValueError("gamma samples must be positive and finite")
    mean = float(x.mean())
    s = float(np.log(mean) - np.log(x).mean())
    if s <= 1e-12:
        raise ValueError("gamma samples are all equal: the shape is unbounded")
    k = (3.0 - s + np.sqrt((s - 3.0) ** 2 + 24.0 * s)) / (12.0 * s)
    for _ in range(iterations):
        step = (np.log(k) - digamma(k) - s) / (1.0 / k - polygamma(1, k))
        k_new = k - step
        if k_new <= 0:
            k_new = k / 2.0
        if abs(k_new - k) < 1e-12 * k:
            k = k_new
            break
        k = k_new
    return Gamma(float(k), mean / float(k), int(x.size))
