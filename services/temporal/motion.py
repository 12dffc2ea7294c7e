"""The motion model of paper Eq. 10: Gaussians on frame-to-frame changes of the pose and the root.

``p(pi_t | pi_t-1)`` is the product of five Gaussians on the changes from one frame to the next:
of the root position (the torso centre, metres), of the torso angles ``(phi, theta, psi)``, of the
head angles ``(phi, psi)`` and of each arm's four angles ``(shoulder phi, theta, psi, elbow
theta)``. The two arms share one Gaussian: the body model's arm angles are mirror-symmetric
(:mod:`services.body.model`: the right shoulder is ``Rx(-phi) Ry(-theta) Rz(-psi)``), so a left
and a right arm doing the same movement have the same angle changes, and the fit pools both arms'
changes as samples of one distribution.

Choices (documented in ``docs/temporal.md``):

* **Full covariance** within each group (the torso's turn and bend, the shoulder's three angles
  move together); groups are independent, as in the paper.
* **The root's horizontal change is isotropic**: mean zero, one variance for x and y, no
  covariance with the vertical change. A scene's people walk in any direction, while a clip's
  performer walks along the capture volume's axes; the maximum-likelihood fit within this
  rotation-invariant family (about the vertical) pools ``dx`` and ``dy``. The vertical change
  keeps its own mean and variance.
* **The torso heading change is wrapped** to ``(-pi, pi]`` before it is evaluated or fitted, so a
  turn from 179 to -179 degrees is a change of 2 degrees.
* **Frame rate**: a model is fitted at one frame rate (``fps``) and stores, per group, the exponent
  ``alpha`` of the law ``Sigma(dt) = Sigma(dt0) (dt / dt0) ** alpha`` (means scale with
  ``dt / dt0``), fitted from the same clips retargeted at several rates
  (:func:`fit_fps_exponents`). :meth:`MotionModel.at_fps` and the ``frames_apart`` argument (a gap
  of several frames) use this law. On the training clips ``alpha`` is close to 2: over 1/30 to
  1/5 s the changes are mostly constant-velocity (std proportional to the interval), not a random
  walk (variance proportional to it).

The model also carries the Kalman filter's process noise for the root (fitted on the same clips,
:func:`services.temporal.kalman.fit_process_std`), so that one artifact describes the motion.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.body.model import N_DOF, as_poses
from services.motion.track import BodyMotion

FloatArray = NDArray[np.float64]

FORMAT = "posetrellis-motion-model"
FORMAT_VERSION = 1

GROUPS: tuple[str, ...] = ("root", "torso", "head", "arm")
"""The Gaussians of Eq. 10 (``arm`` serves both arms)."""

GROUP_NAMES: dict[str, tuple[str, ...]] = {
    "root": ("x", "y", "z"),
    "torso": ("torso_phi", "torso_theta", "torso_psi"),
    "head": ("head_phi", "head_psi"),
    "arm": ("shoulder_phi", "shoulder_theta", "shoulder_psi", "elbow_theta"),
}
"""The components of each group's change (metres for ``root``, radians for the others)."""

TORSO = (0, 1, 2)
HEAD = (11, 12)
LEFT_ARM = (3, 4, 5, 6)
RIGHT_ARM = (7, 8, 9, 10)


def wrap_delta(a: ArrayLike) -> FloatArray:
    """Angle changes wrapped to ``(-pi, pi]`` (radians)."""
    out: FloatArray = np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2 * np.pi)
    return out


