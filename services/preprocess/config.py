"""The parameters of image pre-processing (paper section 3.3), stored with every result.

All lengths are metres in the world frame, all image sizes pixels. Mask morphology and the
background model work at the processing resolution (``bgs_scale`` times the camera's size);
regions of interest, improved masks and edges are in the full image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from services.validation import check_fields, from_mapping, to_mapping
from services.validation import need as check

SCALE_MODES = ("pixels_per_metre", "height")


@dataclass(frozen=True)
class PreprocessConfig:
    """Every parameter of background subtraction, volume carving, people and regions of interest.

    Background model (Zivkovic's adaptive Gaussian mixture, OpenCV MOG2)
    -------------------------------------------------------------------
    bgs_scale : float
        Images are resized by this factor before background subtraction; carving reads these masks.
    mog2_history, mog2_var_threshold, mog2_detect_shadows, mog2_shadow_threshold, mog2_n_mixtures,
    mog2_background_ratio, mog2_var_init, mog2_var_min
        Passed to ``cv2.createBackgroundSubtractorMOG2`` and its setters. Shadows (MOG2's 127) are background
        unless the texture test below says otherwise (MOG2 alone calls grey clothes on a grey floor
        shadow: ``mog2_shadow_threshold`` = 0.5 lets a shadow halve the background's brightness).
    shadow_texture_window_px : int
        A shadow pixel is foreground where the frame does not keep the background image's texture: the
        normalised cross-correlation of their grey values over a box of this many pixels (odd; 0: no
        such test) is below ``shadow_min_correlation``
        (:func:`services.preprocess.background.untextured_shadows`) ...
    shadow_min_correlation : float
    shadow_min_texture : float
        ... where the background's grey standard deviation in the box is at least this many grey
        levels (a smooth background cannot tell a shadow from an object of its colour). On the
        ``train`` preset the test raised the detection rate from 0.88 to 0.98; correlations of 0.3
        to 0.7 gave the same figures.
    learning_rate : float
        Update rate of the mixture for the chunk's frames, in (0, 1].
    warmup_frames : int
        Frames before a chunk's first frame fed to the model before the chunk (determinism: see
        :func:`services.preprocess.pipeline.preprocess_chunk`).
    warmup_learning_rate : float
        Update rate during warm-up; by default the chunk's own rate (0.002): a faster warm-up (0.01) learnt a
        person standing still during it into the background, so the chunk after it missed them (smoke, chunks of 25).
    seed_median_frames : int
        Without ``background/`` frames, the model is first seeded with an estimate of the empty scene
        made from this many frames spread evenly over the whole sequence (0: no seed; see
        :mod:`services.preprocess.empty_scene`).
    seed_passes : int
        How many times the estimate, first the samples' per-pixel median, is made again without the
        pixels of the people found in the samples (0: the plain median).
    seed_min_samples : int
        A pixel that fewer samples than this show without a person keeps its value in a pass.
    seed_change_level : float
        Grey levels: a pixel changed from one sample to the next when a channel differs by more than
        this (the test that tells a hole a person left in the estimate from a person).
    seed_static_fraction : float
        A detection is such a hole when, in the median camera, fewer than this fraction of its pixels
        changed from each neighbouring sample.
    seed_repeats : int
        How many images (background frames cycled, or the median repeated) seed the model.
    illumination_compensation : bool
        Divide each frame by its per-channel gain against the seed image (median of pixel ratios)
        before subtraction, so that global brightness changes are not foreground.
    gain_stride_px : int
        Sampling step of the pixels for the gain, at processing resolution.
    local_gain_block_px : int
        Then divide each frame by a smooth local gain field against the seed image (a lamp that
        moves or flickers), measured in blocks of this many pixels at processing resolution (0:
        none; :func:`services.preprocess.background.local_gain`).
    local_gain_median_blocks : int
        The field is the median of the blocks' gains over this many blocks square (odd), so that
        an object covering fewer than half of them does not count.
    selective_update : bool
        Do not learn the pixels of detected people into the background (their pixels are replaced by
        the model's background image for the update), so that a person standing still stays foreground.
    selective_update_dilate_px : int
        Dilation of the people's pixels protected from learning, at processing resolution.
    max_foreground_fraction : float
        A camera whose mask covers more of its image than this (a failed model, a sudden light change)
        gives no votes in that frame ...
    failed_learning_rate : float
        ... and learns that frame at this rate, to recover quickly.
    open_px, close_px : int
        Diameters of the elliptical opening and closing applied to each raw mask (0: none).

    Voxel grid and carving
    ----------------------
    voxel_size_m : float
    grid_bounds : (xmin, xmax, ymin, ymax, zmin, zmax) metres, or None
        None: the cameras' common floor area (:func:`services.preprocess.grid.auto_bounds`) times ``grid_z_range_m``.
    grid_z_range_m : (zmin, zmax)
    coverage_heights_m : tuple of float
        Heights at which a floor position must be seen by ``coverage_min_views`` cameras to be in the
        grid (by default the hips and the top of the head of a standing person).
    coverage_min_views : int or None
        None: all cameras.
    coverage_margin_m : float
        The common area is grown by this much on each side.
    coverage_step_m : float
        Sampling step of the coverage test.
    carve_block : int
        Carving tests blocks of this many voxels per edge first (coarse to fine; 1: every voxel).
    carve_min_votes : int
        A voxel needs at least this many cameras that see it and call it foreground.
    voxel_max_misses : int
        ... and at most this many cameras that see it and call it background (0: strict carving).
    max_excluded_cameras : int
        k-of-n at the camera level: per frame, up to this many cameras whose masks disagree with the
        carving of the others (agreement below ``camera_agreement_min``) are left out of the frame's carving.
    camera_agreement_min : float
        Agreement of a camera: the fraction of the voxels carved by the other cameras that it sees as foreground.
    camera_keep_confirmed_m3 : float
        ... but a camera that sees as foreground at least this volume of what the others carve is never
        left out (0: the relative test alone). A blind camera confirms nothing; a good camera whose
        agreement is low because the other two carve phantoms where their clutter crosses still
        confirms the person, and leaving it out would let two cameras alone carve those phantoms.
    voxel_close_iterations, voxel_open_iterations : int
        3D morphology on the occupied voxels (3x3x3 structuring element).
    connectivity : int
        6 or 26: voxel neighbourhood of the connected components.

    People
    ------
    silhouette_min_coverage : float
        A candidate needs ``ghost_min_views`` cameras where the carved voxels cover at least this
        fraction of the foreground blobs it projects onto (0: no test); phantoms carved where clutter
        of different cameras crosses do not explain their blobs.
    body_min_z_m : float
        People are the connected components of the voxels at least this high; lower voxels (legs,
        feet) within ``foot_margin_m`` of a person's footprint join it afterwards.
    foot_margin_m : float
    person_separation_m : float
        Head peaks closer than this in the floor plane are one person (splitting of merged people).
    split_min_dip_m : float
        ... and if the height map dips by at least this much between them.
    split_min_fraction : float
        A split of a component is kept only if every part has at least this fraction of its voxels.
    torso_slab_m : (lo, hi)
        ... and if each peak stands over its own torso: a blob of the voxels from ``lo`` to ``hi``
        metres below the peak, seen from above ...
    torso_open_m : float
        ... after an opening with a disc of this radius (wider than an arm).
    remove_ghosts : bool
        Remove carving ghosts (:func:`services.preprocess.people.prune_ghosts`).
    ghost_own_fraction, ghost_min_views
        A candidate part needs ``ghost_min_views`` cameras in which at least ``ghost_own_fraction`` of
        the pixels it projects to are its own (no other occupied voxel projects there); otherwise it
        is a ghost.
    min_person_height_m : float
        Vertical extent a component needs.
    min_person_top_m, max_person_top_m : float
        Heights above the ground between which its highest voxel's top must lie (a component reaching
        the top of the grid is a phantom from cones of distant clutter, or no person).
    min_person_volume_m3 : float
        Volume it needs (``ceil(volume / voxel_size_m ** 3)`` voxels).
    max_person_volume_m3 : float
        Volume a person (with its legs and feet) may have at most (``floor(volume / voxel_size_m ** 3)``
        voxels): bigger components are clutter or phantoms.
    max_person_bottom_m : float
        Height above the ground that a person's lowest voxel may have at most: higher components float
        (phantoms where the cones of clutter outside the grid cross inside it).
    grid_side_margin_m : float
        Drop components that touch a side of the grid with their position within this distance of
        that side (objects standing outside the grid, cut off by it; 0: no such test).
    merge_distance_m : float
        Detections closer than this in the floor plane are joined (one person in pieces; 0: never).
    upper_body_m : float
        The position of a person is the centroid of the voxels within this distance below its highest voxel.

    Regions of interest
    -------------------
    roi_margin : float
        The ROI is the projected person's bounding box grown by this fraction of its size on each side.
    scale_mode : str
        ``"pixels_per_metre"``: scale so that a metre at the person's position spans
        ``target_pixels_per_metre`` pixels; ``"height"``: scale so that the ROI's height (without margin)
        becomes ``target_height_px``.
    target_pixels_per_metre, target_height_px
    mask_splat : float
        Each voxel is drawn as a disc of this many times its projected size.
    refine_with_foreground : bool
        Intersect the projected voxels with the camera's raw mask (dilated by ``refine_dilate_px``) where
        the camera took part in the carving.
    refine_dilate_px : int
        Dilation of the raw mask for that, in full-image pixels.
    canny_low, canny_high : float
        Hysteresis thresholds of ``cv2.Canny`` on the grey ROI.
    canny_blur_sigma : float
        Gaussian blur before Canny (0: none).
    edge_band_px : int
        Edges are kept within this many pixels of the improved mask.
    min_visible_fraction : float
        A person is visible in a view when at least this fraction of its voxels project into the image.

    Chunking
    --------
    chunk_frames : int
        The job's one chunk size (``posetrellis run --chunk-size``, the API's ``chunk_size``): the
        pipeline cuts a sequence into chunks of this many frames (:func:`chunk_bounds`), one per-frame
        task each, and the background model is warmed up per chunk, so the same chunking gives the
        same result on one worker or many.
    """

    # background model
    bgs_scale: float = 0.5
    mog2_history: int = 500
    mog2_var_threshold: float = 16.0
    mog2_detect_shadows: bool = True
    mog2_shadow_threshold: float = 0.5
    shadow_texture_window_px: int = 7
    shadow_min_correlation: float = 0.5
    shadow_min_texture: float = 4.0
    mog2_n_mixtures: int = 5
    mog2_background_ratio: float = 0.9
    mog2_var_init: float = 15.0
    mog2_var_min: float = 6.0
    learning_rate: float = 0.002
    warmup_frames: int = 20
    warmup_learning_rate: float = 0.002
    seed_median_frames: int = 15
    seed_passes: int = 2
    seed_min_samples: int = 3
    seed_change_level: float = 20.0
    seed_static_fraction: float = 0.03
    seed_repeats: int = 12
    illumination_compensation: bool = True
    gain_stride_px: int = 6
    local_gain_block_px: int = 20
    local_gain_median_blocks: int = 5
    selective_update: bool = True
    selective_update_dilate_px: int = 5
    max_foreground_fraction: float = 0.5
    failed_learning_rate: float = 0.05
    open_px: int = 3
    close_px: int = 5
    # grid and carving
    voxel_size_m: float = 0.03
    grid_bounds: tuple[float, float, float, float, float, float] | None = None
    grid_z_range_m: tuple[float, float] = (0.0, 2.4)
    coverage_heights_m: tuple[float, ...] = (0.5, 1.8)
    coverage_min_views: int | None = None
    coverage_margin_m: float = 0.2
    coverage_step_m: float = 0.05
    carve_block: int = 4
    carve_min_votes: int = 2
    voxel_max_misses: int = 0
    max_excluded_cameras: int = 1
    camera_agreement_min: float = 0.1
    camera_keep_confirmed_m3: float = 0.015
    voxel_close_iterations: int = 1
    voxel_open_iterations: int = 0
    connectivity: int = 26
    # people
    body_min_z_m: float = 0.5
    foot_margin_m: float = 0.15
    person_separation_m: float = 0.4
    split_min_dip_m: float = 0.15
    split_min_fraction: float = 0.12
    torso_slab_m: tuple[float, float] = (0.35, 0.65)
    torso_open_m: float = 0.1
    remove_ghosts: bool = True
    silhouette_min_coverage: float = 0.7
    ghost_own_fraction: float = 0.35
    ghost_min_views: int = 2
    min_person_height_m: float = 0.5
    min_person_top_m: float = 1.0
    max_person_top_m: float = 2.35
    min_person_volume_m3: float = 0.015
    max_person_volume_m3: float = 0.35
    max_person_bottom_m: float = 1.2
    grid_side_margin_m: float = 0.3
    merge_distance_m: float = 0.4
    upper_body_m: float = 0.9
    # regions of interest
    roi_margin: float = 0.15
    scale_mode: str = "pixels_per_metre"
    target_pixels_per_metre: float = 87.0
    target_height_px: int = 160
    mask_splat: float = 1.0
    refine_with_foreground: bool = True
    refine_dilate_px: int = 0
    canny_low: float = 40.0
    canny_high: float = 120.0
    canny_blur_sigma: float = 1.0
    edge_band_px: int = 6
    min_visible_fraction: float = 0.5
    # chunking
    chunk_frames: int = 25

    _config_prefix: ClassVar[str] = "preprocess"

    def __post_init__(self) -> None:
        check_fields(self)
        self._check()

    def _check(self) -> None:
        def need(ok: bool, name: str, expected: str) -> None:
            check(self, ok, name, expected)

        need(0 < self.bgs_scale <= 1, "bgs_scale", "in (0, 1]")
        need(self.mog2_history >= 1, "mog2_history", ">= 1")
        need(self.mog2_var_threshold > 0, "mog2_var_threshold", "> 0")
        need(0 < self.mog2_shadow_threshold < 1, "mog2_shadow_threshold", "in (0, 1)")
        need(1 <= self.mog2_n_mixtures <= 8, "mog2_n_mixtures", "in 1..8")
        need(
            self.shadow_texture_window_px == 0
            or (self.shadow_texture_window_px >= 3 and self.shadow_texture_window_px % 2 == 1),
            "shadow_texture_window_px",
            "0 or an odd number >= 3",
        )
        need(-1 <= self.shadow_min_correlation <= 1, "shadow_min_correlation", "in [-1, 1]")
        need(self.shadow_min_texture >= 0, "shadow_min_texture", ">= 0")
        need(0 < self.mog2_background_ratio <= 1, "mog2_background_ratio", "in (0, 1]")
        need(self.mog2_var_init > 0, "mog2_var_init", "> 0")
        need(self.mog2_var_min > 0, "mog2_var_min", "> 0")
        need(0 < self.learning_rate <= 1, "learning_rate", "in (0, 1]")
        need(0 < self.warmup_learning_rate <= 1, "warmup_learning_rate", "in (0, 1]")
        need(self.warmup_frames >= 0, "warmup_frames", ">= 0")
        need(self.seed_median_frames >= 0, "seed_median_frames", ">= 0")
        need(self.seed_passes >= 0, "seed_passes", ">= 0")
        need(self.seed_min_samples >= 1, "seed_min_samples", ">= 1")
        need(self.seed_change_level >= 0, "seed_change_level", ">= 0")
        need(0 <= self.seed_static_fraction <= 1, "seed_static_fraction", "in [0, 1]")
        need(self.seed_repeats >= 1, "seed_repeats", ">= 1")
        need(self.gain_stride_px >= 1, "gain_stride_px", ">= 1")
        need(self.local_gain_block_px == 0 or self.local_gain_block_px >= 2, "local_gain_block_px", "0 or >= 2")
        need(
            self.local_gain_median_blocks >= 1 and self.local_gain_median_blocks % 2 == 1,
            "local_gain_median_blocks",
            "an odd number >= 1",
        )
        need(self.selective_update_dilate_px >= 0, "selective_update_dilate_px", ">= 0")
        need(0 < self.max_foreground_fraction <= 1, "max_foreground_fraction", "in (0, 1]")
        need(0 < self.failed_learning_rate <= 1, "failed_learning_rate", "in (0, 1]")
        need(self.open_px >= 0, "open_px", ">= 0")
        need(self.close_px >= 0, "close_px", ">= 0")
        need(0.005 <= self.voxel_size_m <= 0.5, "voxel_size_m", "between 0.005 and 0.5 metres")
        if self.grid_bounds is not None:
            b = self.grid_bounds
            need(
                len(b) == 6 and all(math.isfinite(x) for x in b) and b[0] < b[1] and b[2] < b[3] and b[4] < b[5],
                "grid_bounds",
                "None or (xmin, xmax, ymin, ymax, zmin, zmax) metres with min < max",
            )
        z = self.grid_z_range_m
        need(
            len(z) == 2 and all(math.isfinite(x) for x in z) and z[0] < z[1],
            "grid_z_range_m",
            "(zmin, zmax), zmin < zmax",
        )
        need(
            self.coverage_min_views is None
            or (
                isinstance(self.coverage_min_views, int)
                and not isinstance(self.coverage_min_views, bool)
                and self.coverage_min_views >= 1
            ),
            "coverage_min_views",
            "None or an integer >= 1",
        )
        need(isinstance(self.scale_mode, str), "scale_mode", "a string")
        need(
            len(self.coverage_heights_m) >= 1 and all(math.isfinite(h) for h in self.coverage_heights_m),
            "coverage_heights_m",
            "one or more heights in metres",
        )
        need(self.coverage_margin_m >= 0, "coverage_margin_m", ">= 0")
        need(self.coverage_step_m > 0, "coverage_step_m", "> 0")
        need(1 <= self.carve_block <= 32, "carve_block", "in 1..32")
        need(self.carve_min_votes >= 1, "carve_min_votes", ">= 1")
        need(self.voxel_max_misses >= 0, "voxel_max_misses", ">= 0")
        need(self.max_excluded_cameras >= 0, "max_excluded_cameras", ">= 0")
        need(0 <= self.camera_agreement_min <= 1, "camera_agreement_min", "in [0, 1]")
        need(self.camera_keep_confirmed_m3 >= 0, "camera_keep_confirmed_m3", ">= 0")
        need(self.voxel_close_iterations >= 0, "voxel_close_iterations", ">= 0")
        need(self.voxel_open_iterations >= 0, "voxel_open_iterations", ">= 0")
        need(self.connectivity in (6, 26), "connectivity", "6 or 26")
        need(self.foot_margin_m >= 0, "foot_margin_m", ">= 0")
        need(self.person_separation_m > 0, "person_separation_m", "> 0")
        need(self.split_min_dip_m >= 0, "split_min_dip_m", ">= 0")
        t = self.torso_slab_m
        need(len(t) == 2 and 0 <= t[0] < t[1], "torso_slab_m", "(lo, hi) metres with 0 <= lo < hi")
        need(self.torso_open_m >= 0, "torso_open_m", ">= 0")
        need(0 <= self.split_min_fraction < 0.5, "split_min_fraction", "in [0, 0.5)")
        need(0 < self.ghost_own_fraction <= 1, "ghost_own_fraction", "in (0, 1]")
        need(0 <= self.silhouette_min_coverage <= 1, "silhouette_min_coverage", "in [0, 1]")
        need(self.ghost_min_views >= 1, "ghost_min_views", ">= 1")
        need(self.min_person_height_m >= 0, "min_person_height_m", ">= 0")
        need(self.max_person_top_m > self.min_person_top_m, "max_person_top_m", "> min_person_top_m")
        need(self.min_person_volume_m3 >= 0, "min_person_volume_m3", ">= 0")
        need(self.max_person_volume_m3 > self.min_person_volume_m3, "max_person_volume_m3", "> min_person_volume_m3")
        need(self.max_person_bottom_m >= 0, "max_person_bottom_m", ">= 0")
        need(self.merge_distance_m >= 0, "merge_distance_m", ">= 0")
        need(self.grid_side_margin_m >= 0, "grid_side_margin_m", ">= 0")
        need(self.upper_body_m > 0, "upper_body_m", "> 0")
        need(self.roi_margin >= 0, "roi_margin", ">= 0")
        need(self.scale_mode in SCALE_MODES, "scale_mode", f"one of {', '.join(SCALE_MODES)}")
        need(self.target_pixels_per_metre > 0, "target_pixels_per_metre", "> 0")
        need(self.target_height_px >= 8, "target_height_px", ">= 8")
        need(self.mask_splat > 0, "mask_splat", "> 0")
        need(self.refine_dilate_px >= 0, "refine_dilate_px", ">= 0")
        need(0 <= self.canny_low <= self.canny_high, "canny_low", "between 0 and canny_high")
        need(self.canny_blur_sigma >= 0, "canny_blur_sigma", ">= 0")
        need(self.edge_band_px >= 0, "edge_band_px", ">= 0")
        need(0 <= self.min_visible_fraction <= 1, "min_visible_fraction", "in [0, 1]")
        need(self.chunk_frames >= 1, "chunk_frames", ">= 1")

    @property
    def min_person_voxels(self) -> int:
        """The voxel count of ``min_person_volume_m3`` at ``voxel_size_m``."""
        return max(1, math.ceil(self.min_person_volume_m3 / self.voxel_size_m**3 - 1e-9))

    @property
    def max_person_voxels(self) -> int:
        """The voxel count of ``max_person_volume_m3`` at ``voxel_size_m``."""
        return max(1, math.floor(self.max_person_volume_m3 / self.voxel_size_m**3 + 1e-9))

    @property
    def camera_keep_voxels(self) -> int:
        """The voxel count of ``camera_keep_confirmed_m3`` at ``voxel_size_m`` (0: no such test)."""
        if self.camera_keep_confirmed_m3 <= 0:
            return 0
        return max(1, math.ceil(self.camera_keep_confirmed_m3 / self.voxel_size_m**3 - 1e-9))

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dictionary of every parameter (tuples become lists)."""
        return to_mapping(self)

    @classmethod
    def from_dict(cls, d: Any) -> PreprocessConfig:
        """Rebuild a configuration from :meth:`to_dict`; missing keys take their defaults.

        Raises
        ------
        ValueError
            On an unknown key or an invalid value, naming it.
        """
        return from_mapping(cls, d)
