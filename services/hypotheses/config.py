"""The parameters of hypothesis generation (paper section 3.4), stored with every result."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from services.validation import check_fields, from_mapping, to_mapping
from services.validation import need as check

SCALE_SOURCES = ("preprocess", "geometry")


@dataclass(frozen=True)
class HypothesisConfig:
    """Every parameter of single-view matching and 3D candidate generation.

    Matching
    --------
    n_best : int
        ``N_i``: exemplars kept per view (the paper uses 300).
    search_radius_m, search_vertical_m : float
        Half width and half height of the window of torso-centre positions searched around the root
        estimate, metres at the person (the coarsest tree level's grid spans it; finer levels reach a
        few pixels further). Pre-processing places the root well horizontally but its height less so
        (it is the centroid of the upper body's voxels), hence the taller window.
    threshold_scale : float
        Multiplies the library's per-level tree thresholds (above 1 keeps more branches).
    max_frontier : int
        At most this many node-position pairs pass from one tree level to the next.
    positions_per_node : int
        Of the positions where a tree node passes its threshold, the best this many hand the
        children on (0: all).
    scale_source : str
        ``"preprocess"``: the canvas scale is ``PersonView.scale * library.pixels_per_metre /
        preprocess_pixels_per_metre``; ``"geometry"``: from the calibration at the root estimate.
        Either way the canvas takes the camera's roll and local distortion from the calibration.
    preprocess_pixels_per_metre : float
        ``PreprocessConfig.target_pixels_per_metre`` of the pre-processing that made ``PersonView.scale``
        (with its ``scale_mode="pixels_per_metre"``).
    max_elevation_error_deg : float
        A view whose elevation (at the root estimate) is farther than this from every exemplar set
        of the library is not matched (the library was built for other cameras).
    min_edges : int
        Views with fewer edge pixels on the canvas are not matched.
    mask_edges : bool
        Match against the image edges together with the contour of the person's improved mask (its
        voxels projected back), so that a person with little contrast to the background still has a
        silhouette to match; without, the image edges alone (Canny, as the paper).

    3D candidates
    -------------
    depth_range_m, depth_step_m : float
        Depths searched along the ray through a match's torso centre: the root estimate's depth in
        that camera plus or minus the range, in steps.
    min_foreground_views : int or None
        A depth is kept when its point falls on the person's foreground in at least this many of the
        other views (None: in all other views that see the person).
    cross_view : bool
        Prune and rank with the chamfer distance, in the other views, of the exemplar of the same
        joint angles there (the cross-view look-up); without, a candidate's score is its own view's.
    depths_per_match : int
        Of the depths a match keeps, the best this many (scored in the other views with the exemplar's
        own pose) are expanded into the exemplar's poses (0: all).
    cross_view_search_px : int
        Local search (pixels, each way) around the projected torso centre in the other views.
    cross_view_point_stride : int
        In the other views, templates are scored with every this-many-th contour point (a coarser,
        faster distance; 1 uses all).
    cross_view_limit : float
        A view's distance counts at most this multiple of the library's leaf-level training quantile
        (the distance the true exemplar stayed under), so that one view with an occluded or missed
        person cannot veto a candidate; scoring stops early above it.
    max_candidates : int
        Candidates kept per person, best first.
    """

    n_best: int = 300
    search_radius_m: float = 0.15
    search_vertical_m: float = 0.45
    threshold_scale: float = 1.0
    max_frontier: int = 20000
    positions_per_node: int = 1
    scale_source: str = "preprocess"
    preprocess_pixels_per_metre: float = 87.0
    max_elevation_error_deg: float = 20.0
    min_edges: int = 20
    mask_edges: bool = True
    depth_range_m: float = 0.6
    depth_step_m: float = 0.05
    min_foreground_views: int | None = None
    cross_view: bool = True
    depths_per_match: int = 1
    cross_view_search_px: int = 0
    cross_view_point_stride: int = 1
    cross_view_limit: float = 2.0
    max_candidates: int = 1000

    _config_prefix: ClassVar[str] = "hypotheses"

    def __post_init__(self) -> None:
        check_fields(self)

        def need(ok: bool, name: str, expected: str) -> None:
            check(self, ok, name, expected)

        need(self.n_best >= 1, "n_best", ">= 1")
        need(0 <= self.search_radius_m <= 1.0, "search_radius_m", "in [0, 1] metres")
        need(0 <= self.search_vertical_m <= 1.0, "search_vertical_m", "in [0, 1] metres")
        need(self.threshold_scale > 0, "threshold_scale", "> 0")
        need(self.max_frontier >= 1, "max_frontier", ">= 1")
        need(self.positions_per_node >= 0, "positions_per_node", ">= 0")
        need(self.cross_view_point_stride >= 1, "cross_view_point_stride", ">= 1")
        need(self.cross_view_limit > 0, "cross_view_limit", "> 0")
        need(self.scale_source in SCALE_SOURCES, "scale_source", f"one of {', '.join(SCALE_SOURCES)}")
        need(self.preprocess_pixels_per_metre > 0, "preprocess_pixels_per_metre", "> 0")
        need(0 < self.max_elevation_error_deg <= 90, "max_elevation_error_deg", "in (0, 90]")
        need(self.min_edges >= 0, "min_edges", ">= 0")
        need(self.depth_range_m >= 0, "depth_range_m", ">= 0")
        need(self.depth_step_m > 0, "depth_step_m", "> 0")
        need(
            self.min_foreground_views is None
            or (
                isinstance(self.min_foreground_views, int)
                and not isinstance(self.min_foreground_views, bool)
                and self.min_foreground_views >= 0
            ),
            "min_foreground_views",
            "None or an integer >= 0",
        )
        need(self.depths_per_match >= 0, "depths_per_match", ">= 0")
        need(self.cross_view_search_px >= 0, "cross_view_search_px", ">= 0")
        need(self.max_candidates >= 1, "max_candidates", ">= 1")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dictionary of every parameter."""
        return to_mapping(self)

    @classmethod
    def from_dict(cls, d: Any) -> HypothesisConfig:
        """Rebuild a configuration from :meth:`to_dict`; missing keys take their defaults.

        Raises
        ------
        ValueError
            On an unknown key or an invalid value, naming it.
        """
        return from_mapping(cls, d)
