"""Procedural full-body motion: walking with turns, waving, pointing, gesticulating, 360-degree torso
turns and arm swings, with smooth random variation, so that demos and tests need no motion capture.

A motion is a schedule of actions (:data:`ACTIONS`), each a few seconds long, cross-faded over
:data:`BLEND_SECONDS`. Every action gives a target upper-body pose over time (degrees, the
13-DOF model's angles), a forward speed and a turn rate; walking steers towards random waypoints
inside a disc of radius ``area`` metres. A gait generator drives the legs from the distance walked
and the turning done (people step while they turn on the spot). Every angle is then jittered by
a smooth random signal (a sum of slow sinusoids) and clipped to the model's joint limits.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from services.body.model import POSE_INDEX, rot_z
from services.motion.track import BodyMotion, clamp_to_limits

FloatArray = NDArray[np.float64]

ACTIONS: tuple[str, ...] = ("walk", "wave", "point", "gesticulate", "turn360", "arm_swing", "idle")
BLEND_SECONDS = 0.6
REFERENCE_LEG_LENGTH = 0.85
"""Hip-to-ankle length (metres) the procedural pelvis trajectory is made for."""

_WALK_SPEED = 1.1
_STRIDE = 1.3
_DURATIONS = {
    "walk": (2.5, 4.5),
    "wave": (2.0, 3.5),
    "point": (1.8, 3.0),
    "gesticulate": (2.5, 4.0),
    "turn360": (3.0, 4.5),
    "arm_swing": (2.0, 3.5),
    "idle": (1.0, 2.0),
}
_ARM = {"l": 3, "r": 7}


def _smoothstep(x: FloatArray) -> FloatArray:
    x = np.clip(x, 0.0, 1.0)
    out: FloatArray = x * x * (3 - 2 * x)
    return out


class _Segment:
    """One action of the schedule: its random parameters and its pose as a function of time."""

    def __init__(self, action: str, start: float, duration: float, rng: np.random.Generator) -> None:
        self.action = action
        self.start = start
        self.duration = duration
        self.side = "l" if rng.random() < 0.5 else "r"
        self.sign = 1.0 if rng.random() < 0.5 else -1.0
        self.freq = rng.uniform(1.6, 2.6)
        self.freq2 = rng.uniform(0.6, 1.4)
        self.phase = rng.uniform(0, 2 * np.pi, size=4)
        self.amp = rng.uniform(0.8, 1.2)
        self.target = rng.uniform(-1.0, 1.0, size=2)

    def weight(self, t: FloatArray) -> FloatArray:
        """Cross-fade weight: ramps up over the blend at the start and down at the end."""
        up = _smoothstep((t - self.start + BLEND_SECONDS / 2) / BLEND_SECONDS)
        down = 1.0 - _smoothstep((t - self.start - self.duration + BLEND_SECONDS / 2) / BLEND_SECONDS)
        out: FloatArray = up * down
        return out

    def pose(self, tau: float, gait_phase: float, gait_amp: float) -> FloatArray:
        """Target pose (13 angles, degrees; torso_phi here is a twist relative to the heading)."""
        p = np.zeros(13)
        p[POSE_INDEX["torso_theta"]] = 3.0
        p[POSE_INDEX["head_psi"]] = 5.0
        for s in "lr":
            p[_ARM[s] : _ARM[s] + 4] = [8.0, 3.0, 0.0, 12.0]
        swing = 18.0 * gait_amp * np.sin(gait_phase)
        a = self.action
        if a in ("walk", "turn360", "idle"):
            p[POSE_INDEX["l_shoulder_theta"]] = 3.0 - swing
            p[POSE_INDEX["r_shoulder_theta"]] = 3.0 + swing
            p[POSE_INDEX["l_elbow_theta"]] = 14.0 + 10.0 * max(0.0, -swing / 18.0)
            p[POSE_INDEX["r_elbow_theta"]] = 14.0 + 10.0 * max(0.0, swing / 18.0)
            p[0] = -4.0 * gait_amp * np.sin(gait_phase)
        elif a == "wave":
            k = _ARM[self.side]
            p[k : k + 4] = [
                110.0 + 12.0 * np.sin(2 * np.pi * 0.4 * tau + self.phase[0]),
                15.0,
                78.0,
                75.0 + 28.0 * self.amp * np.sin(2 * np.pi * self.freq * tau + self.phase[1]),
            ]
            p[POSE_INDEX["head_phi"]] = 12.0 if self.side == "l" else -12.0
        elif a == "point":
            k = _ARM[self.side]
            lateral = 40.0 + 35.0 * self.target[0]
            p[k : k + 4] = [lateral, 65.0 - 0.5 * lateral + 10.0 * self.target[1], 0.0, 8.0]
            twist = 20.0 * self.target[0] * (1.0 if self.side == "l" else -1.0)
            p[0] = twist
            p[POSE_INDEX["head_phi"]] = 1.3 * twist + (20.0 if self.side == "l" else -20.0)
        elif a == "gesticulate":
            for n, s in enumerate("lr"):
                k = _ARM[s]
                ph = self.phase[n]
                p[k : k + 4] = [
                    18.0 + 10.0 * np.sin(2 * np.pi * self.freq2 * tau + ph),
                    32.0 + 18.0 * np.sin(2 * np.pi * 0.7 * self.freq2 * tau + ph + 1.0),
                    -15.0 + 25.0 * np.sin(2 * np.pi * 0.5 * self.freq * tau + ph),
                    85.0 + 25.0 * self.amp * np.sin(2 * np.pi * 0.6 * self.freq * tau + ph + 2.0),
                ]
            p[POSE_INDEX["torso_theta"]] = 8.0
            p[0] = 10.0 * np.sin(2 * np.pi * 0.3 * tau + self.phase[2])
            p[POSE_INDEX["head_psi"]] = 8.0 + 6.0 * np.sin(2 * np.pi * 0.8 * tau + self.phase[3])
        elif a == "arm_swing":
            w = 2 * np.pi * 0.75 * tau + self.phase[0]
            if self.sign > 0:
                p[POSE_INDEX["l_shoulder_theta"]] = 15.0 + 55.0 * self.amp * np.sin(w)
                p[POSE_INDEX["r_shoulder_theta"]] = 15.0 - 55.0 * self.amp * np.sin(w)
                p[POSE_INDEX["l_elbow_theta"]] = 20.0
                p[POSE_INDEX["r_elbow_theta"]] = 20.0
            else:
                for s in "lr":
                    p[_ARM[s]] = 80.0 + 65.0 * self.amp * np.sin(w)
                    p[_ARM[s] + 3] = 10.0
            p[0] = 8.0 * np.sin(w)
        return p

    def locomotion(self, tau: float) -> tuple[float, float | None]:
        """Forward speed (m/s) and turn rate (rad/s); a turn rate of ``None`` means: steer to the waypoint."""
        if self.action == "walk":
            return _WALK_SPEED * (0.85 + 0.3 * (self.amp - 0.8) / 0.4), None
        if self.action == "turn360":
            T = self.duration
            rate = self.sign * 2 * np.pi / T * (1.0 - np.cos(2 * np.pi * np.clip(tau, 0.0, T) / T))
            return 0.05, float(rate)
        return 0.0, 0.0


def _schedule(seconds: float, rng: np.random.Generator, actions: Sequence[str] | None) -> list[_Segment]:
    segs: list[_Segment] = []
    t = 0.0
    k = 0
    while t < seconds:
        if actions:
            a = actions[k % len(actions)]
        else:
            prev = segs[-1].action if segs else None
            choices = [x for x in ACTIONS if x != prev]
            probs = np.array([{"walk": 3.0, "turn360": 1.5, "idle": 0.5}.get(x, 1.0) for x in choices])
            a = str(rng.choice(choices, p=probs / probs.sum()))
        lo, hi = _DURATIONS[a]
        d = float(rng.uniform(lo, hi))
        segs.append(_Segment(a, t, d, rng))
        t += d
        k += 1
    return segs


def _smooth_noise(n: int, fps: float, rng: np.random.Generator, amplitude_deg: FloatArray) -> FloatArray:
    t = np.arange(n) / fps
    out = np.zeros((n, len(amplitude_deg)))
    for _ in range(3):
        f = rng.uniform(0.1, 0.8, size=len(amplitude_deg))
        ph = rng.uniform(0, 2 * np.pi, size=len(amplitude_deg))
        out += np.sin(2 * np.pi * f[None] * t[:, None] + ph[None]) / 3.0
    return out * amplitude_deg[None]


def _leg_directions(pelvis_rot: FloatArray, phase: float, amp: float, step: float) -> FloatArray:
    """(2, 3, 3) world directions of thigh, shin and foot of both legs."""
    out = np.zeros((2, 3, 3))
    for k, (ph, side) in enumerate(((phase, 1.0), (phase + np.pi, -1.0))):
        alpha = np.deg2rad(24.0) * amp * np.sin(ph)
        lift = max(amp, step)
        kappa = np.deg2rad(6.0 + 55.0 * lift * max(0.0, np.cos(ph)) ** 2)
        thigh = np.array([np.sin(alpha), side * 0.04, -np.cos(alpha)])
        shin = np.array([np.sin(alpha - kappa), side * 0.02, -np.cos(alpha - kappa)])
        pitch = 0.4 * (alpha - kappa) + 0.1
        foot = np.array([np.cos(pitch), 0.0, -np.sin(pitch) - 0.25])
        for b, v in enumerate((thigh, shin, foot)):
            out[k, b] = pelvis_rot @ (v / np.linalg.norm(v))
    return out


def procedural_motion(
    seconds: float,
    fps: float = 20.0,
    seed: int = 0,
    actions: Sequence[str] | None = None,
    area: float = 1.2,
    start: FloatArray | None = None,
    heading: float | None = None,
    name: str = "procedural",
    steer: bool = True,
) -> BodyMotion:
    """A random procedural motion.

    Parameters
    ----------
    seconds : float
        Length of the motion.
    fps : float, Hz
    seed : int
        Seed of every random choice; the same seed gives the same motion.
    actions : sequence of str, optional
        Actions to cycle through (names from :data:`ACTIONS`); random by default.
    area : float, metres
        Radius of the disc the walking stays in (around the origin).
    start : (2,) float array, optional
        Start position on the floor; random inside the disc by default.
    heading : float, radians, optional
        Initial heading; random by default.
    steer : bool
        Walk towards random waypoints in the disc (default); without, walk straight on.

    Returns
    -------
    BodyMotion
        With ``grounded="frame"`` and :data:`REFERENCE_LEG_LENGTH`.
    """
    if not seconds > 0 or not fps > 0:
        raise ValueError(f"seconds and fps must be positive, got {seconds!r} and {fps!r}")
    if actions is not None:
        bad = [a for a in actions if a not in ACTIONS]
        if bad or not actions:
            raise ValueError(f"unknown actions {bad}; choose from {', '.join(ACTIONS)}")
    rng = np.random.default_rng(seed)
    segs = _schedule(seconds, rng, actions)
    n = max(1, round(seconds * fps))
    t = np.arange(n) / fps
    W = np.stack([s.weight(t) for s in segs], axis=1)
    W /= np.maximum(W.sum(axis=1, keepdims=True), 1e-9)

    pos = np.asarray(start, dtype=np.float64) if start is not None else rng.uniform(-0.5, 0.5, size=2) * area
    h = float(heading) if heading is not None else float(rng.uniform(-np.pi, np.pi))
    waypoint = rng.uniform(-1.0, 1.0, size=2) * area * 0.8
    phase = 0.0
    angles = np.zeros((n, 13))
    pelvis = np.zeros((n, 3))
    pelvis_rot = np.zeros((n, 3, 3))
    legs = np.zeros((n, 2, 3, 3))
    dt = 1.0 / fps
    speed_f = 0.0
    for i in range(n):
        speed, rate = 0.0, 0.0
        for k, s in enumerate(segs):
            if W[i, k] <= 0:
                continue
            v, r = s.locomotion(t[i] - s.start)
            if r is None and not steer:
                r = 0.0
            if r is None:
                to = waypoint - pos
                if np.linalg.norm(to) < 0.4 or np.linalg.norm(pos) > area:
                    waypoint = rng.uniform(-1.0, 1.0, size=2) * area * 0.8
                    to = waypoint - pos
                err = (np.arctan2(to[1], to[0]) - h + np.pi) % (2 * np.pi) - np.pi
                r = float(np.clip(2.0 * err, -1.6, 1.6))
            speed += W[i, k] * v
            rate += W[i, k] * r
        speed_f += (speed - speed_f) * min(1.0, 4.0 * dt)
        amp = float(np.clip(speed_f / _WALK_SPEED, 0.0, 1.0))
        step = float(np.clip(abs(rate) / 1.5, 0.0, 0.45))
        phase += 2 * np.pi * dt * (speed_f / _STRIDE + 0.9 * step)
        Rp = rot_z(np.array(h))
        pose = sum(W[i, k] * s.pose(t[i] - s.start, phase, amp) for k, s in enumerate(segs) if W[i, k] > 0)
        angles[i] = np.deg2rad(np.asarray(pose))
        angles[i, 0] += h
        sway = 0.025 * amp * np.sin(phase)
        pelvis[i, :2] = pos + Rp[:2, 1] * sway
        pelvis[i, 2] = REFERENCE_LEG_LENGTH
        pelvis_rot[i] = Rp
        legs[i] = _leg_directions(Rp, phase, amp, step)
        pos = pos + dt * speed_f * np.array([np.cos(h), np.sin(h)])
        h += dt * rate

    noise_deg = np.array([3.0, 2.0, 1.5, 5.0, 5.0, 6.0, 6.0, 5.0, 5.0, 6.0, 6.0, 6.0, 4.0])
    angles += np.deg2rad(_smooth_noise(n, fps, rng, noise_deg))
    angles = clamp_to_limits(angles, margin=np.deg2rad(0.5))
    wrists = np.deg2rad(10.0 + 8.0 * _smooth_noise(n, fps, rng, np.ones(2)))
    return BodyMotion(
        name=name,
        fps=float(fps),
        angles=angles,
        pelvis=pelvis,
        pelvis_rot=pelvis_rot,
        legs=legs,
        wrists=wrists,
        leg_length=REFERENCE_LEG_LENGTH,
        grounded="frame",
        source=f"procedural(seed={seed}, actions={','.join(s.action for s in segs)})",
    )
