"""A constant-velocity Kalman filter over a trajectory's 3D root positions (paper section 3.6).

The position prediction of Eq. 11 is drawn from ``N(mu_x,t+1, Sigma_x,t+1)``, the predicted state
and covariance of Kalman filtering the trajectory's root positions so far.

Model (per axis, the three axes independent): state ``(position, velocity)``, metres and m/s;
the velocity is driven by continuous white-noise acceleration of spectral density ``q``
(``process_std = sqrt(q)``, m s^-1.5), so over an interval ``dt``

    F = [[1, dt], [0, 1]],   Q = q [[dt^3 / 3, dt^2 / 2], [dt^2 / 2, dt]],

and a measurement is the position with noise ``measurement_std`` (metres). The state vector is
``(x, y, z, vx, vy, vz)``. A trajectory's first position starts the filter with velocity 0 and
standard deviation ``initial_velocity_std``. Rows of NaN are frames without a measurement
(a gap): the filter predicts across them.

Noise. ``process_std`` is fitted on the training clips' torso-centre trajectories
(:func:`fit_process_std`; stored in the motion model, ``MotionModel.root_process_std``,
horizontal and vertical). ``measurement_std`` is the error of the roots that pose recovery
reports (not in the motion capture): :data:`DEFAULT_MEASUREMENT_STD` is of the size of the root
errors in ``docs/benchmarks.md`` (3 to 4 cm) and is a parameter.

:func:`kalman_filter`, :func:`kalman_predict`, :func:`kalman_update` and
:func:`predictive_position` are pure; :class:`RootKalman` is a thin stateful wrapper over them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

DEFAULT_MEASUREMENT_STD = 0.04
"""Metres: the root error of single-frame pose recovery is 3 to 4 cm (docs/benchmarks.md, demo)."""
DEFAULT_INITIAL_VELOCITY_STD = 1.0
"""m/s: a walking person's speed is about 1 to 1.5 m/s."""


def _per_axis(value: ArrayLike, what: str) -> FloatArray:
    """A positive scalar, (2,) horizontal/vertical, or (3,) per axis, as (3,)."""
    v = np.asarray(value, dtype=np.float64).reshape(-1)
    if v.shape == (1,):
        v = np.repeat(v, 3)
    elif v.shape == (2,):
        v = np.array([v[0], v[0], v[1]])
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
        raise ValueError(f"{what} must be positive: one number, (horizontal, vertical) or one per axis, got {value!r}")
    return v


def _positive(dt: float) -> float:
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive interval in seconds, got {dt!r}")
    return float(dt)


