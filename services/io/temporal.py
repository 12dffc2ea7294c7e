"""The stored form of the temporal stage's checkpoint (:class:`~services.pipeline.records.TemporalState`).

One ``.npz`` blob (deflated): the scalars and the pending answers as one JSON document (``meta``),
and per track its trellis arrays (each window frame's nodes, the List Viterbi's state) and, with
``st-det-pred``, its texture (the texels' filters and what adaptation remembers, ``t<k>.tex.``) under
``t<k>.`` keys; a checkpoint without texture reads back as one. Reading it back gives a state from
which the stage continues exactly as the written one would have (tested).
"""

from __future__ import annotations

import io
import json
from dataclasses import asdict
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.pipeline.records import Pending, PersonAnswer, Pose3D, TemporalState, Track
from services.temporal.list_viterbi import WindowState
from services.temporal.sampling import PredictionCounts
from services.temporal.trellis import Nodes, TrackWindow
from services.texture.adapt import GROUP_NAMES, TrackTexture

TEMPORAL_STATE_VERSION = 1


def _floats(a: NDArray[Any] | None) -> list[Any] | None:
    return None if a is None else np.asarray(a, dtype=np.float64).tolist()


def _array(v: Any, shape: tuple[int, ...]) -> NDArray[np.float64] | None:
    return None if v is None else np.asarray(v, dtype=np.float64).reshape(shape)


def _required(v: Any, shape: tuple[int, ...], what: str) -> NDArray[np.float64]:
    out = _array(v, shape)
    if out is None:
        raise ValueError(f"not a temporal-stage checkpoint: {what} is missing")
    return out


def _pose(p: Pose3D | None) -> dict[str, Any] | None:
    if p is None:
        return None
    return {"root": _floats(p.root), "angles": _floats(p.angles), "joints": _floats(p.joints), "error_cm": p.error_cm}


def _unpose(d: dict[str, Any] | None) -> Pose3D | None:
    if d is None:
        return None
    return Pose3D(
        root=_required(d["root"], (3,), "an answer's root"),
        angles=_array(d["angles"], (13,)),
        joints=_array(d["joints"], (8, 3)),
        error_cm=d["error_cm"],
    )


def _answer(a: PersonAnswer) -> dict[str, Any]:
    return {
        "frame_index": a.frame_index,
        "person_id": a.person_id,
        "online": _pose(a.online),
        "smoothed": _pose(a.smoothed),
        "root_error_cm": a.root_error_cm,
        "log_likelihood": a.log_likelihood,
        "candidate_count": a.candidate_count,
        "seconds": a.seconds,
    }


def _unanswer(d: dict[str, Any]) -> PersonAnswer:
    online = _unpose(d["online"])
    if online is None:
        raise ValueError("not a temporal-stage checkpoint: an answer has no on-line pose")
    return PersonAnswer(
        frame_index=int(d["frame_index"]),
        person_id=int(d["person_id"]),
        online=online,
        smoothed=_unpose(d["smoothed"]),
        root_error_cm=d["root_error_cm"],
        log_likelihood=d["log_likelihood"],
        candidate_count=int(d["candidate_count"]),
        seconds=float(d["seconds"]),
    )


