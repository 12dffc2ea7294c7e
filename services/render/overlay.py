"""Our model drawn over the camera images: what a user looks at to see where an answer is wrong."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.geometry.camera import Rig
from services.render.model import ModelRenderer

# BGR per person id (cycled): the answers of different tracks in different colours
_COLOURS = np.array([[40, 220, 255], [255, 120, 40], [80, 255, 80], [220, 80, 255], [60, 60, 255]], np.uint8)


def overlay_views(
    images: Mapping[str, NDArray[np.uint8]],
    rig: Rig,
    answers: Sequence[tuple[int, ArrayLike, ArrayLike]],
    renderer: ModelRenderer,
    scale: float = 0.25,
    columns: int | None = None,
    label: str = "",
) -> NDArray[np.uint8]:
    """One frame's views with each answer's model blended in and outlined, tiled into one image.

    Parameters
    ----------
    images : camera name -> (H, W, 3) uint8 BGR image, for every camera of ``rig``
    rig : Rig
    answers : (person id, (13,) pose radians, (3,) root metres) per answer of the frame
    renderer : ModelRenderer (its body model)
    scale : float, the views' size in the tile relative to the images
    columns : views per row of the tile (default all in one row)
    label : text written in the top-left corner of the tile

    Returns
    -------
    (H', W', 3) uint8 BGR image
    """
    if not 0 < scale <= 1:
        raise ValueError(f"scale must be in (0, 1], got {scale!r}")
    missing = [c for c in rig.names if c not in images]
    if missing:
        raise ValueError(f"no image for camera(s) {', '.join(missing)}")
    tiles = []
    for cam in rig.cameras:
        img = images[cam.name].astype(np.float32)
        for pid, pose, root in answers:
            sil = renderer.render(cam, pose, root).silhouette
            colour = _COLOURS[int(pid) % len(_COLOURS)].astype(np.float32)
            img[sil] = 0.55 * img[sil] + 0.45 * colour
            edge = sil & ~cv2.erode(sil.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
            img[edge] = colour
        small = cv2.resize(
            np.clip(img, 0, 255).astype(np.uint8), None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA
        )
        cv2.putText(small, cam.name, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(small)
    cols = columns or len(tiles)
    h = max(t.shape[0] for t in tiles)
    w = max(t.shape[1] for t in tiles)
    rows = -(-len(tiles) // cols)
    out = np.zeros((rows * h, cols * w, 3), np.uint8)
    for k, t in enumerate(tiles):
        r, c = divmod(k, cols)
        out[r * h : r * h + t.shape[0], c * w : c * w + t.shape[1]] = t
    if label:
        cv2.putText(out, label, (6, out.shape[0] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out
