"""A job's answers drawn on a sequence's views: one frame (the dashboard's overlay image) or an MP4 of them all
(``posetrellis export --format overlay``)."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Mapping
from collections.abc import Sequence as Seq
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.body.model import POSE_NAMES
from services.geometry.camera import Rig
from services.io.sequence import Sequence, open_sequence
from services.render.model import ModelRenderer
from services.render.overlay import overlay_views


def overlay_frame(
    seq: Sequence,
    index: int,
    answers: Seq[tuple[int, ArrayLike, ArrayLike]],
    renderer: ModelRenderer,
    *,
    cameras: Seq[str] | None = None,
    scale: float = 0.25,
    columns: int | None = None,
    label: str = "",
) -> NDArray[np.uint8]:
    """One frame of a sequence with each answer's model drawn in (:func:`overlay_views`), the chosen cameras tiled.

    Parameters
    ----------
    seq : an opened sequence
    index : the frame index
    answers : (person id, (13,) pose radians, (3,) root metres) per answer of the frame
    renderer : ModelRenderer
    cameras : camera names to show, in this order (default every camera of the rig)
    scale, columns, label : as for :func:`overlay_views`

    Returns
    -------
    (H', W', 3) uint8 BGR image

    Raises
    ------
    ValueError
        If a camera is not the sequence's, or the frame index is not one of its frames.
    """
    names = list(seq.cameras if cameras is None else cameras)
    unknown = [c for c in names if c not in seq.cameras]
    if unknown or not names:
        raise ValueError(
            f"no camera {', '.join(map(repr, unknown)) or 'given'}; this sequence has {', '.join(seq.cameras)}"
        )
    rig = Rig(cameras=tuple(seq.rig[c] for c in names), fps=seq.rig.fps)
    images = {c: seq.read_frame(c, index) for c in names}
    return overlay_views(images, rig, answers, renderer, scale, columns, label)


def write_overlay_video(
    result_doc: Mapping[str, Any],
    sequence: str | os.PathLike[str],
    path: str | os.PathLike[str],
    *,
    scale: float = 0.25,
    columns: int | None = None,
) -> int:
    """Write an MP4 (``mp4v``) of the sequence's views with each answer's model drawn in, one video frame
    per frame of the result, at the sequence's frame rate; returns the number of frames written.

    Each person's on-line answer is drawn in its track's colour (blended and outlined); a frame
    without an answer shows the views alone. Written to a temporary name and renamed.

    Raises
    ------
    ValueError
        If the result is not for this sequence's cameras or names a frame the sequence lacks.
    """
    frames = result_doc.get("frames") if isinstance(result_doc, Mapping) else None
    if not isinstance(frames, list):
        raise ValueError("not a result document: it needs a 'frames' list")
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    renderer = ModelRenderer()
    fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=".mp4", dir=target.parent)
    os.close(fd)
    writer = None
    n = 0
    try:
        with open_sequence(sequence) as seq:
            cams = (result_doc.get("sequence") or {}).get("cameras")
            if cams is not None and list(cams) != list(seq.cameras):
                raise ValueError(f"the result is for cameras {cams}, the sequence has {list(seq.cameras)}")
            for frame in frames:
                index = int(frame["index"])
                answers = [
                    (int(p["id"]), [p["angles"][a] for a in POSE_NAMES], p["root"])
                    for p in frame.get("people") or ()
                    if p.get("angles") is not None
                ]
                tile = overlay_frame(
                    seq, index, answers, renderer, scale=scale, columns=columns, label=f"frame {index}"
                )
                tile = tile[: tile.shape[0] // 2 * 2, : tile.shape[1] // 2 * 2]
                if writer is None:
                    fps = float(seq.rig.fps or 20.0)
                    writer = cv2.VideoWriter(tmp, cv2.VideoWriter.fourcc(*"mp4v"), fps, (tile.shape[1], tile.shape[0]))
                    if not writer.isOpened():
                        raise ValueError(f"{target}: OpenCV cannot write MP4 video here")
                writer.write(np.ascontiguousarray(tile))
                n += 1
        if writer is not None:
            writer.release()
            writer = None
        os.replace(tmp, target)
    except BaseException:
        if writer is not None:
            writer.release()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return n