@dataclass(frozen=True, eq=False)
class Gaussian:
    """One group's Gaussian on changes per frame interval.

    Attributes
    ----------
    mean : (k,) float array
    cov : (k, k) float array, symmetric positive definite
    n : int
        Number of samples it was fitted on (0 when not fitted).
    """

    mean: FloatArray
    cov: FloatArray
    n: int = 0

    def __post_init__(self) -> None:
        m = np.array(self.mean, dtype=np.float64).reshape(-1)
        c = np.array(self.cov, dtype=np.float64)
        k = m.shape[0]
        if k == 0 or c.shape != (k, k) or not (np.all(np.isfinite(m)) and np.all(np.isfinite(c))):
            raise ValueError(f"a Gaussian needs a finite mean (k,) and covariance (k, k), got {m.shape} and {c.shape}")
        if not np.allclose(c, c.T, rtol=1e-9, atol=1e-15):
            raise ValueError("covariance must be symmetric")
        c = 0.5 * (c + c.T)
        try:
            np.linalg.cholesky(c)
        except np.linalg.LinAlgError:
            raise ValueError("covariance must be positive definite") from None
        m.setflags(write=False)
        c.setflags(write=False)
        object.__setattr__(self, "mean", m)
        object.__setattr__(self, "cov", c)
        if self.n < 0:
            raise ValueError(f"n must be non-negative, got {self.n}")

    @property
    def std(self) -> FloatArray:
        """(k,) float array: the marginal standard deviations."""
        out: FloatArray = np.sqrt(np.diag(self.cov))
        return out

    def scaled(self, ratio: float, alpha: float) -> Gaussian:
        """The Gaussian for an interval ``ratio`` times as long: mean times ``ratio``, cov times ``ratio ** alpha``."""
        return Gaussian(self.mean * ratio, self.cov * ratio**alpha, self.n)

    def to_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.tolist(), "cov": self.cov.tolist(), "n": int(self.n)}

    @classmethod
    def from_dict(cls, d: Any) -> Gaussian:
        if not isinstance(d, Mapping) or "mean" not in d or "cov" not in d:
            raise ValueError("a Gaussian needs 'mean' and 'cov'")
        return cls(np.asarray(d["mean"], dtype=np.float64), np.asarray(d["cov"], dtype=np.float64), int(d.get("n", 0)))


