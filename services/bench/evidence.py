"""``posetrellis bench evidence``: what keeping stage 1's evidence for the later stages costs.

Stage 1 stores, per person and frame, the verified hypotheses and the image evidence that the
pre-processing derived (edges and masks in the regions of interest; :mod:`services.io.records`);
the colours the texture terms need are the frame's images, read again from the stored sequence.
The alternatives were to store colour crops too, or to recompute the pre-processing in the
trajectory stage. This benchmark runs stage 1 on sequences and reports, per person-frame, the stored
bytes (JSON payload, binary arrays, of those the edges and masks and the hypotheses and candidates)
and what lossless colour crops of the rendering windows would add (PNG); per frame, the
milliseconds to encode and decode a frame's records, to read the frame's images, and to rebuild
verification's observations (with colours) from them; beside them, the milliseconds the
pre-processing of a frame takes (what recomputing would cost per frame, before any warm-up).
"""

from __future__ import annotations

import io
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from services.bench.report import BenchReport
from services.hypotheses import load_library
from services.io.records import decode_observation, encode_observation
from services.io.sequence import open_sequence
from services.pipeline.config import PipelineConfig, job_chunks
from services.pipeline.frames import sequence_backgrounds
from services.pipeline.records import FrameObservation
from services.pipeline.stages import detect_chunk
from services.verify import observations


def _blob_parts(data: bytes) -> dict[str, int]:
    """Compressed bytes of the blob's members, grouped: edges and masks, hypotheses and candidates."""
    import zipfile

    out = {"edges_masks": 0, "arrays": 0}
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        for info in zf.infolist():
            name = info.filename
            if name.endswith((".edges.npy", ".mask.npy")):
                out["edges_masks"] += info.compress_size
            else:
                out["arrays"] += info.compress_size
    return out


def _colour_png_bytes(obs: FrameObservation, images: dict[str, NDArray[np.uint8]]) -> int:
    """What storing the rendering windows' colours losslessly (PNG) would take for a frame."""
    total = 0
    for p in obs.people:
        for v in p.evidence.views if p.evidence is not None else ():
            a0, b0, w, h = v.window
            ok, png = cv2.imencode(".png", images[v.camera][b0 : b0 + h, a0 : a0 + w])
            total += int(png.size) if ok else 0
    return total


def bench_evidence(
    sequences: Sequence[Path],
    config: PipelineConfig,
    frames: int,
    progress: Callable[[int], None] | None = None,
) -> BenchReport:
    """Stage 1 on the first ``frames`` frames of each sequence, then the stored form's sizes and times.

    Parameters
    ----------
    sequences : sequence of Path
    config : PipelineConfig
        The job configuration (it must name a library: without one there is no evidence).
    frames : int
        Frames per sequence, from the first.
    progress : callable, optional
        Called with each chunk's frame count.

    Returns
    -------
    BenchReport
        ``document``: ``bytes_per_person_frame`` (``payload``, ``data`` and of the data
        ``edges_masks``, ``arrays``; ``colour_png``, not stored), ``ms_per_frame`` (``encode``,
        ``decode``, ``read_images``, ``observations``, ``preprocess``), ``frames``, ``person_frames``.
    """
    if config.library is None:
        raise ValueError("bench evidence needs a library (verification keeps the evidence)")
    if frames < 1:
        raise ValueError(f"frames must be at least 1, got {frames}")
    library = load_library(config.library)
    person_frames = n_frames = 0
    sums = {"payload": 0, "data": 0, "edges_masks": 0, "arrays": 0, "colour_png": 0}
    ms = {"encode": 0.0, "decode": 0.0, "read_images": 0.0, "observations": 0.0, "preprocess": 0.0}
    for path in sequences:
        with open_sequence(path) as seq:
            indices = list(seq.indices[:frames])
            for chunk in job_chunks(indices, config):
                obs = detect_chunk(
                    seq.read_frame, seq.rig, chunk, seq.indices, config, sequence_backgrounds(seq), library
                )
                for o in obs:
                    n_frames += 1
                    person_frames += len(o.people)
                    ms["preprocess"] += float(o.timings_ms.get("total", 0.0))
                    t0 = time.perf_counter()
                    payload, data = encode_observation(o)
                    t1 = time.perf_counter()
                    back = decode_observation(json.loads(json.dumps(payload)), data)
                    t2 = time.perf_counter()
                    images = {c: seq.read_frame(c, o.index) for c in seq.cameras}
                    t3 = time.perf_counter()
                    for p in back.people:
                        if p.evidence is not None:
                            observations(p.evidence, seq.rig, config.verify, images)
                    t4 = time.perf_counter()
                    ms["encode"] += 1e3 * (t1 - t0)
                    ms["decode"] += 1e3 * (t2 - t1)
                    ms["read_images"] += 1e3 * (t3 - t2)
                    ms["observations"] += 1e3 * (t4 - t3)
                    sums["colour_png"] += _colour_png_bytes(back, images)
                    sums["payload"] += len(json.dumps(payload).encode())
                    sums["data"] += len(data)
                    for k, v in _blob_parts(data).items():
                        sums[k] += v
                if progress is not None:
                    progress(len(chunk))
    per_pf = {k: v / max(person_frames, 1) for k, v in sums.items()}
    per_frame = {k: v / max(n_frames, 1) for k, v in ms.items()}
    doc = {
        "sequences": [str(p) for p in sequences],
        "frames": n_frames,
        "person_frames": person_frames,
        "bytes_per_person_frame": per_pf,
        "ms_per_frame": per_frame,
        "library_hash": config.library_hash,
        "config": config.to_dict(),
    }
    lines = [
        f"{len(sequences)} sequence(s), {n_frames} frames, {person_frames} person-frames",
        "stored per person-frame:",
        f"  {'JSON payload':<34} {per_pf['payload'] / 1024:8.1f} KiB",
        f"  {'binary arrays (compressed)':<34} {per_pf['data'] / 1024:8.1f} KiB",
        f"  {'  of which edges and masks':<34} {per_pf['edges_masks'] / 1024:8.1f} KiB",
        f"  {'  of which hypotheses, candidates':<34} {per_pf['arrays'] / 1024:8.1f} KiB",
        f"  {'(colour windows as PNG, not stored)':<34} {per_pf['colour_png'] / 1024:8.1f} KiB",
        "milliseconds per frame (one core):",
        f"  {'encode (stage 1, storing)':<34} {per_frame['encode']:8.1f}",
        f"  {'decode (trajectory stage, reading)':<34} {per_frame['decode']:8.1f}",
        f"  {'read the frame images (colours)':<34} {per_frame['read_images']:8.1f}",
        f"  {'observations from the evidence':<34} {per_frame['observations']:8.1f}",
        f"  {'pre-processing (to recompute)':<34} {per_frame['preprocess']:8.1f}  (before any warm-up)",
    ]
    return BenchReport(tuple(lines), doc)
