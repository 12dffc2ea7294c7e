"""An overlay video of a job's answers on a sequence's views (``posetrellis export --format overlay``)."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from services.body.model import POSE_NAMES
from services.io.sequence import open_sequence
from services.render.model import ModelRenderer
from services.render.overlay import overlay_views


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
                images = {c: seq.read_frame(c, index) for c in seq.cameras}
                tile = overlay_views(images, seq.rig, answers, renderer, scale, columns, f"frame {index}")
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