def encode_temporal_state(state: TemporalState) -> bytes:
    """The checkpoint blob of ``state`` (:func:`decode_temporal_state` reads it)."""
    arrays: dict[str, NDArray[Any]] = {}
    tracks = []
    for k, t in enumerate(state.tracks):
        doc: dict[str, Any] = {
            "id": t.id,
            "root": _floats(t.root),
            "last_seen": t.last_seen,
            "pending": [{"answer": _answer(p.answer), "truth": _floats(p.truth)} for p in t.pending],
            "window": None,
        }
        w = t.window
        if w is not None:
            doc["window"] = {"last_found": w.last_found, "frames": len(w.nodes)}
            arrays[f"t{k}.frames"] = np.asarray(w.frames, dtype=np.int64)
            for j, n in enumerate(w.nodes):
                arrays[f"t{k}.n{j}.poses"] = n.poses
                arrays[f"t{k}.n{j}.roots"] = n.roots
                arrays[f"t{k}.n{j}.log_likelihood"] = n.log_likelihood
                arrays[f"t{k}.n{j}.predicted"] = n.predicted
            for name, a in w.viterbi.to_arrays().items():
                arrays[f"t{k}.lv.{name}"] = np.asarray(a)
        x = t.texture
        if x is not None:
            doc["texture"] = {"history": len(x.part_ll), "adaptations": x.adaptations}
            arrays[f"t{k}.tex.mean"] = np.asarray(x.mean, dtype=np.float64)
            arrays[f"t{k}.tex.var"] = np.asarray(x.var, dtype=np.float64)
            arrays[f"t{k}.tex.last_adapted"] = np.asarray(x.last_adapted, dtype=np.int64)
            arrays[f"t{k}.tex.frames"] = np.asarray(x.frames, dtype=np.int64)
            arrays[f"t{k}.tex.thresholds"] = np.asarray(x.thresholds, dtype=np.float64)
            for j, ll in enumerate(x.part_ll):
                arrays[f"t{k}.tex.ll{j}"] = np.asarray(ll, dtype=np.float64)
        tracks.append(doc)
    meta = {
        "version": TEMPORAL_STATE_VERSION,
        "last_index": state.last_index,
        "next_id": state.next_id,
        "predictions": asdict(state.predictions),
        "tracks": tracks,
    }
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]
    return buf.getvalue()


def decode_temporal_state(blob: bytes) -> TemporalState:
    """The state written by :func:`encode_temporal_state`.

    Raises
    ------
    ValueError
        If the blob is not a temporal checkpoint of this version.
    """
    try:
        z = np.load(io.BytesIO(blob), allow_pickle=False)
        meta = json.loads(bytes(z["meta"]).decode())
    except (OSError, KeyError, ValueError) as exc:
        raise ValueError(f"not a temporal-stage checkpoint: {exc}") from exc
    if meta.get("version") != TEMPORAL_STATE_VERSION:
        raise ValueError(f"temporal checkpoint version {meta.get('version')!r}, expected {TEMPORAL_STATE_VERSION}")
    tracks = []
    for k, d in enumerate(meta["tracks"]):
        window = None
        if d["window"] is not None:
            nodes = tuple(
                Nodes(
                    z[f"t{k}.n{j}.poses"].reshape(-1, 13),
                    z[f"t{k}.n{j}.roots"].reshape(-1, 3),
                    z[f"t{k}.n{j}.log_likelihood"].reshape(-1),
                    z[f"t{k}.n{j}.predicted"].reshape(-1).astype(bool),
                )
                for j in range(int(d["window"]["frames"]))
            )
            prefix = f"t{k}.lv."
            lv = WindowState.from_arrays({n[len(prefix) :]: z[n] for n in z.files if n.startswith(prefix)})
            window = TrackWindow(int(d["id"]), z[f"t{k}.frames"], nodes, lv, int(d["window"]["last_found"]))
        root = _required(d["root"], (3,), "a track's root")
        pending = tuple(Pending(_unanswer(p["answer"]), _array(p["truth"], (8, 3))) for p in d["pending"])
        texture = None
        if d.get("texture") is not None:
            p = f"t{k}.tex."
            G = len(GROUP_NAMES)
            texture = TrackTexture(
                mean=z[p + "mean"].reshape(-1, 3),
                var=z[p + "var"].reshape(-1),
                last_adapted=z[p + "last_adapted"].reshape(G).astype(np.int64),
                frames=z[p + "frames"].reshape(-1).astype(np.int64),
                part_ll=tuple(z[f"{p}ll{j}"].reshape(-1, G) for j in range(int(d["texture"]["history"]))),
                thresholds=z[p + "thresholds"].reshape(-1, G),
                adaptations=int(d["texture"]["adaptations"]),
            )
        tracks.append(Track(int(d["id"]), root, int(d["last_seen"]), window, pending, texture))
    return TemporalState(
        last_index=meta["last_index"],
        next_id=int(meta["next_id"]),
        tracks=tuple(tracks),
        predictions=PredictionCounts(**meta["predictions"]),
    )
