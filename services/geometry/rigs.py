"""Built-in camera rigs."""

from __future__ import annotations

import numpy as np

from services.geometry.camera import Camera, Rig


def default_rig(fps: float = 20.0) -> Rig:
    """The default 3-camera rig of the benchmark scenes.

    640x480 cameras 2.5 m above the ground, 3.9 m from the centre of a 4 x 4 m floor area,
    looking down at a point 1.1 m above its centre; azimuths -105, 0 and +105 degrees (adjacent
    cameras 105 degrees apart); a horizontal field of view of about 60 degrees; mild barrel
    distortion and slightly different intrinsics per camera, as real cameras have.
    """
    cams = []
    for k, az_deg in enumerate((-105.0, 0.0, 105.0)):
        az = np.deg2rad(az_deg)
        eye = np.array([3.9 * np.cos(az), 3.9 * np.sin(az), 2.5])
        fx = 555.0 + 6.0 * k
        cam = Camera.look_at(
            f"cam{k}",
            eye=eye,
            target=[0.0, 0.0, 1.1],
            width=640,
            height=480,
            fx=fx,
            fy=fx * 1.002,
            dist=[-0.11 + 0.01 * k, 0.04, 0.0005, -0.0003, 0.0],
        )
        K = cam.K.copy()
        K[0, 2] += (-3.0, 2.0, 4.0)[k]
        K[1, 2] += (2.0, -4.0, 1.0)[k]
        cams.append(Camera(cam.name, cam.width, cam.height, K, cam.dist, cam.R, cam.t))
    return Rig(cameras=tuple(cams), fps=fps)