@dataclass(frozen=True, eq=False)
class MotionModel:
    """The fitted motion model (Eq. 10) at one frame rate.

    Attributes
    ----------
    fps : float, Hz
        The frame rate the Gaussians describe (one frame interval is ``1 / fps`` s).
    groups : dict of str to Gaussian
        :data:`GROUPS`: ``root`` (3, metres), ``torso`` (3, radians), ``head`` (2), ``arm`` (4).
    exponents : dict of str to float
        Per group, ``alpha`` of ``Sigma(dt) ~ dt ** alpha`` (see the module docstring).
    root_process_std : (2,) float array, m s^-1.5
        Horizontal and vertical process noise of the root's constant-velocity Kalman filter
        (the square root of the white-noise acceleration's spectral density).
    provenance : dict
        How it was made: ``clips``, ``frames``, ``command``, ``date`` and the frame-rate study.
    """

    fps: float
    groups: dict[str, Gaussian]
    exponents: dict[str, float] = field(default_factory=lambda: dict.fromkeys(GROUPS, 2.0))
    root_process_std: FloatArray = field(default_factory=lambda: np.array([1.0, 0.3]))
    provenance: dict[str, Any] = field(default_factory=dict)
    root_body: Gaussian | None = None
    """The root's horizontal change in the body's own frame (forward, to the left), metres per frame
    interval, from the heading of the earlier pose: people walk forwards, seldom sideways or
    backwards, which tells a pose from the same pose turned by 180 degrees. Used by
    :meth:`body_frame_log_ratio`; None in models fitted without it."""
    _w: _Whitening = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"fps must be a positive frame rate in Hz, got {self.fps!r}")
        if set(self.groups) != set(GROUPS) or set(self.exponents) != set(GROUPS):
            raise ValueError(
                f"groups and exponents must name {', '.join(GROUPS)}, "
                f"got {', '.join(self.groups)} and {', '.join(self.exponents)}"
            )
        for g in GROUPS:
            k = len(GROUP_NAMES[g])
            if self.groups[g].mean.shape != (k,):
                raise ValueError(f"group {g!r} must have {k} components, got {self.groups[g].mean.shape[0]}")
            a = self.exponents[g]
            if not (np.isfinite(a) and 0 < a <= 3):
                raise ValueError(f"exponent of {g!r} must lie in (0, 3], got {a!r}")
        if self.root_body is not None and self.root_body.mean.shape != (2,):
            raise ValueError(f"root_body must have 2 components (forward, left), got {self.root_body.mean.shape[0]}")
        q = np.array(self.root_process_std, dtype=np.float64).reshape(-1)
        if q.shape != (2,) or not np.all(np.isfinite(q)) or np.any(q <= 0):
            raise ValueError(f"root_process_std must be 2 positive numbers (horizontal, vertical), got {q}")
        q.setflags(write=False)
        object.__setattr__(self, "root_process_std", q)
        object.__setattr__(self, "groups", {g: self.groups[g] for g in GROUPS})
        object.__setattr__(self, "exponents", {g: float(self.exponents[g]) for g in GROUPS})
        object.__setattr__(self, "_w", _whitening(self))

    # -- frame rates --------------------------------------------------------------------------
    def interval_ratio(self, frames_apart: int = 1, fps: float | None = None) -> float:
        """How many of this model's frame intervals ``frames_apart`` frames at ``fps`` (default ``self.fps``) span."""
        if isinstance(frames_apart, bool) or int(frames_apart) != frames_apart or frames_apart < 1:
            raise ValueError(f"frames_apart must be a positive integer, got {frames_apart!r}")
        rate = self.fps if fps is None else float(fps)
        if not (np.isfinite(rate) and rate > 0):
            raise ValueError(f"fps must be a positive frame rate in Hz, got {fps!r}")
        return float(frames_apart) * self.fps / rate

    def scaled(self, frames_apart: int = 1, fps: float | None = None) -> MotionModel:
        """The model whose one frame interval spans ``frames_apart`` frames at ``fps``.

        Its ``fps`` is ``1 / interval`` (for 2 frames apart at 20 fps: a 10 fps model).
        """
        r = self.interval_ratio(frames_apart, fps)
        if r == 1.0:
            return self
        groups = {g: self.groups[g].scaled(r, self.exponents[g]) for g in GROUPS}
        body = None if self.root_body is None else self.root_body.scaled(r, self.exponents["root"])
        return replace(self, fps=self.fps / r, groups=groups, root_body=body)

    def at_fps(self, fps: float) -> MotionModel:
        """The model for frame-to-frame changes at another frame rate (the stored exponents' law)."""
        out = self.scaled(1, fps)
        if out is self:
            return self
        prov = dict(self.provenance)
        prov["rescaled"] = {"from_fps": self.fps, "to_fps": float(fps), "law": "Sigma ~ dt**alpha, mean ~ dt"}
        return replace(out, fps=float(fps), provenance=prov)

    # -- densities --------------------------------------------------------------------------
    def transition_log_prob(
        self,
        poses_a: ArrayLike,
        roots_a: ArrayLike,
        poses_b: ArrayLike,
        roots_b: ArrayLike,
        frames_apart: int = 1,
        fps: float | None = None,
    ) -> FloatArray:
        """``log p(pi_b | pi_a)`` (Eq. 10) for every pair of a pose at one frame and one ``frames_apart`` later.

        Parameters
        ----------
        poses_a : (A, 13) float array, radians
        roots_a : (A, 3) float array, metres, world frame (the torso centre)
        poses_b : (B, 13) float array, radians
        roots_b : (B, 3) float array, metres
        frames_apart : int
            Frames between a and b (a gap in the detections: the law of ``at_fps``).
        fps : float, optional
            Frame rate of the sequence; default the model's.

        Returns
        -------
        (A, B) float array
            Normalised log densities (nats) of the change from each ``a`` to each ``b``.
        """
        Pa, Xa = as_poses(poses_a, roots_a)
        Pb, Xb = as_poses(poses_b, roots_b)
        return _pair_log_prob(self.scaled(frames_apart, fps), Pa, Xa, Pb, Xb)

    def body_frame_log_ratio(
        self,
        poses_a: ArrayLike,
        roots_a: ArrayLike,
        roots_b: ArrayLike,
        frames_apart: int = 1,
        fps: float | None = None,
    ) -> FloatArray:
        """``(A, B)`` nats to add to :meth:`transition_log_prob` to take the root's horizontal change in the body frame.

        Eq. 10's root term treats the horizontal change as isotropic, ``N(0, h I)`` in the world; this
        is ``log N(R(-phi_a) d; root_body) - log N(d; 0, h I)`` with ``d`` the horizontal change
        from ``a`` to ``b`` and ``phi_a`` the heading of ``a``: added to Eq. 10 it replaces the
        isotropic horizontal term by :attr:`root_body`. Zero where the model has no ``root_body``.
        """
        Pa, Xa = as_poses(poses_a, roots_a)
        Xb = np.asarray(roots_b, dtype=np.float64).reshape(-1, 3)
        m = self.scaled(frames_apart, fps)
        if m.root_body is None:
            return np.zeros((Pa.shape[0], Xb.shape[0]))
        h = float(m.groups["root"].cov[0, 0])
        dx = Xb[None, :, 0] - Xa[:, None, 0]
        dy = Xb[None, :, 1] - Xa[:, None, 1]
        c, s_ = np.cos(Pa[:, 0])[:, None], np.sin(Pa[:, 0])[:, None]
        f = c * dx + s_ * dy - m.root_body.mean[0]
        lat = -s_ * dx + c * dy - m.root_body.mean[1]
        inv = np.linalg.inv(m.root_body.cov)
        q = inv[0, 0] * f * f + 2.0 * inv[0, 1] * f * lat + inv[1, 1] * lat * lat
        body = -0.5 * q - 0.5 * float(np.linalg.slogdet(2 * np.pi * m.root_body.cov)[1])
        iso = -0.5 * (dx * dx + dy * dy) / h - np.log(2 * np.pi * h)
        out: FloatArray = body - iso
        return out

    def delta_log_prob(self, pose_deltas: ArrayLike, root_deltas: ArrayLike) -> FloatArray:
        """``(N,)`` log densities of changes ``(N, 13)`` radians and ``(N, 3)`` metres (the heading change wrapped)."""
        D = np.asarray(pose_deltas, dtype=np.float64)
        R = np.asarray(root_deltas, dtype=np.float64)
        if D.ndim != 2 or D.shape[1] != N_DOF or R.shape != (D.shape[0], 3):
            raise ValueError(f"changes must be (N, {N_DOF}) radians and (N, 3) metres, got {D.shape} and {R.shape}")
        if not (np.all(np.isfinite(D)) and np.all(np.isfinite(R))):
            raise ValueError("changes must be finite")
        w = self._w
        e = wrap_delta(D[:, 0]) - w.mu_phi
        z = _features(D, R) @ w.W.T - w.shift - e[:, None] * w.g[None, :]
        out: FloatArray = w.const - 0.5 * (np.einsum("ij,ij->i", z, z) + e * e / w.var_phi)
        return out

    # -- sampling ---------------------------------------------------------------------------
    def sample_deltas(
        self, rng: np.random.Generator, n: int, fps: float | None = None, frames_apart: int = 1
    ) -> FloatArray:
        """``n`` pose changes ``(n, 13)`` radians drawn from the angle groups (both arms independently).

        The heading change is wrapped to ``(-pi, pi]``.
        """
        if isinstance(n, bool) or int(n) != n or n < 0:
            raise ValueError(f"n must be a non-negative integer, got {n!r}")
        m = self.scaled(frames_apart, fps)
        out = np.zeros((int(n), N_DOF))
        out[:, TORSO] = rng.multivariate_normal(m.groups["torso"].mean, m.groups["torso"].cov, size=int(n))
        out[:, HEAD] = rng.multivariate_normal(m.groups["head"].mean, m.groups["head"].cov, size=int(n))
        out[:, LEFT_ARM] = rng.multivariate_normal(m.groups["arm"].mean, m.groups["arm"].cov, size=int(n))
        out[:, RIGHT_ARM] = rng.multivariate_normal(m.groups["arm"].mean, m.groups["arm"].cov, size=int(n))
        out[:, 0] = wrap_delta(out[:, 0])
        return out

    def sample_root_deltas(
        self, rng: np.random.Generator, n: int, fps: float | None = None, frames_apart: int = 1
    ) -> FloatArray:
        """``n`` root changes ``(n, 3)`` metres."""
        if isinstance(n, bool) or int(n) != n or n < 0:
            raise ValueError(f"n must be a non-negative integer, got {n!r}")
        g = self.scaled(frames_apart, fps).groups["root"]
        out: FloatArray = rng.multivariate_normal(g.mean, g.cov, size=int(n))
        return out

    # -- storage ----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "fps": self.fps,
            "groups": {g: self.groups[g].to_dict() for g in GROUPS},
            "components": {g: list(GROUP_NAMES[g]) for g in GROUPS},
            "exponents": dict(self.exponents),
            "root_process_std": self.root_process_std.tolist(),
            "root_body": None if self.root_body is None else self.root_body.to_dict(),
            "provenance": self.provenance,
        }

    @classmethod
    def from_dict(cls, d: Any) -> MotionModel:
        if not isinstance(d, Mapping) or d.get("format") != FORMAT:
            raise ValueError(f"not a motion model (expected format {FORMAT!r})")
        if d.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"motion model format_version {d.get('format_version')!r} is not {FORMAT_VERSION}")
        groups = d.get("groups")
        exponents = d.get("exponents")
        if not isinstance(groups, Mapping) or not isinstance(exponents, Mapping):
            raise ValueError("a motion model needs 'groups' and 'exponents' objects")
        return cls(
            fps=float(d.get("fps", 0.0)),
            groups={str(g): Gaussian.from_dict(v) for g, v in groups.items()},
            exponents={str(g): float(v) for g, v in exponents.items()},
            root_process_std=np.asarray(d.get("root_process_std", []), dtype=np.float64),
            provenance=dict(d.get("provenance") or {}),
            root_body=None if d.get("root_body") is None else Gaussian.from_dict(d["root_body"]),
        )

    def summary(self) -> dict[str, list[float]]:
        """Per group, the standard deviations per frame interval (metres or degrees)."""
        out = {}
        for g in GROUPS:
            s = self.groups[g].std
            out[g] = [float(v) for v in (s if g == "root" else np.rad2deg(s))]
        return out


