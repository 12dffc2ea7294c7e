"""Single-view hypothesis generation (paper section 3.4): the exemplar library, its 4-level template tree,
hierarchical chamfer matching and 3D candidates.

Entry points: :func:`generate_candidates` (the job pipeline), :func:`load_library` / :func:`build_library`,
:class:`HypothesisConfig` and :class:`LibraryParams` (every parameter), :class:`CrossViewTable`.

Modules: ``library`` (parameters, presets, the in-memory :class:`Library`, :func:`load_library`),
``build`` (the build algorithm on arrays), ``shards`` (a build's shard folder and its units of work),
``pool`` (local builds in a process pool), ``grid``, ``raster``, ``chamfer``, ``cluster``, ``tree``,
``training``, ``matching``, ``candidates``, ``rigs``. The file format is :mod:`services.io.library`.
"""

from services.hypotheses.build import build_in_memory, build_shard, merge_shards, plan_shards
from services.hypotheses.candidates import Candidates, CrossViewTable, generate_candidates
from services.hypotheses.config import HypothesisConfig
from services.hypotheses.library import PRESETS, Library, LibraryParams, load_library, preset
from services.hypotheses.pool import build_library
from services.hypotheses.rigs import elevations_for_rig
from services.io.library import save_library

__all__ = [
    "PRESETS",
    "Candidates",
    "CrossViewTable",
    "HypothesisConfig",
    "Library",
    "LibraryParams",
    "build_in_memory",
    "build_library",
    "build_shard",
    "elevations_for_rig",
    "generate_candidates",
    "load_library",
    "merge_shards",
    "plan_shards",
    "preset",
    "save_library",
]
