"""Full-body motion tracks: what drives an actor, whatever produced it.

A :class:`BodyMotion` is the 13-DOF upper-body pose of :mod:`services.body.model` per frame plus
what the model lacks and a rendered person needs: the pelvis (hip-joint centre) trajectory and
orientation, the directions of the leg bones and the wrist flexion. Retargeted motion capture
(:mod:`services.motion.retarget`) and procedural motion (:mod:`services.motion.procedural`) both
produce it; :mod:`services.scene.actor` poses an actor from it. Motion capture also carries its
whole upper-body skeleton as captured (:class:`UpperBody`: spine, clavicles, head and limb
directions, beyond what the 13 angles can say), so that an actor can be driven by the capture
itself rather than by the model.

Conventions: world metres, z up. ``torso_phi`` (``angles[:, 0]``) is kept continuous (not
wrapped) so that a full turn reads as 2 pi; wrap it with :func:`services.body.model.wrap_angle`
where a pose vector in [-pi, pi) is wanted. Frames ``(x forward, y left, z up)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from services.body.model import DEFAULT_LIMITS, N_DOF, rot_z

FloatArray = NDArray[np.float64]

LEG_BONES = ("thigh", "shin", "foot")
ARM_BONES = ("upper_arm", "forearm", "hand")


def _rotate_frames(Rz: FloatArray, R: FloatArray) -> FloatArray:
    out: FloatArray = np.einsum("ij,...jk->...ik", Rz, R)
    return out


def _rotate_vectors(Rz: FloatArray, v: FloatArray) -> FloatArray:
    out: FloatArray = np.einsum("ij,...j->...i", Rz, v)
    return out


@dataclass(frozen=True)
class UpperBody:
    """The captured upper-body skeleton, free of the performer's size and the file's conventions.

    Each frame of a captured joint is its world orientation from the capture's forward kinematics,
    turned by a constant per joint and clip so that in the clip's neutral frames (arms hanging,
    trunk upright) it is the pelvis's frame (:mod:`services.motion.retarget`); an actor built on
    these frames with its own bone lengths is the capture's skeleton at the actor's size. Columns of
    every frame are (forward, left, up), world frame.

    Attributes
    ----------
    abdomen : (F, 3, 3) float array
        The lower spine (the mean of the captured joints from the pelvis up to the chest).
    chest : (F, 3, 3) float array
        The captured joint the arms branch from.
    clavicles : (F, 2, 3, 3) float array
        The (left, right) clavicle joints (the chest where the skeleton has none).
    head : (F, 3, 3) float array
        The captured head joint; its up axis points from the base of the neck to the head centre.
    limbs : (F, 2, 3, 3) float array
        Unit directions, world frame, of the (upper arm, forearm, hand) bones of the (left, right)
        arm, as captured (the hand along the forearm where the skeleton has no hand bone).
    arms : (F, 2, 3, 3, 3) float array
        Orientations of the captured shoulder, elbow and wrist joints of the (left, right) arm, in
        the neutral frames the pelvis's (an arm hanging straight with no twist is the model's arm at
        zero angles): they carry the captured twist of each bone.
    """

    abdomen: FloatArray
    chest: FloatArray
    clavicles: FloatArray
    head: FloatArray
    limbs: FloatArray
    arms: FloatArray

    _ROTATIONS = ("abdomen", "chest", "clavicles", "head", "arms")

    def check(self, n: int, name: str) -> None:
        shapes = {
            "abdomen": (n, 3, 3),
            "chest": (n, 3, 3),
            "clavicles": (n, 2, 3, 3),
            "head": (n, 3, 3),
            "limbs": (n, 2, 3, 3),
            "arms": (n, 2, 3, 3, 3),
        }
        for what, shape in shapes.items():
            arr = getattr(self, what)
            if arr.shape != shape:
                raise ValueError(f"motion {name!r}: upper.{what} must have shape {shape}, got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"motion {name!r}: upper.{what} has non-finite values")

    def take(self, idx: NDArray[np.intp] | slice) -> UpperBody:
        """Frames ``idx`` (copies)."""
        return UpperBody(*(np.array(getattr(self, k)[idx]) for k in self.__dataclass_fields__))

    def rotated(self, Rz: FloatArray) -> UpperBody:
        """Turned by the rotation ``Rz`` (3, 3)."""
        return UpperBody(
            abdomen=_rotate_frames(Rz, self.abdomen),
            chest=_rotate_frames(Rz, self.chest),
            clavicles=_rotate_frames(Rz, self.clavicles),
            head=_rotate_frames(Rz, self.head),
            limbs=_rotate_vectors(Rz, self.limbs),
            arms=_rotate_frames(Rz, self.arms),
        )

    def combined(self, fn: Callable[..., FloatArray], *others: UpperBody) -> UpperBody:
        """``fn`` applied to each array of this and ``others`` (an interpolation or a join over
        frames), then the rotations re-orthonormalised and the directions re-normalised."""

        def f(k: str) -> FloatArray:
            return fn(getattr(self, k), *(getattr(o, k) for o in others))

        return UpperBody(**{k: _orthonormalize(f(k)) for k in self._ROTATIONS}, limbs=_normalize(f("limbs")))


@dataclass(frozen=True)
class BodyMotion:
    """A full-body motion track.

    Attributes
    ----------
    name : str
    fps : float, Hz
    angles : (F, 13) float array, radians
        13-DOF upper-body angles (:data:`services.body.model.POSE_NAMES`), torso_phi continuous.
    pelvis : (F, 3) float array, metres, world frame
        Hip-joint centre of the performer.
    pelvis_rot : (F, 3, 3) float array
        Pelvis orientation, columns (forward, left, up) in world.
    legs : (F, 2, 3, 3) float array
        Unit directions, world frame, of the (thigh hip->knee, shin knee->ankle, foot ankle->toe)
        bones of the (left, right) leg.
    wrists : (F, 2) float array, radians
        Flexion of the (left, right) hand against the forearm.
    leg_length : float, metres
        The performer's hip-to-ankle length; an actor scales the pelvis trajectory by its own.
    grounded : str
        ``"frame"``: put the lower foot on the floor in every frame (procedural motion);
        ``"clip"``: one vertical offset for the clip, so that jumps stay jumps (motion capture).
    source : str
        Where the motion came from (file names, generator and seed).
    upper : UpperBody or None
        The captured upper-body skeleton (motion capture); None for procedural motion.
    """

    name: str
    fps: float
    angles: FloatArray
    pelvis: FloatArray
    pelvis_rot: FloatArray
    legs: FloatArray
    wrists: FloatArray
    leg_length: float
    grounded: str = "clip"
    source: str = ""
    upper: UpperBody | None = None

    def __post_init__(self) -> None:
        n = self.angles.shape[0]
        shapes = {
            "angles": (self.angles, (n, N_DOF)),
            "pelvis": (self.pelvis, (n, 3)),
            "pelvis_rot": (self.pelvis_rot, (n, 3, 3)),
            "legs": (self.legs, (n, 2, 3, 3)),
            "wrists": (self.wrists, (n, 2)),
        }
        for what, (arr, shape) in shapes.items():
            if arr.shape != shape:
                raise ValueError(f"motion {self.name!r}: {what} must have shape {shape}, got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"motion {self.name!r}: {what} has non-finite values")
        if n == 0:
            raise ValueError(f"motion {self.name!r} has no frames")
        if not self.fps > 0 or not self.leg_length > 0:
            raise ValueError(f"motion {self.name!r}: fps and leg_length must be positive")
        if self.grounded not in ("frame", "clip"):
            raise ValueError(f"motion {self.name!r}: grounded must be 'frame' or 'clip', got {self.grounded!r}")
        if self.upper is not None:
            self.upper.check(n, self.name)

    @property
    def n_frames(self) -> int:
        return int(self.angles.shape[0])

    @property
    def duration(self) -> float:
        return self.n_frames / self.fps

    @property
    def heading(self) -> FloatArray:
        """(F,) float array, radians: the pelvis heading (continuous)."""
        fwd = self.pelvis_rot[:, :, 0]
        return np.unwrap(np.arctan2(fwd[:, 1], fwd[:, 0]))

    def frames(self, start: int, stop: int) -> BodyMotion:
        """Frames ``start:stop``."""
        if not 0 <= start < stop <= self.n_frames:
            raise ValueError(f"motion {self.name!r}: frames {start}:{stop} outside 0:{self.n_frames}")
        return self.take(np.arange(start, stop))

    def take(self, idx: NDArray[np.intp]) -> BodyMotion:
        """The frames ``idx`` (any indices, repeats allowed), as a new motion."""
        return replace(
            self,
            angles=self.angles[idx],
            pelvis=self.pelvis[idx],
            pelvis_rot=self.pelvis_rot[idx],
            legs=self.legs[idx],
            wrists=self.wrists[idx],
            upper=None if self.upper is None else self.upper.take(idx),
        )

    def transformed(self, yaw: float, translation: FloatArray, about: FloatArray | None = None) -> BodyMotion:
        """Turned by ``yaw`` radians about the vertical through ``about`` (default the origin), then moved."""
        c = np.zeros(3) if about is None else np.asarray(about, dtype=np.float64)
        Rz = rot_z(np.array(yaw))
        angles = self.angles.copy()
        angles[:, 0] += yaw
        return replace(
            self,
            angles=angles,
            pelvis=(self.pelvis - c) @ Rz.T + c + np.asarray(translation, dtype=np.float64),
            pelvis_rot=np.einsum("ij,fjk->fik", Rz, self.pelvis_rot),
            legs=np.einsum("ij,flbj->flbi", Rz, self.legs),
            upper=None if self.upper is None else self.upper.rotated(Rz),
        )


def _orthonormalize(R: FloatArray) -> FloatArray:
    U, _, Vt = np.linalg.svd(R)
    U[..., :, -1] *= np.sign(np.linalg.det(U @ Vt))[..., None]
    out: FloatArray = U @ Vt
    return out


def _normalize(v: FloatArray) -> FloatArray:
    out: FloatArray = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)
    return out


def resample(motion: BodyMotion, fps: float) -> BodyMotion:
    """The motion at another frame rate (linear interpolation; rotations re-orthonormalised)."""
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps!r}")
    if abs(fps - motion.fps) < 1e-9:
        return motion
    n_out = max(1, int(np.floor(motion.duration * fps + 1e-9)))
    t = np.arange(n_out) * (motion.fps / fps)
    i0 = np.clip(np.floor(t).astype(int), 0, motion.n_frames - 1)
    i1 = np.minimum(i0 + 1, motion.n_frames - 1)
    w = (t - i0)[:, None]

    def lerp(a: FloatArray) -> FloatArray:
        wa = w.reshape((-1,) + (1,) * (a.ndim - 1))
        out: FloatArray = a[i0] * (1 - wa) + a[i1] * wa
        return out

    return replace(
        motion,
        fps=float(fps),
        angles=lerp(motion.angles),
        pelvis=lerp(motion.pelvis),
        pelvis_rot=_orthonormalize(lerp(motion.pelvis_rot)),
        legs=_normalize(lerp(motion.legs)),
        wrists=lerp(motion.wrists),
        upper=None if motion.upper is None else motion.upper.combined(lerp),
    )


def clamp_to_limits(angles: FloatArray, margin: float = 0.0) -> FloatArray:
    """Angles clipped to the model's joint limits (``margin`` radians inside); torso_phi untouched."""
    out = angles.copy()
    lo = DEFAULT_LIMITS[1:, 0] + margin
    hi = DEFAULT_LIMITS[1:, 1] - margin
    out[:, 1:] = np.clip(out[:, 1:], lo, hi)
    return out


