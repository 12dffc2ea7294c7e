"""The hierarchical partitioned annealed particle filter (PAPF; Deutscher & Reid, IJCV 2005), the paper's baseline.

A person's state is the 13-DOF pose and the root (the torso centre), 16 numbers: ``x[:13]`` the
angles of :data:`services.body.model.POSE_NAMES` (radians), ``x[13:]`` the root (metres, world
frame). Per frame the filter runs one annealing layer per partition of the state, in the order of the
body's hierarchy (:data:`PARTITIONS`: the root and the torso first, then the head, then each arm), as
Deutscher & Reid's hierarchical partitioning does. At layer ``m`` (partition ``k``):

1. **diffuse** partition ``k`` of every particle with Gaussian noise (:func:`diffuse`), the other
   partitions unchanged;
2. **weight** every particle by ``p(O | x) ** beta_m`` (:func:`weights`), ``p(O | x)`` the observation
   likelihood the caller gives (in the pipeline: the shape likelihood of Eq. 4 that verification uses);
3. choose ``beta_m`` from the **survival rate** (:func:`anneal_beta`): the largest ``beta`` at which
   ``alpha = D / N`` is still the configured rate, with ``D = 1 / sum(w_i ** 2)`` the effective number
   of particles of the normalised weights (Deutscher & Reid's adaptive schedule, their alpha = 0.5);
4. **resample** (systematic resampling, :func:`resample`) before the next layer.

The frame's estimate is the weighted mean of the last layer's particles (the torso heading as a
circular mean, :func:`estimate`); the resampled particles carry over to the next frame.

**The diffusion covariance** comes from the motion model's training data: partition ``k``'s noise is
the Gaussian of Eq. 10 fitted on the training clips (:class:`services.temporal.motion.MotionModel`,
``posetrellis fit motion``) for the same group of the state (the root and torso Gaussians side by side
for the first partition, the head's, the arm Gaussian for each arm), at the sequence's frame rate,
times ``diffusion_scale ** 2``; its mean (the fitted drift) is added as well. After ``n`` frames without
an update (a person missed in between) the noise is ``n`` frames of it, mean and covariance times
``n``: what the filter, diffusing once per frame, would have spread to without evidence. With more than
one layer per partition (``layers_per_partition``), later layers of the same partition diffuse with the
covariance times the survival rate per layer (the narrowing of Deutscher & Reid's annealing). Angles are clipped to the
body model's joint limits after a diffusion; the torso heading wraps.

Everything random comes from the ``numpy.random.Generator`` the caller passes (in the pipeline seeded
from the job's seed, the track and the frame), so the same inputs give the same particles.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.body.model import DEFAULT_LIMITS, N_DOF, wrap_angle
from services.temporal.motion import HEAD, LEFT_ARM, RIGHT_ARM, TORSO, MotionModel
from services.validation import check_fields, from_mapping, need, to_mapping

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

STATE_DIM = N_DOF + 3
"""A particle: 13 angles (radians), then the root (metres)."""

ROOT = (13, 14, 15)

PARTITIONS: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("root_torso", (*ROOT, *TORSO)),
    ("head", HEAD),
    ("left_arm", LEFT_ARM),
    ("right_arm", RIGHT_ARM),
)
"""The partitions of the state, in annealing order (the body hierarchy): name and state indices."""

LogLikelihood = Callable[[FloatArray, FloatArray], FloatArray]
"""``f(poses (N, 13), roots (N, 3)) -> (N,)`` natural-log observation likelihoods (``-inf`` allowed)."""


@dataclass(frozen=True)
class PapfConfig:
    """Parameters of the particle filter baseline.

    Attributes
    ----------
    particles : int
        Particles per layer (the paper's 200).
    layers_per_partition : int
        Annealing layers per partition; the paper's 4 layers are one per partition of :data:`PARTITIONS`.
    survival_rate : float
        Deutscher & Reid's particle survival rate ``alpha`` that sets each layer's ``beta`` (0.5).
    diffusion_scale : float
        Factor on the standard deviations of the motion model's Gaussians used as diffusion noise.
    max_gap_frames : int
        Frames a track (its particles) survives without its person being found.
    takeover_m : float
        Metres: a new track of a person already started takes over the filter of a live track not
        found in its frame whose last root lies this close (pre-processing split one person into two
        tracks), before it looks for a dormant one.
    """

    _config_prefix: ClassVar[str] = "papf"

    particles: int = 200
    layers_per_partition: int = 1
    survival_rate: float = 0.5
    diffusion_scale: float = 1.0
    max_gap_frames: int = 20
    takeover_m: float = 1.0

    def __post_init__(self) -> None:
        check_fields(self)
        need(self, self.particles >= 2, "particles", "an integer of at least 2")
        need(self, self.layers_per_partition >= 1, "layers_per_partition", "a positive integer")
        need(self, 0.0 < self.survival_rate < 1.0, "survival_rate", "between 0 and 1 (exclusive)")
        need(self, self.diffusion_scale > 0, "diffusion_scale", "positive")
        need(self, self.max_gap_frames >= 0, "max_gap_frames", "a non-negative integer")
        need(self, self.takeover_m >= 0, "takeover_m", "non-negative (metres)")

    @property
    def layers(self) -> int:
        """Annealing layers per frame."""
        return self.layers_per_partition * len(PARTITIONS)

    def to_dict(self) -> dict[str, Any]:
        return to_mapping(self)

    @classmethod
    def from_dict(cls, d: Any) -> PapfConfig:
        return from_mapping(cls, d)


@dataclass(frozen=True, eq=False)
class Partition:
    """One partition's diffusion: a Gaussian on the change of state indices ``dims``."""

    name: str
    dims: tuple[int, ...]
    mean: FloatArray
    cov: FloatArray


@dataclass(frozen=True, eq=False)
class FrameFilter:
    """One frame of the filter.

    Attributes
    ----------
    particles : (N, 16) float array
        After the last layer's resampling (what the next frame starts from).
    estimate : (16,) float array
        The weighted mean of the last layer's particles.
    betas : (L,) float array
        Each layer's ``beta``.
    survival : (L,) float array
        Each layer's survival rate ``D / N`` at its ``beta``.
    """

    particles: FloatArray
    estimate: FloatArray
    betas: FloatArray
    survival: FloatArray
    log_likelihood: FloatArray = field(default_factory=lambda: np.zeros(0))
    """(N,) the last layer's log-likelihoods of the particles before its resampling."""


def partitions(
    motion: MotionModel, frames_apart: int = 1, fps: float | None = None, scale: float = 1.0
) -> tuple[Partition, ...]:
    """The diffusion of each partition of :data:`PARTITIONS` from the motion model (see the module docstring).

    Parameters
    ----------
    motion : MotionModel
    frames_apart : int
        Frames since the particles were last updated (a person missed in between): that many frames of
        per-frame diffusion, mean and covariance times ``frames_apart``.
    fps : float, optional
        The sequence's frame rate; default the model's.
    scale : float
        Factor on the standard deviations (``diffusion_scale``).
    """
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be positive, got {scale!r}")
    if isinstance(frames_apart, bool) or int(frames_apart) != frames_apart or frames_apart < 1:
        raise ValueError(f"frames_apart must be a positive integer, got {frames_apart!r}")
    steps = float(frames_apart)
    g = motion.scaled(1, fps).groups

    def block(*gs: Any) -> tuple[FloatArray, FloatArray]:
        mean = np.concatenate([x.mean for x in gs])
        cov = np.zeros((len(mean), len(mean)))
        k = 0
        for x in gs:
            n = len(x.mean)
            cov[k : k + n, k : k + n] = x.cov
            k += n
        return mean * steps, cov * (steps * scale**2)

    blocks = {
        "root_torso": block(g["root"], g["torso"]),
        "head": block(g["head"]),
        "left_arm": block(g["arm"]),
        "right_arm": block(g["arm"]),
    }
    return tuple(Partition(name, dims, *blocks[name]) for name, dims in PARTITIONS)


def clip_to_limits(particles: ArrayLike) -> FloatArray:
    """Particles ``(N, 16)`` with the torso heading wrapped and the other angles clipped to the joint limits."""
    x = np.array(particles, dtype=np.float64).reshape(-1, STATE_DIM)
    x[:, 0] = wrap_angle(x[:, 0])
    x[:, 1:N_DOF] = np.clip(x[:, 1:N_DOF], DEFAULT_LIMITS[1:, 0], DEFAULT_LIMITS[1:, 1])
    return x


def diffuse(particles: ArrayLike, partition: Partition, rng: np.random.Generator, shrink: float = 1.0) -> FloatArray:
    """``particles (N, 16)`` with partition's dimensions moved by Gaussian noise (covariance times ``shrink``)."""
    x = np.array(particles, dtype=np.float64).reshape(-1, STATE_DIM)
    dims = list(partition.dims)
    noise = rng.multivariate_normal(partition.mean, partition.cov * shrink, size=x.shape[0], method="cholesky")
    x[:, dims] += noise
    return clip_to_limits(x)


def weights(log_likelihood: ArrayLike, beta: float) -> FloatArray:
    """Normalised weights ``p ** beta`` of log-likelihoods ``(N,)``; uniform when none is finite."""
    ll = np.asarray(log_likelihood, dtype=np.float64).reshape(-1)
    if ll.size == 0:
        raise ValueError("weights need at least one particle")
    if not beta >= 0:
        raise ValueError(f"beta must be non-negative, got {beta!r}")
    ok = np.isfinite(ll)
    if not ok.any():
        return np.full(ll.shape, 1.0 / ll.size)
    w = np.zeros(ll.shape)
    w[ok] = np.exp(beta * (ll[ok] - ll[ok].max()))
    out: FloatArray = w / w.sum()
    return out


def survival_rate(w: ArrayLike) -> float:
    """Deutscher & Reid's particle survival rate ``D / N``, ``D = 1 / sum(w ** 2)`` of normalised weights."""
    a = np.asarray(w, dtype=np.float64).reshape(-1)
    return float(1.0 / np.sum(a * a) / a.size)


def anneal_beta(log_likelihood: ArrayLike, rate: float, beta_max: float = 1e6, iterations: int = 80) -> float:
    """The layer's ``beta``: the largest at which the survival rate of ``p ** beta`` is still ``rate``.

    The survival rate falls from 1 at ``beta = 0`` as ``beta`` grows; bisection on ``log beta``. When
    even ``beta_max`` keeps the rate (particles of equal likelihood), ``beta_max``.
    """
    if not 0.0 < rate < 1.0:
        raise ValueError(f"rate must lie between 0 and 1, got {rate!r}")
    ll = np.asarray(log_likelihood, dtype=np.float64).reshape(-1)
    if survival_rate(weights(ll, beta_max)) >= rate:
        return float(beta_max)
    lo, hi = -30.0, float(np.log(beta_max))
    if survival_rate(weights(ll, float(np.exp(lo)))) < rate:
        return float(np.exp(lo))
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if survival_rate(weights(ll, float(np.exp(mid)))) >= rate:
            lo = mid
        else:
            hi = mid
    return float(np.exp(lo))


def resample(w: ArrayLike, rng: np.random.Generator) -> IntArray:
    """Systematic resampling: ``N`` indices, particle ``i`` taken ``floor(N w_i)`` or ``ceil(N w_i)`` times.

    One uniform offset ``u`` in ``[0, 1)``; index ``j`` takes the particle whose cumulative weight
    interval holds ``(j + u) / N``. :func:`resample_reference` is the same by an explicit loop.
    """
    a = np.asarray(w, dtype=np.float64).reshape(-1)
    _check_weights(a)
    n = a.size
    u = float(rng.random())
    cum = np.cumsum(a)
    cum[-1] = 1.0
    out: IntArray = np.searchsorted(cum, (np.arange(n) + u) / n, side="right").astype(np.int64)
    return np.minimum(out, n - 1)


def resample_reference(w: ArrayLike, u: float) -> IntArray:
    """:func:`resample` with the offset ``u`` given, by walking the cumulative weights one particle at a time."""
    a = np.asarray(w, dtype=np.float64).reshape(-1)
    _check_weights(a)
    n = a.size
    out = np.zeros(n, dtype=np.int64)
    i, c = 0, float(a[0])
    for j in range(n):
        t = (j + u) / n
        while t >= c and i < n - 1:
            i += 1
            c += float(a[i])
        out[j] = i
    return out


def _check_weights(a: FloatArray) -> None:
    if a.size == 0 or not np.all(np.isfinite(a)) or np.any(a < 0) or abs(a.sum() - 1.0) > 1e-6:
        raise ValueError("weights must be finite, non-negative and sum to 1")


def estimate(particles: ArrayLike, w: ArrayLike) -> FloatArray:
    """The weighted mean ``(16,)`` of particles ``(N, 16)``; the torso heading as a circular mean."""
    x = np.asarray(particles, dtype=np.float64).reshape(-1, STATE_DIM)
    a = np.asarray(w, dtype=np.float64).reshape(-1)
    if a.shape[0] != x.shape[0]:
        raise ValueError(f"one weight per particle: {x.shape[0]} particles, {a.shape[0]} weights")
    out: FloatArray = a @ x
    out[0] = float(np.arctan2(a @ np.sin(x[:, 0]), a @ np.cos(x[:, 0])))
    return out


def initial_particles(pose: ArrayLike, root: ArrayLike, n: int) -> FloatArray:
    """``n`` particles ``(n, 16)`` all at one pose ``(13,)`` and root ``(3,)`` (the filter's initialisation)."""
    p = np.asarray(pose, dtype=np.float64).reshape(-1)
    r = np.asarray(root, dtype=np.float64).reshape(-1)
    if p.shape != (N_DOF,) or r.shape != (3,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(r))):
        raise ValueError(f"an initial pose needs 13 finite angles and a finite 3D root, got {p.shape} and {r.shape}")
    return clip_to_limits(np.tile(np.concatenate([p, r]), (int(n), 1)))