# -- evaluation -------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class _Whitening:
    """Eq. 10 as one squared distance between whitened points plus the heading terms.

    ``W`` maps the 15 non-heading components (root 3, torso theta/psi 2 conditioned on the heading
    change, head 2, left arm 4, right arm 4) to whitened coordinates; ``g`` is how the heading
    change shifts them (the torso's conditional mean), ``shift`` the whitened means.
    """

    W: FloatArray
    shift: FloatArray
    g: FloatArray
    mu_phi: float
    var_phi: float
    const: float


_REST = (*TORSO[1:], *HEAD, *LEFT_ARM, *RIGHT_ARM)


def _inv_chol(c: FloatArray) -> FloatArray:
    out: FloatArray = np.linalg.inv(np.linalg.cholesky(c))
    return out


def _whitening(m: MotionModel) -> _Whitening:
    root, torso, head, arm = (m.groups[g] for g in GROUPS)
    s11 = float(torso.cov[0, 0])
    s1r = torso.cov[1:, 0]
    beta = s1r / s11
    C = torso.cov[1:, 1:] - np.outer(s1r, s1r) / s11
    W = np.zeros((15, 15))
    mu = np.zeros(15)
    blocks = [
        (slice(0, 3), root.cov, root.mean),
        (slice(3, 5), C, torso.mean[1:]),
        (slice(5, 7), head.cov, head.mean),
        (slice(7, 11), arm.cov, arm.mean),
        (slice(11, 15), arm.cov, arm.mean),
    ]
    for s, cov, mean in blocks:
        W[s, s] = _inv_chol(cov)
        mu[s] = mean
    gb = np.zeros(15)
    gb[3:5] = beta
    logdet = (
        sum(np.linalg.slogdet(2 * np.pi * m.groups[g].cov)[1] for g in GROUPS)
        + np.linalg.slogdet(2 * np.pi * arm.cov)[1]
    )
    return _Whitening(W=W, shift=W @ mu, g=W @ gb, mu_phi=float(torso.mean[0]), var_phi=s11, const=-0.5 * float(logdet))


