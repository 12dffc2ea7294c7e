"""Parameters of texture adaptation (``st-det-pred``; stored with every result)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from services.validation import check_fields, from_mapping, need, to_mapping


@dataclass(frozen=True)
class TextureConfig:
    """How textures are acquired, filtered and adapted.

    Attributes
    ----------
    texels : (int, int)
        Texels per superquadric along latitude ``eta`` and longitude ``omega`` (cell centres of a regular
        grid in the surface coordinates). Verification's mesh cells each take the mean of the known texels
        inside them (:func:`services.texture.texels.texture_model`), so a multiple of the mesh's cells
        (``verify.mesh`` minus one latitude, times the longitudes) gives every cell its texels.
    occluder_mesh : (int, int)
        Latitudes and longitudes per superquadric of the posed mesh that rays are cast against to reject
        self-occluded texels (Open3D's ``RaycastingScene``).
    occlusion_tolerance_m : float
        A texel is hidden when the ray from the camera centre hits the model more than this before it.
    min_cos : float
        A camera samples a texel only where the cosine between its surface normal and the ray to the camera
        is at least this (grazing views smear colours).
    history : int
        Adaptation looks at this many poses of the optimal trajectory (the paper's last five).
    settle_frames : int
        How many frames behind the trellis's newest frame those poses end: 0 (the paper) takes the last
        ``history`` on-line poses; ``s`` takes the ``history`` poses ending ``s`` frames back, which ``s``
        later frames of evidence have settled (a track's first on-line poses are often the pose turned by
        180 degrees, which the trellis leaves a few frames later; a texture acquired from them holds the
        trajectory there). The frame's images are read again for it.
    adapt_quantile : float
        A part adapts from a pose whose part fits at least as well as this quantile of the true pose's fit
        on the training data (the fitted per-part gammas; 0.5: as well as the median true pose).
    process_var : float
        The per-texel Kalman filter's process noise per frame (normalised RGB squared): how fast the
        texture may change (clothes turning, light).
    measurement_var : float
        Its measurement noise (normalised RGB squared).
    adapt_texture : bool
        Adapt and use the texture (False: the trajectory is shape-only, as ``s-det-pred``).
    """

    _config_prefix: ClassVar[str] = "texture"

    texels: tuple[int, int] = (14, 24)
    occluder_mesh: tuple[int, int] = (16, 24)
    occlusion_tolerance_m: float = 0.01
    min_cos: float = 0.2
    history: int = 5
    settle_frames: int = 0
    adapt_quantile: float = 0.5
    process_var: float = 1e-4
    measurement_var: float = 4e-4
    adapt_texture: bool = True

    def __post_init__(self) -> None:
        check_fields(self)
        need(self, all(t >= 2 for t in self.texels), "texels", "two integers of at least 2")
        need(self, all(m >= 3 for m in self.occluder_mesh), "occluder_mesh", "two integers of at least 3")
        need(self, self.occlusion_tolerance_m > 0, "occlusion_tolerance_m", "positive")
        need(self, 0 <= self.min_cos < 1, "min_cos", "in [0, 1)")
        need(self, self.history >= 1, "history", "a positive integer")
        need(self, self.settle_frames >= 0, "settle_frames", ">= 0")
        need(self, 0 < self.adapt_quantile < 1, "adapt_quantile", "in (0, 1)")
        need(self, self.process_var >= 0, "process_var", ">= 0")
        need(self, self.measurement_var > 0, "measurement_var", "positive")

    @property
    def remembered(self) -> int:
        """Frames a track's texture state remembers: the candidates and the frames that settle them."""
        return self.history + self.settle_frames

    def to_dict(self) -> dict[str, Any]:
        return to_mapping(self)

    @classmethod
    def from_dict(cls, d: Any) -> TextureConfig:
        return from_mapping(cls, d)
