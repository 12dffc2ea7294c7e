"""What pre-processing finds in a frame: people in 3D, and per view their regions of interest.

Person ids are ``0 .. n-1`` within a frame, ordered by the x then the y coordinate of their
position; the later stages keep them (``PersonView.person`` refers to ``PersonDetection.id``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolImage = NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class PersonDetection:
    """One connected voxel component that passed the person tests.

    Attributes
    ----------
    id : int
        ``0 ..`` within the frame, in order of ``position`` x, then y.
    position : (3,) float array, metres, world frame
        Rough root (torso centre) estimate: the centroid of the component's voxels that lie within
        ``PreprocessConfig.upper_body_m`` below its highest voxel (the upper body).
    lower, upper : (3,) float array, metres
        Bounding box of the component's voxels (outer faces of the voxels).
    height_m : float
        Height of the highest voxel's top face above the ground (z = 0).
    n_voxels : int
    """

    id: int
    position: FloatArray
    lower: FloatArray
    upper: FloatArray
    height_m: float
    n_voxels: int

    def to_dict(self) -> dict[str, object]:
        return {
            "id": self.id,
            "position": [float(x) for x in self.position],
            "lower": [float(x) for x in self.lower],
            "upper": [float(x) for x in self.upper],
            "height_m": float(self.height_m),
            "n_voxels": int(self.n_voxels),
        }


@dataclass(frozen=True, eq=False)
class PersonView:
    """One person seen by one camera: where to match, at which scale, and what to match.

    Attributes
    ----------
    person : int
        ``PersonDetection.id``.
    camera : str
    bbox : (u0, v0, w, h) ints, pixels
        Region of interest in the full image (clipped to it; ``w`` or ``h`` is 0 when the person
        projects entirely outside).
    scale : float
        Factor to resize the image by for matching (``cv2.resize`` with ``fx = fy = scale``), so that
        the person appears at the exemplars' size.
    mask : (h, w) bool array
        Improved foreground of this person in the ROI: its voxels projected back.
    edges : (h, w) bool array
        Canny edges of the ROI near the improved mask.
    visible : bool
        Whether at least ``min_visible_fraction`` of the person's voxels project into this image.
    """

    person: int
    camera: str
    bbox: tuple[int, int, int, int]
    scale: float
    mask: BoolImage
    edges: BoolImage
    visible: bool


@dataclass(frozen=True, eq=False)
class FramePreprocess:
    """Pre-processing of one frame (a triplet for the 3-camera rig).

    Attributes
    ----------
    index : int
        Frame index in the sequence.
    people : tuple of PersonDetection
        In id order.
    views : tuple of PersonView
        For each person, one per camera in rig order.
    foreground : dict of str to (H, W) bool array
        Raw background-subtraction masks per camera (after the 2D morphology), full image size.
    timings_ms : dict of str to float
        Milliseconds spent per step (``background``, ``carve``, ``people``, ``update``, ``views``,
        ``total``), ``total_cpu`` (CPU time of the calling thread for the frame: what the frame costs
        on a loaded machine); the first frame of a chunk also has ``warmup`` (seeding and warm-up)
        and, from :func:`preprocess_chunk`, ``grid`` (building the voxel grid's projection, 0 when
        it was cached).
    cameras_used : tuple of str
        The cameras that took part in the carving of this frame (the others had a failed mask or
        disagreed with the rest).
    """

    index: int
    people: tuple[PersonDetection, ...]
    views: tuple[PersonView, ...]
    foreground: dict[str, BoolImage]
    timings_ms: dict[str, float] = field(default_factory=dict)
    cameras_used: tuple[str, ...] = ()

    def views_of(self, person: int) -> tuple[PersonView, ...]:
        """The views of one person, in rig order."""
        return tuple(v for v in self.views if v.person == person)

    def improved_mask(self, camera: str, shape: tuple[int, int]) -> BoolImage:
        """(H, W) bool: the union of every person's improved mask in one camera's full image."""
        out = np.zeros(shape, dtype=bool)
        for v in self.views:
            if v.camera != camera:
                continue
            u0, v0, w, h = v.bbox
            if w and h:
                out[v0 : v0 + h, u0 : u0 + w] |= v.mask
        return out
