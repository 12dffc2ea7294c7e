"""Model adaptation with texture (paper section 3.7): texels on the superquadrics' own surface coordinates,
texture acquisition from the cameras, a Kalman filter per texel over time, and the choice of when and from
which pose a body part's texture is adapted.

Pure compute: poses, cameras and images in, arrays and frozen records out. See docs/texture.md.
"""

from services.texture.acquire import TexelObservation, acquire
from services.texture.adapt import TrackTexture, choose_frames, part_thresholds
from services.texture.config import TextureConfig
from services.texture.kalman import TexelFilter, kalman_step
from services.texture.texels import TexelGrid, texel_grid, texture_model

__all__ = [
    "TexelFilter",
    "TexelGrid",
    "TexelObservation",
    "TextureConfig",
    "TrackTexture",
    "acquire",
    "choose_frames",
    "kalman_step",
    "part_thresholds",
    "texel_grid",
    "texture_model",
]
