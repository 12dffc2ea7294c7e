"""Multi-view hypothesis verification (paper section 3.5): shape and texture likelihoods, gamma fits,
hypothesis clustering.

Entry points: :func:`verify` (rank a person's hypotheses), :func:`gather_evidence` and
:func:`observations` (a frame's evidence about a person, kept for the later stages),
:class:`Measurer` (renders and measures), :class:`Likelihoods` and :func:`fit_gamma` (the fitted
distributions), :class:`VerifyConfig`. See docs/verify.md.
"""

from services.verify.cluster import leader_clusters
from services.verify.config import VerifyConfig
from services.verify.evidence import PersonEvidence, ViewEvidence, gather_evidence, observations, observe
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
    texture_distance,
)
from services.verify.verify import Verified, score, texture_term, verify

__all__ = [
    "GROUPS",
    "Distances",
    "Gamma",
    "Likelihoods",
    "Measurer",
    "PersonEvidence",
    "TextureModel",
    "Verified",
    "VerifyConfig",
    "ViewEvidence",
    "ViewObservation",
    "acquire_texture",
    "fit_gamma",
    "gather_evidence",
    "leader_clusters",
    "normalised_rgb",
    "observations",
    "observe",
    "score",
    "texture_distance",
    "texture_term",
    "verify",
]
