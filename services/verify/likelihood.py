"""The observation likelihood ``p(O | pi) ~ p(S | pi) p(T | pi)`` (paper Eqs. 2-5).

:class:`Likelihoods` holds the fitted gammas: the per-camera shape distance ``D_c`` (Eq. 6 is
their sum), the per-part shape distances (torso and head, left arm, right arm; section 3.7) and
the per-camera texture distance (Eq. 7). It is the artifact ``posetrellis fit likelihoods``
writes (``to_dict`` / ``from_dict``), with a ``provenance`` section naming the data and command.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.body.model import PART_GROUPS
from services.verify.gamma import Gamma

FloatArray = NDArray[np.float64]
FORMAT = "posetrellis-likelihoods"
FORMAT_VERSION = 1


@dataclass(frozen=True, eq=False)
class Likelihoods:
    """Fitted distance distributions.

    Attributes
    ----------
    shape : Gamma
        Per-camera chamfer distance of the true pose, pixels at the pre-processing scale.
    parts : dict of str to Gamma
        Per camera, per part group of :data:`PART_GROUPS`.
    texture : Gamma or None
        Per-camera texture distance (normalised RGB) of the true pose under a texture model
        acquired earlier in the sequence; None when not fitted.
    expand_margin : float or None
        The clustering threshold chosen by cross-validation (nats), None when not fitted.
    adapt_quantile : float or None
        Texture adaptation's threshold (``st-det-pred``): a part adapts from a pose whose part fits at least
        as well as this quantile of the true pose's part distance (the fitted ``parts`` gammas;
        :func:`services.texture.part_thresholds`). None: not recorded (the configuration's default).
    provenance : dict
        What it was fitted on and how (data, sequences, frames, command, date, cross-validation).
    """

    shape: Gamma
    parts: dict[str, Gamma]
    texture: Gamma | None = None
    expand_margin: float | None = None
    provenance: dict[str, Any] = field(default_factory=dict)
    adapt_quantile: float | None = None

    def __post_init__(self) -> None:
        if self.adapt_quantile is not None and not 0 < self.adapt_quantile < 1:
            raise ValueError(f"adapt_quantile must lie in (0, 1), got {self.adapt_quantile!r}")
        if set(self.parts) != set(PART_GROUPS):
            raise ValueError(f"likelihood parts must be {', '.join(PART_GROUPS)}, got {', '.join(self.parts)}")

    def shape_log_likelihood(self, distance: ArrayLike, cameras: ArrayLike) -> FloatArray:
        """``log p(D_s)`` of summed distances ``distance`` over ``cameras`` views each (arrays broadcast)."""
        return _summed_loglik(self.shape, distance, cameras)

    def part_log_likelihood(self, part: str, distance: ArrayLike, cameras: ArrayLike) -> FloatArray:
        """``log p(D_s,part)`` of one part group's summed distances."""
        if part not in self.parts:
            raise ValueError(f"unknown part group {part!r}; expected one of {', '.join(self.parts)}")
        return _summed_loglik(self.parts[part], distance, cameras)

    def texture_log_likelihood(self, distance: ArrayLike, cameras: ArrayLike) -> FloatArray:
        """``log p(D_t)`` of summed texture distances.

        Raises
        ------
        ValueError
            Without a fitted texture distribution (verification then uses the shape term alone,
            for every hypothesis alike: :func:`services.verify.score`).
        """
        if self.texture is None:
            raise ValueError("these likelihoods have no texture distribution fitted")
        return _summed_loglik(self.texture, distance, cameras)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "shape": self.shape.to_dict(),
            "parts": {k: g.to_dict() for k, g in self.parts.items()},
            "texture": None if self.texture is None else self.texture.to_dict(),
            "expand_margin": self.expand_margin,
            "adapt_quantile": self.adapt_quantile,
            "provenance": self.provenance,
        }

    @classmethod
    def from_dict(cls, d: Any) -> Likelihoods:
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise ValueError(f"not a likelihoods file (expected format {FORMAT!r})")
        if d.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"likelihoods format_version {d.get('format_version')!r} is not {FORMAT_VERSION}")
        parts = d.get("parts")
        if not isinstance(parts, dict):
            raise ValueError("likelihoods need a 'parts' object")
        margin = d.get("expand_margin")
        quantile = d.get("adapt_quantile")
        return cls(
            shape=Gamma.from_dict(d.get("shape")),
            parts={k: Gamma.from_dict(v) for k, v in parts.items()},
            texture=None if d.get("texture") is None else Gamma.from_dict(d["texture"]),
            expand_margin=None if margin is None else float(margin),
            provenance=dict(d.get("provenance") or {}),
            adapt_quantile=None if quantile is None else float(quantile),
        )


def _summed_loglik(g: Gamma, distance: ArrayLike, cameras: ArrayLike) -> FloatArray:
    D = np.asarray(distance, dtype=np.float64)
    K = np.asarray(cameras, dtype=np.int64)
    D, K = np.broadcast_arrays(D, K)
    out = np.full(D.shape, -np.inf)
    for count in np.unique(K[K > 0]):
        sel = (count == K) & np.isfinite(D)
        out[sel] = g.summed(int(count)).log_likelihood(D[sel])
    return out