def _features(P: FloatArray, X: FloatArray) -> FloatArray:
    return np.concatenate([X, P[:, _REST]], axis=1)


def _pair_log_prob(m: MotionModel, Pa: FloatArray, Xa: FloatArray, Pb: FloatArray, Xb: FloatArray) -> FloatArray:
    w = m._w
    ua = _features(Pa, Xa) @ w.W.T + w.shift
    ub = _features(Pb, Xb) @ w.W.T
    return _combine(
        np.ascontiguousarray(ua @ ub.T),
        np.einsum("ij,ij->i", ua, ua),
        np.einsum("ij,ij->i", ub, ub),
        ua @ w.g,
        ub @ w.g,
        np.ascontiguousarray(Pa[:, 0]),
        np.ascontiguousarray(Pb[:, 0]),
        w.mu_phi,
        w.var_phi,
        float(w.g @ w.g),
        w.const,
    )


def combine_reference(
    cross: FloatArray,
    sqa: FloatArray,
    sqb: FloatArray,
    ga: FloatArray,
    gb: FloatArray,
    phia: FloatArray,
    phib: FloatArray,
    mu_phi: float,
    var_phi: float,
    gg: float,
    const: float,
) -> FloatArray:
    """The pairwise log densities from whitened points (plain numpy; :func:`_combine` is its compiled twin).

    With ``u`` the whitened non-heading components (``a`` shifted by the means) and ``e`` the
    centred heading change, ``||u_b - u_a - e g||^2 = |u_b|^2 + |u_a|^2 - 2 u_a.u_b
    - 2 e (g.u_b - g.u_a) + e^2 |g|^2``.

    Parameters
    ----------
    cross : (A, B) float array, ``u_a . u_b``
    sqa, ga, phia : (A,) float arrays, ``|u_a|^2``, ``g . u_a`` and the heading of ``a``
    sqb, gb, phib : (B,) float arrays
    """
    e = wrap_delta(phib[None, :] - phia[:, None]) - mu_phi
    sq = sqa[:, None] + sqb[None, :] - 2.0 * cross
    sq -= 2.0 * e * (gb[None, :] - ga[:, None])
    sq += e * e * gg
    out: FloatArray = const - 0.5 * (np.maximum(sq, 0.0) + e * e / var_phi)
    return out


