"""The stored form of stage records: one writer and one reader per record.

A :class:`~services.pipeline.records.FrameObservation` is stored as a small JSON document (what a
person reading the database wants to see: people, regions of interest, counts, timings) plus one
binary blob holding every array (``.npz``, deflated): candidates and verified hypotheses at full
float64 precision, and the image evidence (edges and masks, bit-packed).
Reading the pair back gives records equal to the written ones, so a hypothesis scores the same
against the stored evidence as it did in stage 1. A :class:`~services.pipeline.records.TrajectoryState`
is stored as JSON.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.pipeline.records import (
    Candidates,
    FrameObservation,
    Hypotheses,
    PersonObservation,
    TrajectoryState,
    VerifyStats,
    ViewRecord,
)
from services.verify.evidence import PersonEvidence, ViewEvidence

OBSERVATION_VERSION = 2
"""Version of the stored observation (1: the JSON-only payload of earlier releases, not readable)."""


def _floats(values: Any) -> list[float]:
    return [float(x) for x in values]


def _box(v: Any) -> tuple[int, int, int, int]:
    a, b, c, d = (int(x) for x in v)
    return a, b, c, d


def _pack_bits(a: NDArray[np.bool_]) -> NDArray[np.uint8]:
    return np.packbits(np.asarray(a, dtype=bool), axis=None)


def _unpack_bits(packed: NDArray[np.uint8], shape: tuple[int, int]) -> NDArray[np.bool_]:
    n = int(shape[0]) * int(shape[1])
    return np.unpackbits(packed, count=n).astype(bool).reshape(shape)


def encode_observation(obs: FrameObservation) -> tuple[dict[str, Any], bytes]:
    """The stored form of a frame observation: ``(payload, data)``, JSON-ready and binary.

    See :func:`decode_observation` for the reader.
    """
    arrays: dict[str, NDArray[Any]] = {}
    people = []
    for k, p in enumerate(obs.people):
        c, h = p.candidates, p.hypotheses
        for name, a in (
            ("cand_poses", c.poses),
            ("cand_roots", c.roots),
            ("cand_scores", c.scores),
            ("hyp_poses", h.poses),
            ("hyp_roots", h.roots),
            ("hyp_log_likelihood", h.log_likelihood),
            ("hyp_part_log_likelihood", h.part_log_likelihood),
            ("hyp_shape_distance", h.shape_distance),
            ("hyp_cameras", h.cameras),
            ("hyp_candidate_rank", h.candidate_rank),
        ):
            arrays[f"p{k}.{name}"] = np.ascontiguousarray(a)
        evidence = None
        if p.evidence is not None:
            views = []
            for j, v in enumerate(p.evidence.views):
                arrays[f"p{k}.v{j}.edges"] = _pack_bits(v.edges)
                arrays[f"p{k}.v{j}.mask"] = _pack_bits(v.mask)
                views.append(
                    {
                        "camera": v.camera,
                        "bbox": [int(x) for x in v.bbox],
                        "window": [int(x) for x in v.window],
                        "scale": float(v.scale),
                        "visible": bool(v.visible),
                    }
                )
            evidence = {"position": _floats(p.evidence.position), "views": views}
        people.append(
            {
                "id": int(p.id),
                "position": _floats(p.position),
                "lower": _floats(p.lower),
                "upper": _floats(p.upper),
                "height_m": float(p.height_m),
                "n_voxels": int(p.n_voxels),
                "views": [
                    {
                        "camera": v.camera,
                        "bbox": [int(x) for x in v.bbox],
                        "scale": float(v.scale),
                        "visible": v.visible,
                    }
                    for v in p.views
                ],
                "candidates": {"total": int(c.total), "kept": len(c)},
                "hypotheses": {
                    "kept": len(h),
                    "stats": {
                        "hypotheses": h.stats.hypotheses,
                        "evaluated": h.stats.evaluated,
                        "prototypes": h.stats.prototypes,
                        "expanded": h.stats.expanded,
                        "observations": h.stats.observations,
                        "ms": float(h.stats.ms),
                    },
                },
                "evidence": evidence,
            }
        )
    payload = {
        "version": OBSERVATION_VERSION,
        "index": int(obs.index),
        "seconds": float(obs.seconds),
        "timings_ms": {k: float(v) for k, v in obs.timings_ms.items()},
        "people": people,
    }
    buf = io.BytesIO()
    np.savez_compressed(buf, allow_pickle=False, **arrays)
    return payload, buf.getvalue()


def decode_observation(payload: Mapping[str, Any], data: bytes | None) -> FrameObservation:
    """Read back what :func:`encode_observation` wrote.

    Raises
    ------
    ValueError
        If the payload is of another version (an observation stored by an older release: rerun its job)
        or the blob is missing.
    """
    version = payload.get("version")
    if version != OBSERVATION_VERSION:
        raise ValueError(
            f"the observation of frame {payload.get('index', '?')} was stored in format {version or 1}, "
            f"not {OBSERVATION_VERSION} (by an older posetrellis); run the job again"
        )
    if data is None:
        raise ValueError(f"the observation of frame {payload['index']} has no array data")
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        arrays = {name: z[name] for name in z.files}
    people = []
    for k, p in enumerate(payload["people"]):

        def a(name: str, k: int = k) -> NDArray[Any]:
            return arrays[f"p{k}.{name}"]

        stats = p["hypotheses"]["stats"]
        evidence = None
        if p["evidence"] is not None:
            views = []
            for j, v in enumerate(p["evidence"]["views"]):
                _, _, w, h = v["bbox"]
                views.append(
                    ViewEvidence(
                        camera=v["camera"],
                        bbox=_box(v["bbox"]),
                        window=_box(v["window"]),
                        scale=float(v["scale"]),
                        visible=bool(v["visible"]),
                        edges=_unpack_bits(arrays[f"p{k}.v{j}.edges"], (h, w)),
                        mask=_unpack_bits(arrays[f"p{k}.v{j}.mask"], (h, w)),
                    )
                )
            evidence = PersonEvidence(
                position=np.asarray(p["evidence"]["position"], dtype=np.float64), views=tuple(views)
            )
        people.append(
            PersonObservation(
                id=int(p["id"]),
                position=np.asarray(p["position"], dtype=np.float64),
                lower=np.asarray(p["lower"], dtype=np.float64),
                upper=np.asarray(p["upper"], dtype=np.float64),
                height_m=float(p["height_m"]),
                n_voxels=int(p["n_voxels"]),
                views=tuple(
                    ViewRecord(v["camera"], _box(v["bbox"]), float(v["scale"]), bool(v["visible"])) for v in p["views"]
                ),
                candidates=Candidates(
                    poses=a("cand_poses"),
                    roots=a("cand_roots"),
                    scores=a("cand_scores"),
                    total=int(p["candidates"]["total"]),
                ),
                hypotheses=Hypotheses(
                    poses=a("hyp_poses"),
                    roots=a("hyp_roots"),
                    log_likelihood=a("hyp_log_likelihood"),
                    part_log_likelihood=a("hyp_part_log_likelihood"),
                    shape_distance=a("hyp_shape_distance"),
                    cameras=a("hyp_cameras"),
                    candidate_rank=a("hyp_candidate_rank"),
                    stats=VerifyStats(
                        hypotheses=int(stats["hypotheses"]),
                        evaluated=int(stats["evaluated"]),
                        prototypes=int(stats["prototypes"]),
                        expanded=int(stats["expanded"]),
                        observations=int(stats["observations"]),
                        ms=float(stats["ms"]),
                    ),
                ),
                evidence=evidence,
            )
        )
    return FrameObservation(
        index=int(payload["index"]),
        people=tuple(people),
        timings_ms={k: float(v) for k, v in payload["timings_ms"].items()},
        seconds=float(payload["seconds"]),
    )


def encode_state(state: TrajectoryState) -> dict[str, Any]:
    """The JSON form of a trajectory state (:func:`decode_state` reads it)."""
    return {
        "last_index": state.last_index,
        "next_id": int(state.next_id),
        "tracks": [{"id": int(i), "root": _floats(r)} for i, r in zip(state.track_ids, state.track_roots, strict=True)],
    }


def decode_state(doc: Mapping[str, Any]) -> TrajectoryState:
    tracks = list(doc.get("tracks", []))
    return TrajectoryState(
        last_index=None if doc.get("last_index") is None else int(doc["last_index"]),
        next_id=int(doc["next_id"]),
        track_ids=np.array([int(t["id"]) for t in tracks], dtype=np.int64),
        track_roots=np.array([t["root"] for t in tracks], dtype=np.float64).reshape(-1, 3),
    )