def _smoothstep(x: FloatArray) -> FloatArray:
    x = np.clip(x, 0.0, 1.0)
    out: FloatArray = x * x * (3 - 2 * x)
    return out


def concatenate(
    first: BodyMotion, second: BodyMotion, blend: float = 0.5, yaw: float | None = None, name: str | None = None
) -> BodyMotion:
    """``second`` appended to ``first`` with a cross-fade of ``blend`` seconds.

    ``second`` is scaled to the leg length of ``first`` (the pelvis trajectory only), turned about
    its first pelvis position and moved so that its start coincides with the start of the
    cross-fade in ``first``. ``yaw`` is the turn; by default the one that
    continues the heading of ``first``. Angles, positions and directions are blended with a
    smoothstep weight; the torso turn is shifted by whole turns to stay continuous.
    """
    if abs(first.fps - second.fps) > 1e-9:
        raise ValueError(f"cannot join motions at {first.fps} and {second.fps} fps; resample first")
    n_b = round(blend * first.fps)
    n_b = max(1, min(n_b, first.n_frames - 1, second.n_frames - 1))
    k0 = first.n_frames - n_b
    if abs(second.leg_length - first.leg_length) > 1e-9:
        s = first.leg_length / second.leg_length
        second = replace(second, pelvis=second.pelvis * s, leg_length=first.leg_length)
    if yaw is None:
        yaw = float(first.heading[k0] - second.heading[0])
    moved = second.transformed(yaw, first.pelvis[k0] - second.pelvis[0], about=second.pelvis[0])
    moved_angles = moved.angles.copy()
    turns = np.round((first.angles[k0, 0] - moved_angles[0, 0]) / (2 * np.pi))
    moved_angles[:, 0] += 2 * np.pi * turns
    w = _smoothstep((np.arange(n_b) + 0.5) / n_b)

    def join(a: FloatArray, b: FloatArray) -> FloatArray:
        wa = w.reshape((-1,) + (1,) * (a.ndim - 1))
        mid = a[k0:] * (1 - wa) + b[:n_b] * wa
        return np.concatenate([a[:k0], mid, b[n_b:]])

    # a captured skeleton survives a join only where both sides have one
    upper = None
    if first.upper is not None and moved.upper is not None:
        upper = first.upper.combined(join, moved.upper)

    return BodyMotion(
        name=name or f"{first.name}+{second.name}",
        fps=first.fps,
        angles=join(first.angles, moved_angles),
        pelvis=join(first.pelvis, moved.pelvis),
        pelvis_rot=_orthonormalize(join(first.pelvis_rot, moved.pelvis_rot)),
        legs=_normalize(join(first.legs, moved.legs)),
        wrists=join(first.wrists, moved.wrists),
        leg_length=first.leg_length,
        grounded=first.grounded if first.grounded == second.grounded else "clip",
        source=f"{first.source}; {second.source}" if first.source else second.source,
        upper=upper,
    )