@numba.njit(cache=True, nogil=True)
def _combine(
    cross: FloatArray,
    sqa: FloatArray,
    sqb: FloatArray,
    ga: FloatArray,
    gb: FloatArray,
    phia: FloatArray,
    phib: FloatArray,
    mu_phi: float,
    var_phi: float,
    gg: float,
    const: float,
) -> FloatArray:
    A, B = cross.shape
    out = np.empty((A, B))
    two_pi = 2.0 * np.pi
    inv_var = 1.0 / var_phi
    for i in range(A):
        for j in range(B):
            t = (np.pi - (phib[j] - phia[i])) / two_pi
            e = np.pi - two_pi * (t - np.floor(t)) - mu_phi
            sq = sqa[i] + sqb[j] - 2.0 * cross[i, j] - 2.0 * e * (gb[j] - ga[i]) + e * e * gg
            if sq < 0.0:
                sq = 0.0
            out[i, j] = const - 0.5 * (sq + e * e * inv_var)
    return out


# -- fitting ----------------------------------------------------------------------------------------
def motion_deltas(angles: ArrayLike, roots: ArrayLike, frames_apart: int = 1) -> tuple[FloatArray, FloatArray]:
    """Changes over ``frames_apart`` frames of one trajectory.

    Parameters
    ----------
    angles : (F, 13) float array, radians (torso_phi continuous or wrapped)
    roots : (F, 3) float array, metres

    Returns
    -------
    pose_deltas : (F - frames_apart, 13) float array, radians, the heading change wrapped to (-pi, pi]
    root_deltas : (F - frames_apart, 3) float array, metres
    """
    A = np.asarray(angles, dtype=np.float64)
    X = np.asarray(roots, dtype=np.float64)
    if A.ndim != 2 or A.shape[1] != N_DOF or X.shape != (A.shape[0], 3):
        raise ValueError(f"angles must be (F, {N_DOF}) radians and roots (F, 3) metres, got {A.shape} and {X.shape}")
    if int(frames_apart) != frames_apart or frames_apart < 1:
        raise ValueError(f"frames_apart must be a positive integer, got {frames_apart!r}")
    k = int(frames_apart)
    d = A[k:] - A[:-k]
    d[:, 0] = wrap_delta(d[:, 0])
    return d, X[k:] - X[:-k]


def _ml_gaussian(x: FloatArray, what: str) -> Gaussian:
    if x.shape[0] < x.shape[1] + 1:
        raise ValueError(f"not enough {what} changes to fit ({x.shape[0]}); give more training frames")
    mean = x.mean(axis=0)
    c = x - mean
    return Gaussian(mean, c.T @ c / x.shape[0], int(x.shape[0]))


