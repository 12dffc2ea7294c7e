"""Parameters of multi-view hypothesis verification (stored with every result)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from services.validation import check_fields, from_mapping, to_mapping
from services.validation import need as check


@dataclass(frozen=True)
class VerifyConfig:
    """How hypotheses are verified.

    Attributes
    ----------
    max_hypotheses : int
        Detections per person and frame that enter verification: the best by single-view matching
        score (the paper verifies its whole candidate list; 300 keeps the cost bounded).
    dt_cap_px : float
        Truncation of the chamfer distance, in pixels at the pre-processing scale (87 px/m): a model
        edge pixel farther than this from every image edge counts as this far, and so does one
        outside the rendering window; a view where the hypothesis has no contour counts this.
    window_pad : float
        The region of interest is widened by this fraction of its size on each side for rendering,
        so that a hypothesis reaching out of it is measured (and penalised) rather than clipped.
    mesh : (int, int)
        Latitudes and longitudes per superquadric of the rendered model.
    cluster : bool
        Hypothesis clustering (section 3.5): cluster by ``d_x`` (Eq. 8), evaluate the prototypes,
        expand only the clusters whose prototype passes.
    cluster_radius_m : float
        Leader clustering radius in ``d_x``: a hypothesis joins the first prototype within it.
    expand_margin : float or None
        A cluster is expanded when its prototype's log-likelihood is at least the best prototype's
        minus this many nats. None: the threshold is off (every cluster is expanded; exactly the
        result without clustering). A job takes the threshold its likelihoods were cross-validated
        with (``posetrellis fit likelihoods --library``; the packaged fit's is 0); this default, 1,
        what an earlier packaged fit chose, serves likelihoods without one.
    keep : int
        Verified hypotheses per person and frame passed on (best first).
    back_weight : float
        ``D_c = (1 - w) * forward + w * back``: ``forward`` is the paper's directed chamfer (model
        contour to image edges), ``back`` the person's foreground contour (above the hips) to the
        model contour, which penalises a model that leaves part of the person unexplained (an arm
        folded into the torso's outline). 0: the paper's distance only. The default, 0.5, has the
        lowest top-1 error of 0, 0.25, 0.5 and 0.75 on the ``train`` preset (docs/benchmarks.md).
    hip_drop_m : float
        Foreground contour lower than this below the root estimate is not used (legs are not modelled).
    texture_cap : float
        Truncation of the texture distance per pixel (Euclidean, normalised RGB): a model pixel
        outside the window counts this, and so does a view where the model shows no textured pixel.
    """

    max_hypotheses: int = 300
    dt_cap_px: float = 20.0
    window_pad: float = 0.25
    mesh: tuple[int, int] = (8, 12)
    cluster: bool = True
    cluster_radius_m: float = 0.08
    expand_margin: float | None = 1.0
    keep: int = 20
    back_weight: float = 0.5
    hip_drop_m: float = 0.3
    texture_cap: float = 0.5

    _config_prefix: ClassVar[str] = "verify"

    def __post_init__(self) -> None:
        check_fields(self)

        def need(ok: bool, name: str, expected: str) -> None:
            check(self, ok, name, expected)

        need(self.max_hypotheses >= 1, "max_hypotheses", "a positive integer")
        need(self.keep >= 1, "keep", "a positive integer")
        need(self.dt_cap_px > 0, "dt_cap_px", "positive")
        need(0 <= self.window_pad <= 2, "window_pad", "between 0 and 2")
        need(all(m >= 3 for m in self.mesh), "mesh", "two integers of at least 3")
        need(0 <= self.back_weight <= 1, "back_weight", "between 0 and 1")
        need(self.cluster_radius_m > 0, "cluster_radius_m", "positive")
        need(self.expand_margin is None or self.expand_margin >= 0, "expand_margin", "non-negative or null")
        need(self.hip_drop_m >= 0, "hip_drop_m", ">= 0")
        need(self.texture_cap > 0, "texture_cap", "positive")

    def to_dict(self) -> dict[str, Any]:
        return to_mapping(self)

    @classmethod
    def from_dict(cls, d: Any) -> VerifyConfig:
        return from_mapping(cls, d)
