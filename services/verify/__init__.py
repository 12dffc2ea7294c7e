"""Multi-view hypothesis verification (paper section 3.5): shape and texture likelihoods, gamma fits,
hypothesis clustering.

Entry points: :func:`verify` (rank a person's hypotheses), :func:`observe` (a frame's evidence about a
person), :class:`Measurer` (renders and measures), :class:`Likelihoods` and :func:`fit_gamma` (the fitted
distributions), :class:`VerifyConfig`. See the README section "Hypothesis verification".
"""

from services.verify.cluster import leader_clusters
from services.verify.config import VerifyConfig
from services.verify.gamma import Gamma, fit_gamma
from services.verify.likelihood import Likelihoods
from services.verify.measures import (
    GROUPS,
    Distances,
    Measurer,
    TextureModel,
    ViewObservation,
    acquire_texture,
    normalised_rgb,
    observe,
    texture_distance,
)
from services.verify.verify import Verified, score, verify

__all__ = [
    "GROUPS",
    "Distances",
    "Gamma",
    "Likelihoods",
    "Measurer",
    "TextureModel",
    "Verified",
    "VerifyConfig",
    "ViewObservation",
    "acquire_texture",
    "fit_gamma",
    "leader_clusters",
    "normalised_rgb",
    "observe",
    "score",
    "texture_distance",
    "verify",
]
