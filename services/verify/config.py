"""Parameters of multi-view hypothesis verification (stored with every result)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any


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
        edge pixel farther than this from every image edge counts as this far.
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
        result without clustering). The default, 1, is what cross-validation on the training
        sequences chose for the packaged fit
        (``posetrellis fit likelihoods --library``; see its ``provenance``).
    keep : int
        Verified hypotheses per person and frame passed on (best first).
    back_weight : float
        ``D_c = (1 - w) * forward + w * back``: ``forward`` is the paper's directed chamfer (model
        contour to image edges), ``back`` the person's foreground contour (above the hips) to the
        model contour, which penalises a model that leaves part of the person unexplained (an arm
        folded into the torso's outline). 0: the paper's distance only.
    hip_drop_m : float
        Foreground contour lower than this below the root estimate is not used (legs are not modelled).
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

    def __post_init__(self) -> None:
        for name in ("max_hypotheses", "keep"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"verify.{name} must be a positive integer, got {v!r}")
        if not self.dt_cap_px > 0:
            raise ValueError(f"verify.dt_cap_px must be positive, got {self.dt_cap_px!r}")
        if not 0 <= self.window_pad <= 2:
            raise ValueError(f"verify.window_pad must be between 0 and 2, got {self.window_pad!r}")
        mesh = tuple(self.mesh)
        if len(mesh) != 2 or any(not isinstance(m, int) or m < 3 for m in mesh):
            raise ValueError(f"verify.mesh must be two integers of at least 3, got {self.mesh!r}")
        object.__setattr__(self, "mesh", mesh)
        if not 0 <= self.back_weight <= 1:
            raise ValueError(f"verify.back_weight must be between 0 and 1, got {self.back_weight!r}")
        if not self.cluster_radius_m > 0:
            raise ValueError(f"verify.cluster_radius_m must be positive, got {self.cluster_radius_m!r}")
        if self.expand_margin is not None and not self.expand_margin >= 0:
            raise ValueError(f"verify.expand_margin must be non-negative or null, got {self.expand_margin!r}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["mesh"] = list(self.mesh)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> VerifyConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(
                f"unknown verify parameters: {', '.join(sorted(unknown))}; expected {', '.join(sorted(known))}"
            )
        d = dict(d)
        if "mesh" in d:
            d["mesh"] = tuple(d["mesh"])
        return cls(**d)
