"""The 13-DOF model pose closest to given joint locations.

A person whose skeleton is not the model's (a captured one: a bending spine, shrugging
clavicles, arms beyond the joint limits) has no exact model pose. :func:`fit_pose` finds, frame by
frame, the pose within the joint limits and the root whose 8 locations (Eq. 8) lie closest to the
given ones in the least-squares sense (bounded trust-region least squares, SciPy's ``trf``),
starting from a given pose; ``d_x`` of Eq. 8 between the two is the fit's error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from services.body.model import N_DOF, BodyModel, forward_kinematics, joint_distance, wrap_angle

FloatArray = NDArray[np.float64]

_STEP = 1e-6
"""Finite-difference step of the Jacobian (radians and metres)."""


@dataclass(frozen=True)
class PoseFit:
    """Model poses fitted to joint locations.

    Attributes
    ----------
    poses : (N, 13) float array, radians (torso_phi wrapped to [-pi, pi))
    roots : (N, 3) float array, metres, world frame
    errors : (N,) float array, metres
        ``d_x`` of Eq. 8 between the fitted poses' locations and the given ones.
    """

    poses: FloatArray
    roots: FloatArray
    errors: FloatArray


def fit_pose(joints: FloatArray, body: BodyModel, init_poses: FloatArray, init_roots: FloatArray) -> PoseFit:
    """The poses within ``body.limits`` whose locations lie closest to ``joints``.

    Parameters
    ----------
    joints : (N, 8, 3) float array, metres, world frame
        Target locations in the order of :data:`services.body.model.JOINT_NAMES`.
    body : BodyModel
        Dimensions and limits of the model.
    init_poses : (N, 13) float array, radians
        Starting poses (clipped into the limits; torso_phi may be continuous).
    init_roots : (N, 3) float array, metres

    Returns
    -------
    PoseFit
    """
    J = np.asarray(joints, dtype=np.float64)
    P0 = np.asarray(init_poses, dtype=np.float64)
    X0 = np.asarray(init_roots, dtype=np.float64)
    n = J.shape[0] if J.ndim == 3 else -1
    if J.shape != (n, 8, 3) or P0.shape != (n, N_DOF) or X0.shape != (n, 3):
        raise ValueError(
            f"expected joints (N, 8, 3), init_poses (N, {N_DOF}) and init_roots (N, 3), "
            f"got {J.shape}, {P0.shape} and {X0.shape}"
        )
    if not (np.all(np.isfinite(J)) and np.all(np.isfinite(P0)) and np.all(np.isfinite(X0))):
        raise ValueError("joints and starting poses must be finite")
    lo = np.concatenate([body.limits[:, 0], np.full(3, -np.inf)])
    hi = np.concatenate([body.limits[:, 1], np.full(3, np.inf)])
    lo[0], hi[0] = -np.inf, np.inf
    eye = np.eye(N_DOF + 3) * _STEP
    poses = np.zeros((n, N_DOF))
    roots = np.zeros((n, 3))
    for i in range(n):
        target = J[i].ravel()

        def residual(x: FloatArray, target: FloatArray = target) -> FloatArray:
            out: FloatArray = forward_kinematics(x[:N_DOF], x[N_DOF:], body)[0].ravel() - target
            return out

        def jacobian(x: FloatArray) -> FloatArray:
            # every perturbed pose in one batched forward-kinematics call
            X = x[None, :] + eye
            F = forward_kinematics(X[:, :N_DOF], X[:, N_DOF:], body).reshape(len(X), -1)
            base = forward_kinematics(x[:N_DOF], x[N_DOF:], body)[0].ravel()
            out: FloatArray = ((F - base) / _STEP).T
            return out

        x0 = np.clip(np.concatenate([P0[i], X0[i]]), lo, hi)
        sol = least_squares(residual, x0, jac=jacobian, bounds=(lo, hi), method="trf", xtol=1e-10, ftol=1e-10)
        poses[i] = sol.x[:N_DOF]
        roots[i] = sol.x[N_DOF:]
    poses[:, 0] = wrap_angle(poses[:, 0])
    errors = joint_distance(forward_kinematics(poses, roots, body), J)
    return PoseFit(poses=poses, roots=roots, errors=errors)