def fit_deltas(
    pose_deltas: ArrayLike,
    root_deltas: ArrayLike,
    fps: float,
    exponents: Mapping[str, float] | None = None,
    root_process_std: ArrayLike = (1.0, 0.3),
    provenance: Mapping[str, Any] | None = None,
    headings: ArrayLike | None = None,
) -> MotionModel:
    """The maximum-likelihood motion model of frame-to-frame changes.

    Angle groups: sample mean and covariance (divided by ``N``); the arm group pools both arms'
    changes. Root: horizontal mean 0 and variance ``mean(dx^2 + dy^2) / 2`` (the maximum-likelihood
    isotropic fit), vertical mean and variance of ``dz``.

    Parameters
    ----------
    pose_deltas : (N, 13) float array, radians (the heading change is wrapped here)
    root_deltas : (N, 3) float array, metres
    fps : float, Hz
        The frame rate of the changes.
    headings : (N,) float array, radians, optional
        The torso heading at the start of each change: with it, ``root_body`` (the horizontal change
        in the body frame, forward and left) is fitted too (sample mean and covariance).
    """
    D = np.asarray(pose_deltas, dtype=np.float64)
    R = np.asarray(root_deltas, dtype=np.float64)
    if D.ndim != 2 or D.shape[1] != N_DOF or R.shape != (D.shape[0], 3):
        raise ValueError(f"changes must be (N, {N_DOF}) radians and (N, 3) metres, got {D.shape} and {R.shape}")
    if not (np.all(np.isfinite(D)) and np.all(np.isfinite(R))):
        raise ValueError("changes must be finite")
    n = D.shape[0]
    if n < 5:
        raise ValueError(f"not enough changes to fit ({n}); give more training frames")
    D = D.copy()
    D[:, 0] = wrap_delta(D[:, 0])
    h = float(np.mean(R[:, 0] ** 2 + R[:, 1] ** 2) / 2)
    vz = float(np.var(R[:, 2]))
    root = Gaussian(np.array([0.0, 0.0, R[:, 2].mean()]), np.diag([h, h, vz]), n)
    arms = np.concatenate([D[:, LEFT_ARM], D[:, RIGHT_ARM]])
    groups = {
        "root": root,
        "torso": _ml_gaussian(D[:, TORSO], "torso"),
        "head": _ml_gaussian(D[:, HEAD], "head"),
        "arm": _ml_gaussian(arms, "arm"),
    }
    body = None
    if headings is not None:
        phi = np.asarray(headings, dtype=np.float64).reshape(-1)
        if phi.shape != (n,):
            raise ValueError(f"headings must be ({n},) radians, one per change, got {phi.shape}")
        c, s_ = np.cos(phi), np.sin(phi)
        fl = np.stack([c * R[:, 0] + s_ * R[:, 1], -s_ * R[:, 0] + c * R[:, 1]], axis=1)
        body = _ml_gaussian(fl, "root (body frame)")
    return MotionModel(
        fps=float(fps),
        groups=groups,
        exponents=dict(exponents) if exponents is not None else dict.fromkeys(GROUPS, 2.0),
        root_process_std=np.asarray(root_process_std, dtype=np.float64),
        provenance=dict(provenance or {}),
        root_body=body,
    )


