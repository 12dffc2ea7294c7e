"""The exemplar library: parameters, presets and the in-memory form.

A library on disk is a ``.ptlib`` folder (the format: :mod:`services.io.library`);
:func:`load_library` reads one into a :class:`Library`, once per process.
"""

from __future__ import annotations

import math
import os
import threading
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.body.model import DEFAULT_LIMITS, N_DOF, POSE_NAMES
from services.hypotheses.grid import FactorMasks, PoseGrid, StateSpec, angle_states
from services.hypotheses.raster import ExemplarView
from services.io.library import read_arrays, read_header, set_arrays

LEVELS = 4

IntArray = NDArray[np.int64]


def _spec_to_json(spec: StateSpec) -> Any:
    return spec if isinstance(spec, int) else [float(x) for x in spec]


def _spec_from_json(value: Any, name: str) -> StateSpec:
    if isinstance(value, bool):
        raise ValueError(f"states of {name} must be a count or a list of degrees, got {value!r}")
    if isinstance(value, int):
        return value
    if isinstance(value, (list, tuple)) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
        return tuple(float(x) for x in value)
    raise ValueError(f"states of {name} must be a count or a list of degrees, got {value!r}")


@dataclass(frozen=True)
class LibraryParams:
    """Every parameter of a library build; stored in the library and covered by its hash.

    Pose space
    ----------
    states : 13 state specs, in :data:`services.body.model.POSE_NAMES` order
        A count (evenly spaced between the joint limits; 1 is the rest angle) or explicit degrees;
        ``torso_phi`` takes a count of headings over 360 degrees.
    collision_tolerance : float
        ``tolerance`` of :func:`services.body.model.self_collisions`.
    pruning : tuple of str
        Pruning beyond the body model's rules, in order (:mod:`services.hypotheses.pruning`): names
        of :data:`~services.hypotheses.pruning.ARM_RULES` and ``"learned"`` (the plausibility model
        ``occupancy``). Empty (the default) for ``tiny`` and ``default``; left out of
        :meth:`to_dict` when empty, so that those libraries keep their content hash.
    occupancy : dict or None
        The learned plausibility model (:meth:`services.hypotheses.pruning.Occupancy.to_dict`, fitted on
        the training clips with ``posetrellis fit occupancy``), needed with ``"learned"``; left out of
        :meth:`to_dict` when None.

    Rendering
    ---------
    elevations_deg : tuple of float
        One exemplar set per viewing elevation (degrees above the horizon, looking down). At
        matching time each camera uses the set nearest to the elevation of its ray to the person.
    pixels_per_metre : float
        Exemplar scale: the matcher resizes every view so that a metre at the person spans this many
        pixels.
    mesh : (n_eta, n_omega)
        Mesh resolution of each body part for the exemplar silhouettes.

    Exemplars and tree
    ------------------
    exemplar_tau_px : float
        Silhouettes whose symmetric chamfer distance to a cluster leader is at most this are
        grouped under it.
    cluster_dt_cap_px : float
        Cap of the distance images used for clustering (at most 15.9).
    descriptor_block, pca_dims, knn : int
        Candidate proposal for clustering (:mod:`services.hypotheses.cluster`).
    max_template_points : int
        Templates with more contour points keep this many, evenly spread (0: keep all).
    branching : int or None
        Children per tree node; None: the fourth root of the exemplar count, so the four levels
        have about N/b^3, N/b^2, N/b and N nodes.
    level_steps_px : 4 ints
        Translation step of each tree level during matching (coarse to fine).
    tau_px : float
        Truncation of the chamfer distance during matching.

    Thresholds
    ----------
    survival : float
        Probability that the true pose's branch survives the three thresholded levels; each level's
        threshold is the ``1 - (1 - survival) / 3`` quantile of the training distances (union bound).
    threshold_margin : float
        Thresholds are multiplied by ``1 + threshold_margin``.
    n_train, n_validate : int
        Training and held-out samples per elevation set (perspective renders of perturbed grid poses).
    train_distance_m : (near, far)
        Camera distances of the training renders.
    train_root_noise_m : float
        Standard deviation of the root estimate's error in the training samples.

    Build
    -----
    shard_poses : int
        Poses per shard (shards are independent units of work).
    merge_fanout : int
        Inputs per merge: while an elevation set has more shards (or merged groups) than this,
        groups of at most this many are merged into one (a tree merge, each group a unit of
        work), so that no merge clusters more than about ``merge_fanout`` inputs' exemplars. A
        set with at most this many shards is merged in one go (the presets but ``paper``).
    seed : int
    """

    preset: str = "custom"
    states: tuple[StateSpec, ...] = (15, 1, 1, 5, 5, 3, 4, 5, 5, 3, 4, 1, 1)
    collision_tolerance: float = 0.9
    pruning: tuple[str, ...] = ()
    occupancy: dict[str, Any] | None = None
    elevations_deg: tuple[float, ...] = (15.0, 30.0)
    pixels_per_metre: float = 40.0
    mesh: tuple[int, int] = (8, 12)
    exemplar_tau_px: float = 1.0
    cluster_dt_cap_px: float = 8.0
    descriptor_block: int = 4
    pca_dims: int = 24
    knn: int = 24
    max_template_points: int = 160
    branching: int | None = None
    level_steps_px: tuple[int, int, int, int] = (8, 4, 2, 1)
    tau_px: float = 8.0
    survival: float = 0.99
    threshold_margin: float = 0.0
    n_train: int = 1500
    n_validate: int = 300
    train_distance_m: tuple[float, float] = (2.5, 6.0)
    train_root_noise_m: float = 0.04
    shard_poses: int = 20000
    merge_fanout: int = 64
    seed: int = 0

    def __post_init__(self) -> None:
        if len(self.states) != N_DOF:
            raise ValueError(f"states must have {N_DOF} entries ({', '.join(POSE_NAMES)}), got {len(self.states)}")
        object.__setattr__(
            self, "states", tuple(_spec_from_json(_spec_to_json(s), POSE_NAMES[i]) for i, s in enumerate(self.states))
        )
        for i, s in enumerate(self.states):
            angle_states(s, i, DEFAULT_LIMITS)
        object.__setattr__(self, "pruning", tuple(str(x) for x in self.pruning))
        _check_pruning(self)
        object.__setattr__(self, "elevations_deg", tuple(float(e) for e in self.elevations_deg))
        object.__setattr__(self, "mesh", tuple(int(m) for m in self.mesh))
        object.__setattr__(self, "level_steps_px", tuple(int(s) for s in self.level_steps_px))
        object.__setattr__(self, "train_distance_m", tuple(float(d) for d in self.train_distance_m))

        def need(ok: bool, name: str, expected: str) -> None:
            if not ok:
                raise ValueError(f"LibraryParams.{name} must be {expected}, got {getattr(self, name)!r}")

        e = self.elevations_deg
        need(len(e) >= 1 and all(-10.0 <= x <= 80.0 for x in e), "elevations_deg", "one or more angles in [-10, 80]")
        need(len(set(e)) == len(e) and list(e) == sorted(e), "elevations_deg", "distinct and increasing")
        need(0.0 < self.collision_tolerance <= 1.0, "collision_tolerance", "in (0, 1]")
        need(8.0 <= self.pixels_per_metre <= 120.0, "pixels_per_metre", "between 8 and 120")
        need(len(self.mesh) == 2 and self.mesh[0] >= 3 and self.mesh[1] >= 4, "mesh", "(n_eta >= 3, n_omega >= 4)")
        need(self.exemplar_tau_px >= 0, "exemplar_tau_px", ">= 0")
        need(0 < self.cluster_dt_cap_px <= 15.9, "cluster_dt_cap_px", "in (0, 15.9]")
        need(self.descriptor_block >= 1, "descriptor_block", ">= 1")
        need(self.pca_dims >= 2, "pca_dims", ">= 2")
        need(self.knn >= 2, "knn", ">= 2")
        need(self.max_template_points == 0 or self.max_template_points >= 16, "max_template_points", "0 or >= 16")
        need(
            self.branching is None or (isinstance(self.branching, int) and self.branching >= 2),
            "branching",
            "None or an integer >= 2",
        )
        steps = self.level_steps_px
        need(
            len(steps) == LEVELS
            and all(s >= 1 for s in steps)
            and all(steps[i] % steps[i + 1] == 0 and steps[i] >= steps[i + 1] for i in range(LEVELS - 1)),
            "level_steps_px",
            "4 positive steps, each a multiple of the next (e.g. 8, 4, 2, 1)",
        )
        need(self.tau_px > 0, "tau_px", "> 0")
        need(0.5 <= self.survival < 1.0, "survival", "in [0.5, 1)")
        need(self.threshold_margin >= 0, "threshold_margin", ">= 0")
        need(self.n_train >= 20, "n_train", ">= 20")
        need(self.n_validate >= 0, "n_validate", ">= 0")
        d = self.train_distance_m
        need(len(d) == 2 and 0.5 <= d[0] <= d[1], "train_distance_m", "(near, far) metres with 0.5 <= near <= far")
        need(self.train_root_noise_m >= 0, "train_root_noise_m", ">= 0")
        need(self.shard_poses >= 100, "shard_poses", ">= 100")
        need(isinstance(self.merge_fanout, int) and self.merge_fanout >= 2, "merge_fanout", "an integer >= 2")

    # -- derived --------------------------------------------------------------------------------------
    def angle_states(self) -> list[NDArray[np.float64]]:
        """The 13 arrays of angle states, radians."""
        return [angle_states(s, i, DEFAULT_LIMITS) for i, s in enumerate(self.states)]

    def view(self, k: int) -> ExemplarView:
        """The exemplar frame of elevation set ``k``."""
        return ExemplarView.for_scale(math.radians(self.elevations_deg[k]), self.pixels_per_metre)

    @property
    def threshold_quantile(self) -> float:
        return 1.0 - (1.0 - self.survival) / (LEVELS - 1)

    def factor_masks(self) -> FactorMasks | None:
        """The extra pruning of :attr:`pruning` as factor masks (None without any)."""
        if not self.pruning:
            return None
        from services.hypotheses.pruning import occupancy_from_dict, pruning_masks

        occ = occupancy_from_dict(self.occupancy, self.angle_states()) if self.occupancy is not None else None
        return pruning_masks(self.angle_states(), self.pruning, occ)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dictionary of every parameter (``pruning`` and ``occupancy`` only when set)."""
        d = asdict(self)
        d["states"] = [_spec_to_json(s) for s in self.states]
        if not self.pruning:
            del d["pruning"]
        else:
            d["pruning"] = list(self.pruning)
        if self.occupancy is None:
            del d["occupancy"]
        for key in ("elevations_deg", "mesh", "level_steps_px", "train_distance_m"):
            d[key] = list(d[key])
        return d

    @classmethod
    def from_dict(cls, d: Any) -> LibraryParams:
        """Rebuild parameters from :meth:`to_dict`; missing keys take their defaults."""
        if not isinstance(d, dict):
            raise ValueError(f"library parameters must be a JSON object, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown library parameter(s): {', '.join(unknown)}")
        kw = dict(d)
        if "states" in kw:
            if not isinstance(kw["states"], (list, tuple)):
                raise ValueError("LibraryParams.states must be a list of 13 state specs")
            kw["states"] = tuple(_spec_from_json(v, POSE_NAMES[i % N_DOF]) for i, v in enumerate(kw["states"]))
        for key in ("elevations_deg", "mesh", "level_steps_px", "train_distance_m", "pruning"):
            if key in kw:
                if not isinstance(kw[key], (list, tuple)):
                    raise ValueError(f"LibraryParams.{key} must be a list")
                kw[key] = tuple(kw[key])
        return cls(**kw)

    def with_elevations(self, elevations_deg: tuple[float, ...]) -> LibraryParams:
        d = self.to_dict()
        d["elevations_deg"] = sorted(float(e) for e in elevations_deg)
        return LibraryParams.from_dict(d)


def _check_pruning(params: LibraryParams) -> None:
    from services.hypotheses.pruning import ARM_RULES, LEARNED

    unknown = [n for n in params.pruning if n not in ARM_RULES and n != LEARNED]
    if unknown or len(set(params.pruning)) != len(params.pruning):
        names = ", ".join([*ARM_RULES, LEARNED])
        raise ValueError(f"LibraryParams.pruning must be distinct names of {names}, got {params.pruning!r}")
    if (LEARNED in params.pruning) != (params.occupancy is not None):
        raise ValueError("LibraryParams.occupancy must be given exactly when pruning includes 'learned'")
    if params.occupancy is not None:
        from services.hypotheses.pruning import occupancy_from_dict

        occupancy_from_dict(params.occupancy, params.angle_states())


PAPER_OCCUPANCY = Path(__file__).resolve().parent / "occupancy_paper.json"
"""The learned plausibility model of the ``paper`` preset (``posetrellis fit occupancy``, training clips only)."""

PAPER_PRUNING = ("straight_elbow_twist", "forward_gimbal", "wrist_across_back", "learned")


def _paper() -> LibraryParams:
    from services.io.files import read_json

    model = read_json(PAPER_OCCUPANCY)
    return LibraryParams(
        preset="paper",
        states=(15, 3, 3, 6, 6, 6, 6, 6, 6, 6, 6, 3, 3),
        pruning=PAPER_PRUNING,
        occupancy=model["occupancy"],
        elevations_deg=(15.0, 30.0),
        n_train=3000,
        n_validate=500,
        shard_poses=200000,
        merge_fanout=16,
    )


PRESETS: dict[str, LibraryParams] = {
    "tiny": LibraryParams(
        preset="tiny",
        states=(
            12,
            1,
            1,
            (10.0, 60.0, 120.0),
            (-20.0, 20.0, 70.0),
            1,
            (15.0, 90.0),
            (10.0, 60.0, 120.0),
            (-20.0, 20.0, 70.0),
            1,
            (15.0, 90.0),
            1,
            1,
        ),
        elevations_deg=(20.0,),
        n_train=300,
        n_validate=100,
        shard_poses=2000,
    ),
    "default": LibraryParams(preset="default"),
    "paper": _paper(),
}
"""``tiny`` (tests, demo), ``default`` (the benchmark), ``paper`` (the paper's discretisation)."""


def preset(name: str) -> LibraryParams:
    """The named preset, raising ``ValueError`` with the choices otherwise."""
    if name not in PRESETS:
        raise ValueError(f"unknown library preset {name!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[name]


# -- the in-memory library ------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ElevationSet:
    """The exemplars and template tree of one viewing elevation.

    Attributes
    ----------
    index : int
    elevation : float, radians
    view : ExemplarView
    tpl_ptr, tpl_pts : CSR templates of the exemplars (pixels relative to the torso centre)
    ex_ref : (N, 2) int16
    ex_pose : (N,) int64
    member_ptr, members : CSR pose ids per exemplar
    pose_exemplar : (P,) int32
    level_ptr : (5,) int64
    node_tpl : (n_nodes,) int64
    child_ptr, children : CSR children per node
    thresholds : (4,) float64, pixels
        Chamfer threshold per level (the leaf level's is ``inf``: leaves are ranked, not cut).
    info : dict
        The elevation set's header entry (training statistics).
    """

    index: int
    elevation: float
    view: ExemplarView
    tpl_ptr: IntArray
    tpl_pts: NDArray[np.int16]
    ex_ref: NDArray[np.int16]
    ex_pose: IntArray
    member_ptr: IntArray
    members: IntArray
    pose_exemplar: NDArray[np.int32]
    level_ptr: IntArray
    node_tpl: IntArray
    child_ptr: IntArray
    children: IntArray
    thresholds: NDArray[np.float64]
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def n_exemplars(self) -> int:
        return int(self.ex_pose.shape[0])

    @property
    def n_nodes(self) -> int:
        return int(self.node_tpl.shape[0])

    def members_of(self, exemplar: int) -> IntArray:
        """Pose ids grouped by one exemplar."""
        out: IntArray = np.asarray(self.members[self.member_ptr[exemplar] : self.member_ptr[exemplar + 1]])
        return out


@dataclass(frozen=True, eq=False)
class Library:
    """A loaded exemplar library (arrays memory-mapped from the folder, or in memory after a build).

    Attributes
    ----------
    params : LibraryParams
    grid : PoseGrid
    sets : tuple of ElevationSet
        In increasing elevation.
    header : dict
        ``header.json``.
    path : Path or None
    """

    params: LibraryParams
    grid: PoseGrid
    sets: tuple[ElevationSet, ...]
    header: dict[str, Any]
    path: Path | None = None

    @property
    def content_hash(self) -> str:
        return str(self.header["content_hash"])

    @property
    def id(self) -> str:
        """The first 16 hex digits of the content hash."""
        return self.content_hash[:16]

    @property
    def pixels_per_metre(self) -> float:
        return self.params.pixels_per_metre

    @property
    def elevations(self) -> NDArray[np.float64]:
        """(S,) radians."""
        return np.array([s.elevation for s in self.sets])

    @property
    def n_poses(self) -> int:
        return self.grid.n_poses

    @property
    def n_exemplars(self) -> int:
        """Exemplars over all elevation sets."""
        return sum(s.n_exemplars for s in self.sets)

    def nearest_set(self, elevation: float) -> tuple[ElevationSet, float]:
        """The elevation set nearest to ``elevation`` (radians) and the difference (radians)."""
        k = int(np.argmin(np.abs(self.elevations - elevation)))
        return self.sets[k], float(elevation - self.sets[k].elevation)

    def poses(self, ids: IntArray) -> NDArray[np.float64]:
        """View-relative angles ``(n, 13)`` of pose ids."""
        return self.grid.poses(ids)


# -- from the file's arrays ----------------------------------------------------------------------------
def state_table(params: LibraryParams) -> NDArray[np.float64]:
    """(13, max_states) radians, NaN padded: the file's ``state_values``."""
    st = params.angle_states()
    out = np.full((N_DOF, max(len(s) for s in st)), np.nan)
    for i, s in enumerate(st):
        out[i, : len(s)] = s
    return out


def assemble(header: dict[str, Any], arrays: dict[str, NDArray[Any]], path: Path | None = None) -> Library:
    """A :class:`Library` from its header and arrays (loaded or just built)."""
    params = LibraryParams.from_dict(header["params"])
    states = tuple(params.angle_states())
    grid = PoseGrid(states=states, configs=arrays["grid_configs"])
    sets = []
    for k, info in enumerate(header["elevation_sets"]):
        sets.append(
            ElevationSet(
                index=k,
                elevation=math.radians(params.elevations_deg[k]),
                view=params.view(k),
                thresholds=np.array(info["thresholds_px"], dtype=np.float64),
                info=info,
                **set_arrays(arrays, k),
            )
        )
    return Library(params=params, grid=grid, sets=tuple(sets), header=header, path=path)


_CACHE: dict[tuple[str, str], Library] = {}
_CACHE_LOCK = threading.Lock()


def load_library(path: str | os.PathLike[str], verify: bool = False, mmap: bool = True) -> Library:
    """Load a library folder, once per process (later calls return the same object).

    Parameters
    ----------
    path : folder written by :func:`services.io.library.save_library`
    verify : bool
        Recompute the content hash and compare (reads every byte).
    mmap : bool
        Memory-map the arrays (read-only) instead of reading them.

    Raises
    ------
    FileNotFoundError, services.io.files.FormatError
        When the folder is missing, not a library, of another format version, incomplete, or
        (with ``verify``) its content does not match its hash.
    """
    p = Path(path).resolve()
    header = read_header(p)
    key = (str(p), str(header.get("content_hash")))
    with _CACHE_LOCK:
        if key in _CACHE and not verify:
            return _CACHE[key]
    lib = assemble(header, read_arrays(p, header, mmap=mmap, verify=verify), p)
    with _CACHE_LOCK:
        _CACHE[key] = lib
    return lib