def constant_velocity_model(
    dt: float, process_std: ArrayLike, measurement_std: ArrayLike = DEFAULT_MEASUREMENT_STD
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The matrices ``(F, Q, H, R)`` of the filter: ``(6, 6)``, ``(6, 6)``, ``(3, 6)``, ``(3, 3)``.

    Parameters
    ----------
    dt : float, seconds between frames
    process_std : float, (2,) or (3,) float array, m s^-1.5
    measurement_std : float, (2,) or (3,) float array, metres
    """
    dt = _positive(dt)
    q = _per_axis(process_std, "process_std") ** 2
    r = _per_axis(measurement_std, "measurement_std") ** 2
    F = np.eye(6)
    F[:3, 3:] = dt * np.eye(3)
    Q = np.zeros((6, 6))
    Q[:3, :3] = np.diag(q * dt**3 / 3)
    Q[:3, 3:] = Q[3:, :3] = np.diag(q * dt**2 / 2)
    Q[3:, 3:] = np.diag(q * dt)
    H = np.zeros((3, 6))
    H[:, :3] = np.eye(3)
    return F, Q, H, np.diag(r)


def kalman_predict(mean: FloatArray, cov: FloatArray, F: FloatArray, Q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """One prediction step: ``(F m, F P F^T + Q)``."""
    m = F @ mean
    P = F @ cov @ F.T + Q
    return m, 0.5 * (P + P.T)


def kalman_update(
    mean: FloatArray, cov: FloatArray, z: FloatArray, H: FloatArray, R: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """One measurement update (Joseph form, which keeps the covariance symmetric positive definite)."""
    S = H @ cov @ H.T + R
    K = np.linalg.solve(S, H @ cov).T
    m = mean + K @ (z - H @ mean)
    IKH = np.eye(cov.shape[0]) - K @ H
    P = IKH @ cov @ IKH.T + K @ R @ K.T
    return m, 0.5 * (P + P.T)


def initial_state(
    z: FloatArray, measurement_std: ArrayLike, initial_velocity_std: float = DEFAULT_INITIAL_VELOCITY_STD
) -> tuple[FloatArray, FloatArray]:
    """The state after the first measurement ``z`` (3,): position ``z``, velocity 0."""
    r = _per_axis(measurement_std, "measurement_std")
    v = _per_axis(initial_velocity_std, "initial_velocity_std")
    return np.concatenate([z, np.zeros(3)]), np.diag(np.concatenate([r**2, v**2]))


def _positions(positions: ArrayLike) -> FloatArray:
    Z = np.asarray(positions, dtype=np.float64)
    if Z.ndim != 2 or Z.shape[1] != 3 or Z.shape[0] == 0:
        raise ValueError(f"positions must have shape (T, 3) metres with T >= 1, got {Z.shape}")
    if np.any(np.isinf(Z)) or np.any(np.isnan(Z).any(axis=1) & ~np.isnan(Z).all(axis=1)):
        raise ValueError("positions must be finite, or all NaN in a frame without a measurement")
    if np.isnan(Z[0]).any():
        raise ValueError("the first position must be measured (not NaN)")
    return Z


def kalman_filter(
    positions: ArrayLike,
    dt: float,
    process_std: ArrayLike,
    measurement_std: ArrayLike = DEFAULT_MEASUREMENT_STD,
    initial_velocity_std: float = DEFAULT_INITIAL_VELOCITY_STD,
) -> tuple[FloatArray, FloatArray]:
    """Filter a trajectory's root positions.

    Parameters
    ----------
    positions : (T, 3) float array, metres, world frame
        One per frame, ``dt`` apart; a row of NaN is a frame without a measurement.
    dt : float, seconds
    process_std, measurement_std : see :func:`constant_velocity_model`
    initial_velocity_std : float, m/s

    Returns
    -------
    means : (T, 6) float array
        Filtered states ``(x, y, z, vx, vy, vz)`` after each frame's measurement.
    covs : (T, 6, 6) float array
    """
    Z = _positions(positions)
    F, Q, H, R = constant_velocity_model(dt, process_std, measurement_std)
    T = Z.shape[0]
    means = np.empty((T, 6))
    covs = np.empty((T, 6, 6))
    m, P = initial_state(Z[0], measurement_std, initial_velocity_std)
    means[0], covs[0] = m, P
    for t in range(1, T):
        m, P = kalman_predict(m, P, F, Q)
        if not np.isnan(Z[t, 0]):
            m, P = kalman_update(m, P, Z[t], H, R)
        means[t], covs[t] = m, P
    return means, covs


def predict(
    mean: FloatArray, cov: FloatArray, dt: float, process_std: ArrayLike, steps: int = 1
) -> tuple[FloatArray, FloatArray]:
    """The state ``steps`` frames after a filtered state ``mean`` (6,), ``cov`` (6, 6)."""
    if isinstance(steps, bool) or int(steps) != steps or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    F, Q, _, _ = constant_velocity_model(dt, process_std)
    m, P = np.asarray(mean, dtype=np.float64), np.asarray(cov, dtype=np.float64)
    if m.shape != (6,) or P.shape != (6, 6):
        raise ValueError(f"a state is a (6,) mean and a (6, 6) covariance, got {m.shape} and {P.shape}")
    for _ in range(int(steps)):
        m, P = kalman_predict(m, P, F, Q)
    return m, P


def predictive_position(
    positions: ArrayLike,
    dt: float,
    process_std: ArrayLike,
    measurement_std: ArrayLike = DEFAULT_MEASUREMENT_STD,
    steps: int = 1,
    initial_velocity_std: float = DEFAULT_INITIAL_VELOCITY_STD,
) -> tuple[FloatArray, FloatArray]:
    """The predicted root position ``steps`` frames after a trajectory's last one (Eq. 11's ``N(mu, Sigma)``).

    Returns
    -------
    mean : (3,) float array, metres
    cov : (3, 3) float array, m^2
        The predicted state's position block (the true position's uncertainty, without the
        measurement noise).
    """
    means, covs = kalman_filter(positions, dt, process_std, measurement_std, initial_velocity_std)
    m, P = predict(means[-1], covs[-1], dt, process_std, steps)
    return m[:3], P[:3, :3]


def sample_positions(rng: np.random.Generator, mean: ArrayLike, cov: ArrayLike, k: int) -> FloatArray:
    """``k`` positions ``(k, 3)`` metres drawn from ``N(mean, cov)``."""
    if isinstance(k, bool) or int(k) != k or k < 0:
        raise ValueError(f"k must be a non-negative integer, got {k!r}")
    m = np.asarray(mean, dtype=np.float64)
    C = np.asarray(cov, dtype=np.float64)
    if m.shape != (3,) or C.shape != (3, 3):
        raise ValueError(f"mean must be (3,) and cov (3, 3), got {m.shape} and {C.shape}")
    L = np.linalg.cholesky(0.5 * (C + C.T))
    out: FloatArray = m + rng.standard_normal((int(k), 3)) @ L.T
    return out


def fit_process_std(trajectories: Sequence[ArrayLike], dt: float) -> FloatArray:
    """The process noise ``(horizontal, vertical)`` m s^-1.5 of the model from true trajectories.

    Under the model the second difference ``x[t+1] - 2 x[t] + x[t-1]`` of each axis has variance
    ``(2/3) q dt^3``; the estimate is that moment, pooled over x and y for the horizontal value
    (a scene's people walk in any direction) and over all trajectories.

    Parameters
    ----------
    trajectories : sequence of (T_i, 3) float arrays, metres, ``dt`` apart
    dt : float, seconds
    """
    dt = _positive(dt)
    acc = [np.diff(np.asarray(t, dtype=np.float64), n=2, axis=0) for t in trajectories]
    acc = [a for a in acc if a.ndim == 2 and a.shape[0] > 0]
    if not acc:
        raise ValueError("no trajectory has 3 frames to fit the process noise")
    a = np.concatenate(acc)
    if a.shape[1] != 3 or not np.all(np.isfinite(a)):
        raise ValueError("trajectories must be finite (T, 3) arrays")
    h = float(np.mean(a[:, :2] ** 2))
    v = float(np.mean(a[:, 2] ** 2))
    scale = 2.0 / 3.0 * dt**3
    return np.sqrt(np.maximum(np.array([h, v]) / scale, 1e-12))


class RootKalman:
    """A stateful constant-velocity filter for one trajectory: a thin wrapper over the pure functions.

    ``update(z)`` takes the next frame's position (or None for a frame without one); ``mean`` and
    ``cov`` are the current filtered state; ``predictive(steps)`` the predicted position.
    """

    def __init__(
        self,
        dt: float,
        process_std: ArrayLike,
        measurement_std: ArrayLike = DEFAULT_MEASUREMENT_STD,
        initial_velocity_std: float = DEFAULT_INITIAL_VELOCITY_STD,
    ) -> None:
        self.dt = _positive(dt)
        self.process_std = _per_axis(process_std, "process_std")
        self.measurement_std = _per_axis(measurement_std, "measurement_std")
        self.initial_velocity_std = float(initial_velocity_std)
        self._F, self._Q, self._H, self._R = constant_velocity_model(dt, self.process_std, self.measurement_std)
        self._mean: FloatArray | None = None
        self._cov: FloatArray | None = None

    @property
    def started(self) -> bool:
        return self._mean is not None

    @property
    def mean(self) -> FloatArray:
        """(6,) float array: the filtered state ``(x, y, z, vx, vy, vz)``."""
        if self._mean is None:
            raise ValueError("the filter has no measurement yet")
        return self._mean.copy()

    @property
    def cov(self) -> FloatArray:
        """(6, 6) float array."""
        if self._cov is None:
            raise ValueError("the filter has no measurement yet")
        return self._cov.copy()

    def update(self, z: ArrayLike | None) -> None:
        """Advance one frame and take its measured position ``(3,)`` metres (None: no measurement)."""
        if self._mean is None or self._cov is None:
            if z is None:
                raise ValueError("the first frame of a trajectory needs a measured position")
            self._mean, self._cov = initial_state(
                _positions(np.reshape(z, (1, 3)))[0], self.measurement_std, self.initial_velocity_std
            )
            return
        self._mean, self._cov = kalman_predict(self._mean, self._cov, self._F, self._Q)
        if z is not None:
            zz = np.asarray(z, dtype=np.float64).reshape(3)
            if not np.all(np.isfinite(zz)):
                raise ValueError("a measured position must be finite (pass None for a frame without one)")
            self._mean, self._cov = kalman_update(self._mean, self._cov, zz, self._H, self._R)

    def predictive(self, steps: int = 1) -> tuple[FloatArray, FloatArray]:
        """The predicted position ``(3,)`` and its covariance ``(3, 3)`` ``steps`` frames ahead."""
        m, P = predict(self.mean, self.cov, self.dt, self.process_std, steps)
        return m[:3], P[:3, :3]

    def sample(self, rng: np.random.Generator, k: int, steps: int = 1) -> FloatArray:
        """``k`` predicted positions ``(k, 3)`` metres."""
        return sample_positions(rng, *self.predictive(steps), k)


def prediction_check(
    trajectories: Sequence[ArrayLike],
    dt: float,
    process_std: ArrayLike,
    measurement_std: float,
    rng: np.random.Generator,
    burn_in: int = 10,
) -> dict[str, float]:
    """How well the one-frame-ahead prediction's covariance describes its error on true trajectories.

    Each trajectory is measured with Gaussian noise of ``measurement_std`` (drawn with ``rng``) and
    filtered; from frame ``burn_in`` on, the predicted position for the next frame is compared with
    the true one.

    Returns
    -------
    dict
        ``rms_error_h_cm`` / ``rms_error_v_cm`` (horizontal per axis, vertical), ``predicted_std_h_cm`` /
        ``predicted_std_v_cm`` (root mean predicted variance), ``mean_d2`` (squared Mahalanobis
        distance of the error; 3 when calibrated), ``within_95`` (fraction inside the 95 % ellipsoid;
        0.95 when calibrated) and ``predictions``.
    """
    F, Q, _, _ = constant_velocity_model(dt, process_std, measurement_std)
    errs, variances, d2 = [], [], []
    for traj in trajectories:
        X = np.asarray(traj, dtype=np.float64)
        if X.ndim != 2 or X.shape[0] < burn_in + 2:
            continue
        Z = X + rng.normal(scale=measurement_std, size=X.shape)
        means, covs = kalman_filter(Z, dt, process_std, measurement_std)
        m = means[burn_in:-1] @ F.T
        P = np.einsum("ij,tjk,lk->til", F, covs[burn_in:-1], F) + Q
        e = X[burn_in + 1 :] - m[:, :3]
        C = P[:, :3, :3]
        errs.append(e)
        variances.append(np.diagonal(C, axis1=1, axis2=2))
        d2.append(np.einsum("ti,ti->t", e, np.linalg.solve(C, e[..., None])[..., 0]))
    if not errs:
        raise ValueError(f"no trajectory has {burn_in + 2} frames to check the predictions on")
    E, V, D = np.concatenate(errs), np.concatenate(variances), np.concatenate(d2)
    chi2_95_3 = 7.814727903251178
    return {
        "rms_error_h_cm": float(np.sqrt(np.mean(E[:, :2] ** 2)) * 100),
        "rms_error_v_cm": float(np.sqrt(np.mean(E[:, 2] ** 2)) * 100),
        "predicted_std_h_cm": float(np.sqrt(np.mean(V[:, :2])) * 100),
        "predicted_std_v_cm": float(np.sqrt(np.mean(V[:, 2])) * 100),
        "mean_d2": float(D.mean()),
        "within_95": float(np.mean(chi2_95_3 > D)),
        "predictions": int(D.shape[0]),
    }