def fit_motion_model(
    motions: Sequence[BodyMotion],
    fps: float,
    provenance: Mapping[str, Any] | None = None,
    roots: Sequence[ArrayLike] | None = None,
    exponents: Mapping[str, float] | None = None,
) -> MotionModel:
    """Maximum-likelihood motion model (:func:`fit_deltas`) of motions at ``fps``.

    Parameters
    ----------
    motions : sequence of BodyMotion
        Training motions, all at ``fps`` (retarget or resample them first: the frame rate is part
        of what is fitted, never assumed).
    fps : float, Hz
    provenance : dict, optional
        Stored with the model; ``clips``, ``frames`` and ``date`` are filled in where absent.
    roots : sequence of (F, 3) float arrays, optional
        The torso-centre trajectory of each motion; default :func:`motion_roots`.
    exponents : dict, optional
        The frame-rate law (:func:`fit_fps_exponents`); default 2 for every group.

    Raises
    ------
    ValueError
        If a motion is at another frame rate, or there are too few frames.
    """
    from services.temporal.kalman import fit_process_std

    if not motions:
        raise ValueError("no motions to fit")
    if roots is not None and len(roots) != len(motions):
        raise ValueError(f"give one root trajectory per motion ({len(motions)}), got {len(roots)}")
    ds, rs, hs, trajectories = [], [], [], []
    for i, m in enumerate(motions):
        if abs(m.fps - fps) > 1e-9:
            raise ValueError(f"motion {m.name!r} is at {m.fps:g} fps, not {fps:g}: retarget or resample it first")
        X = motion_roots(m) if roots is None else np.asarray(roots[i], dtype=np.float64)
        trajectories.append(X)
        if m.n_frames < 2:
            continue
        d, r = motion_deltas(m.angles, X)
        ds.append(d)
        rs.append(r)
        hs.append(np.asarray(m.angles, dtype=np.float64)[:-1, 0])
    if not ds:
        raise ValueError("no motion has two frames")
    prov = dict(provenance or {})
    prov.setdefault("clips", [m.name for m in motions])
    prov.setdefault("frames", int(sum(m.n_frames for m in motions)))
    prov.setdefault("date", dt.datetime.now(dt.UTC).isoformat(timespec="seconds"))
    prov.setdefault("fps", float(fps))
    return fit_deltas(
        np.concatenate(ds),
        np.concatenate(rs),
        fps,
        exponents=exponents,
        root_process_std=fit_process_std(trajectories, 1.0 / fps),
        provenance=prov,
        headings=np.concatenate(hs),
    )


def motion_roots(motion: BodyMotion) -> FloatArray:
    """The torso-centre trajectory ``(F, 3)`` metres of a motion, as ``synth`` makes it for an actor of default shape.

    (:func:`services.scene.actor.pose_actor` without grounding: grounding shifts a clip by one
    vertical offset, which changes no change between frames.)
    """
    from services.scene.actor import ActorShape, pose_actor

    out: FloatArray = pose_actor(ActorShape(), motion, ground=False).roots
    return out


def fit_fps_exponents(
    models: Sequence[MotionModel], reference_fps: float | None = None
) -> tuple[dict[str, float], dict[str, Any]]:
    """The per-group exponent ``alpha`` of ``Sigma ~ dt ** alpha`` from models fitted at several rates.

    For each group the least-squares slope of ``log(det(Sigma) ** (1 / k))`` (the geometric mean
    variance) against ``log(dt)``.

    Returns
    -------
    exponents : dict of str to float
    evidence : dict
        ``fps``, per group the geometric-mean std at each rate, the fitted ``alpha``, and the
        largest relative error of the std that each law (``alpha`` fitted, 1, 2) predicts from
        the model nearest the middle of the rates.
    """
    if len(models) < 2:
        raise ValueError(f"fitting the frame-rate law needs models at 2 or more rates, got {len(models)}")
    rates = np.array([m.fps for m in models])
    if len(set(rates.tolist())) != len(rates):
        raise ValueError(f"rates must differ, got {rates.tolist()}")
    order = np.argsort(rates)
    models = [models[i] for i in order]
    rates = rates[order]
    log_dt = -np.log(rates)
    ref = len(models) // 2 if reference_fps is None else int(np.argmin(np.abs(rates - reference_fps)))
    exps: dict[str, float] = {}
    evidence: dict[str, Any] = {"fps": rates.tolist(), "reference_fps": float(rates[ref]), "groups": {}}
    for g in GROUPS:
        k = len(GROUP_NAMES[g])
        gm_var = np.array([np.exp(np.linalg.slogdet(m.groups[g].cov)[1] / k) for m in models])
        y = np.log(gm_var)
        alpha = float(np.polyfit(log_dt, y, 1)[0])
        exps[g] = alpha
        std = np.sqrt(gm_var)
        errs = {}
        for name, a in (("fitted", alpha), ("random_walk", 1.0), ("constant_velocity", 2.0)):
            pred = std[ref] * (rates[ref] / rates) ** (a / 2)
            errs[name] = float(np.max(np.abs(pred / std - 1)))
        evidence["groups"][g] = {"alpha": alpha, "std": std.tolist(), "max_relative_error": errs}
    return exps, evidence
