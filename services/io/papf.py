"""The stored form of the PAPF stage's checkpoint (:class:`~services.pipeline.papf.PapfState`).

One ``.npz`` blob like the temporal stage's (:mod:`services.io.temporal`): the scalars as one JSON
document (``meta``, with ``kind`` ``"papf"``) and each track's particles at full precision under
``t<k>.particles``. :func:`decode_stage_blob` reads either kind of blob (the temporal one has no
``kind``).
"""

from __future__ import annotations

import io
import json
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.baselines.papf import STATE_DIM
from services.io.temporal import decode_temporal_state
from services.pipeline.papf import PapfState, PapfTrack
from services.pipeline.records import TemporalState

PAPF_STATE_VERSION = 1
KIND = "papf"


def encode_papf_state(state: PapfState) -> bytes:
    """The checkpoint blob of ``state`` (:func:`decode_papf_state` reads it)."""
    arrays: dict[str, NDArray[Any]] = {}
    tracks = []
    for k, t in enumerate(state.tracks):
        tracks.append(
            {
                "id": t.id,
                "root": np.asarray(t.root, dtype=np.float64).tolist(),
                "last_seen": t.last_seen,
                "updated": t.updated,
                "particles": t.particles is not None,
            }
        )
        if t.particles is not None:
            arrays[f"t{k}.particles"] = np.ascontiguousarray(t.particles, dtype=np.float64)
    meta = {
        "kind": KIND,
        "version": PAPF_STATE_VERSION,
        "first_index": state.first_index,
        "last_index": state.last_index,
        "next_id": state.next_id,
        "late_inits": state.late_inits,
        "handovers": state.handovers,
        "started": list(state.started),
        "uninitialised": state.uninitialised,
        "tracks": tracks,
    }
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]
    return buf.getvalue()


def _meta(blob: bytes) -> tuple[Any, dict[str, Any]]:
    try:
        z = np.load(io.BytesIO(blob), allow_pickle=False)
        return z, json.loads(bytes(z["meta"]).decode())
    except (OSError, KeyError, ValueError) as exc:
        raise ValueError(f"not a trajectory-stage checkpoint: {exc}") from exc


def decode_papf_state(blob: bytes) -> PapfState:
    """The state written by :func:`encode_papf_state`.

    Raises
    ------
    ValueError
        If the blob is not a PAPF checkpoint of this version.
    """
    z, meta = _meta(blob)
    if meta.get("kind") != KIND:
        raise ValueError(f"not a papf checkpoint (kind {meta.get('kind')!r})")
    if meta.get("version") != PAPF_STATE_VERSION:
        raise ValueError(f"papf checkpoint version {meta.get('version')!r}, expected {PAPF_STATE_VERSION}")
    tracks = []
    try:
        for k, d in enumerate(meta["tracks"]):
            particles = z[f"t{k}.particles"].reshape(-1, STATE_DIM) if d["particles"] else None
            root = np.asarray(d["root"], dtype=np.float64).reshape(3)
            tracks.append(PapfTrack(int(d["id"]), root, int(d["last_seen"]), particles, int(d["updated"])))
        return PapfState(
            first_index=meta["first_index"],
            last_index=meta["last_index"],
            next_id=int(meta["next_id"]),
            tracks=tuple(tracks),
            late_inits=int(meta["late_inits"]),
            handovers=int(meta["handovers"]),
            started=tuple(int(i) for i in meta["started"]),
            uninitialised=int(meta["uninitialised"]),
        )
    except (KeyError, ValueError, TypeError) as exc:
        raise ValueError(f"not a papf checkpoint: {exc}") from exc


def decode_stage_blob(blob: bytes) -> TemporalState | PapfState:
    """A binary trajectory checkpoint of either kind: the particle filter's or the temporal stage's."""
    _, meta = _meta(blob)
    if meta.get("kind") == KIND:
        return decode_papf_state(blob)
    return decode_temporal_state(blob)