def papf_frame(
    particles: ArrayLike,
    log_likelihood: LogLikelihood,
    parts: tuple[Partition, ...],
    config: PapfConfig,
    rng: np.random.Generator,
) -> FrameFilter:
    """One frame of the filter (the module docstring's steps) from the previous frame's particles ``(N, 16)``.

    Parameters
    ----------
    particles : (N, 16) float array
        The previous frame's resampled particles (or :func:`initial_particles`).
    log_likelihood : callable
        ``f(poses (N, 13), roots (N, 3)) -> (N,)`` of this frame's observations.
    parts : tuple of Partition
        :func:`partitions` for the time since ``particles``.
    config : PapfConfig
    rng : numpy Generator
    """
    x = np.asarray(particles, dtype=np.float64).reshape(-1, STATE_DIM)
    if x.shape[0] < 2:
        raise ValueError(f"the filter needs at least 2 particles, got {x.shape[0]}")
    betas, surv = [], []
    w = np.full(x.shape[0], 1.0 / x.shape[0])
    ll = np.zeros(x.shape[0])
    layers = [(p, j) for p in parts for j in range(config.layers_per_partition)]
    for k, (part, j) in enumerate(layers):
        x = diffuse(x, part, rng, config.survival_rate**j)
        ll = np.asarray(log_likelihood(x[:, :N_DOF], x[:, N_DOF:]), dtype=np.float64).reshape(-1)
        if ll.shape != (x.shape[0],):
            raise ValueError(f"the likelihood must give one value per particle, got shape {ll.shape}")
        beta = anneal_beta(ll, config.survival_rate)
        w = weights(ll, beta)
        betas.append(beta)
        surv.append(survival_rate(w))
        if k < len(layers) - 1:
            x = x[resample(w, rng)]
    est = estimate(x, w)
    x = x[resample(w, rng)]
    return FrameFilter(x, est, np.array(betas), np.array(surv), ll)


class ParticleFilter:
    """The filter as a stateful object over :func:`papf_frame`: holds the particles between frames.

    Parameters
    ----------
    particles : (N, 16) float array
        Where it starts (:func:`initial_particles`).
    motion : MotionModel
        At the sequence's frame rate; its Gaussians are the diffusion.
    config : PapfConfig
    """

    def __init__(self, particles: ArrayLike, motion: MotionModel, config: PapfConfig) -> None:
        self.particles = np.asarray(particles, dtype=np.float64).reshape(-1, STATE_DIM).copy()
        self.motion = motion
        self.config = config

    def step(self, log_likelihood: LogLikelihood, rng: np.random.Generator, frames_apart: int = 1) -> FrameFilter:
        """One frame: the particles move on; returns the frame (its estimate)."""
        parts = partitions(self.motion, frames_apart, scale=self.config.diffusion_scale)
        out = papf_frame(self.particles, log_likelihood, parts, self.config, rng)
        self.particles = out.particles
        return out
