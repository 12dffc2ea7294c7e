"""Image pre-processing (paper section 3.3): background subtraction, volume carving, people, ROIs.

Entry points: :func:`preprocess_chunk` (the job pipeline, chunk by chunk), :class:`Preprocessor`
(frame by frame, same results), :class:`PreprocessConfig` (every parameter).
"""

from services.preprocess.config import PreprocessConfig
from services.preprocess.pipeline import Preprocessor, chunk_bounds, preprocess_chunk
from services.preprocess.results import FramePreprocess, PersonDetection, PersonView

__all__ = [
    "FramePreprocess",
    "PersonDetection",
    "PersonView",
    "PreprocessConfig",
    "Preprocessor",
    "chunk_bounds",
    "preprocess_chunk",
]
