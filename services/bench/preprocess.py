"""People detection, root error, mask IoU and speed of pre-processing (``posetrellis bench preprocess``).

The data is a sequence (folder or archive), a folder of sequences, or a Pose2Sim project folder
(``Config.toml``, ``calibration/*.toml``, ``videos/cam*.mp4``, optional ``reference_pose3d*/*.trc``).
Per sequence, in chunks of ``chunk_frames`` as the job pipeline cuts them:

* person detection rate and false positives against ``groundtruth.json`` (a detection matches a
  true person when its position is within ``match_radius`` of the true torso centre; one-to-one,
  by :func:`services.pipeline.evaluate.match_people`);
* root localisation error (cm): distance of matched detections to the true torso centre, and its
  horizontal part;
* foreground mask IoU against ``masks/``, of the improved masks (people's voxels projected back)
  and of the raw background-subtraction masks, per camera and frame, averaged;
* milliseconds per triplet (all cameras of one frame) on one core, without reading the frames;
  ``+warm-up`` spreads the chunks' seeding and warm-up over their frames;
* for a Pose2Sim project: the distance of the detection to the TRC's hips centre and neck.

With several sequences a last row ``all (N)`` pools them: detections and false positives summed,
the root error's mean over all matches, IoU and milliseconds averaged over all frames (the JSON
has it as ``all``).
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.bench.report import BenchReport
from services.io.pose2sim import is_pose2sim_project
from services.preprocess import PreprocessConfig

_ARCHIVES = (".zip", ".tar.gz", ".tgz", ".tar")


def bench_preprocess(
    paths: Sequence[Path],
    config: PreprocessConfig,
    *,
    frames: int | None = None,
    match_radius: float = 0.5,
    threads: int = 1,
    pose2sim_background: str = "none",
    data: str | os.PathLike[str] | None = None,
) -> BenchReport:
    """Pre-process every sequence of ``paths`` and measure detection, root error, mask IoU and speed.

    Parameters
    ----------
    paths : sequence of Path
        Sequences (folders or archives) and Pose2Sim projects, as :func:`discover` finds them.
    config : PreprocessConfig
    frames : int, optional
        Only the first ``frames`` frames of each sequence.
    match_radius : float, metres
        Farthest detection that still matches a true person (and the TRC reference).
    threads : int
        OpenCV threads (1: one core).
    pose2sim_background : {"none", "extrinsics"}
        Pose2Sim projects: seed the background models with the extrinsic calibration photos.
    data : str or path, optional
        What the user named (recorded in the document; default the first path).

    Returns
    -------
    BenchReport
        ``document``: ``data``, ``config``, ``match_radius_m``, ``rows`` (one per sequence), ``all`` (pooled).
    """
    import cv2

    if frames is not None and frames < 1:
        raise ValueError(f"frames must be at least 1, got {frames}")
    if not match_radius > 0:
        raise ValueError(f"match_radius must be positive, got {match_radius}")
    if threads < 1:
        raise ValueError(f"threads must be at least 1, got {threads}")
    if pose2sim_background not in ("none", "extrinsics"):
        raise ValueError(f"pose2sim_background must be 'none' or 'extrinsics', got {pose2sim_background!r}")
    previous = cv2.getNumThreads()
    cv2.setNumThreads(threads)
    rows = []
    try:
        for path in paths:
            opener = _open_pose2sim(path, pose2sim_background) if is_pose2sim_project(path) else _open_sequence(path)
            with opener as src:
                rows.append(_evaluate(src, config, frames, match_radius))
    finally:
        cv2.setNumThreads(previous)
    lines = table_lines(rows)
    lines.append(
        f"(one core: cv2 threads {threads}; voxel {config.voxel_size_m * 100:g} cm, "
        f"bgs_scale {config.bgs_scale:g}, "
        f"chunks of {config.chunk_frames}; ms exclude reading the frames and building the grid; "
        f"+warm adds the chunks' seeding and warm-up)"
    )
    document = {
        "data": os.fspath(data if data is not None else paths[0]),
        "config": config.to_dict(),
        "match_radius_m": match_radius,
        "rows": rows,
        "all": pooled(rows),
    }
    return BenchReport(tuple(lines), document)


# -- sources ------------------------------------------------------------------------------------------
@dataclass
class _Source:
    """What the bench needs of a sequence, whatever its origin."""

    name: str
    rig: Any
    indices: list[int]
    read_frame: Callable[[str, int], NDArray[np.uint8]]
    backgrounds: dict[str, list[NDArray[np.uint8]]]
    truth: Callable[[int], Mapping[int, NDArray[np.float64]]] | None = None
    read_mask: Callable[[str, int], NDArray[np.bool_]] | None = None
    markers: dict[str, NDArray[np.float64]] | None = None
    notes: list[str] = field(default_factory=list)


def _is_sequence(path: Path) -> bool:
    if path.is_file():
        return path.name.lower().endswith(_ARCHIVES)
    if (path / "calibration.json").is_file():
        return True
    subdirs = [p for p in path.iterdir() if p.is_dir() and not p.name.startswith(".")]
    return len(subdirs) == 1 and (subdirs[0] / "calibration.json").is_file()


def discover(data: str | os.PathLike[str]) -> list[Path]:
    """The sequences a path names: a sequence (folder or archive), a Pose2Sim project, or a folder of them.

    Raises
    ------
    FileNotFoundError
        If ``data`` does not exist.
    ValueError
        If it is neither a sequence nor a folder holding one.
    """
    path = Path(data)
    if not path.exists():
        raise FileNotFoundError("no such file or directory")
    if is_pose2sim_project(path) or _is_sequence(path):
        return [path]
    if not path.is_dir():
        raise ValueError("not a sequence folder or archive")
    found = sorted(
        p
        for p in path.iterdir()
        if not p.name.startswith(".")
        and (is_pose2sim_project(p) or (p.is_dir() and _is_sequence(p)) or (p.is_file() and _is_sequence(p)))
    )
    if not found:
        raise ValueError("holds no sequence (a folder with calibration.json, or an archive of one)")
    return found


@contextlib.contextmanager
def _open_sequence(path: Path) -> Iterator[_Source]:
    from services.io.sequence import open_sequence

    with open_sequence(path) as seq:
        yield _Source(
            name=seq.root.name if seq.root.name and not seq.root.name.startswith("posetrellis-seq-") else path.name,
            rig=seq.rig,
            indices=list(seq.indices),
            read_frame=seq.read_frame,
            backgrounds={c: seq.background_frames(c) for c in seq.cameras},
            truth=seq.groundtruth.people if seq.groundtruth is not None else None,
            read_mask=seq.read_mask if seq.has_masks else None,
        )


@contextlib.contextmanager
def _open_pose2sim(path: Path, background: str = "none") -> Iterator[_Source]:
    """A Pose2Sim project as a source: TOML calibration fitted to the videos, TRC markers z-up.

    ``background="extrinsics"`` seeds the background models with the extrinsic calibration photos.
    """
    from services.io.pose2sim import extrinsic_backgrounds, read_pose2sim_project
    from services.io.sequence import Sequence

    # Pose2Sim's own TOML, as the figures in docs/benchmarks.md were made with it
    project = read_pose2sim_project(path, prefer="toml")
    rig = project.rig
    video_of = {c.name: c.video for c in project.cameras}
    notes = [f"{c.name}: {c.change} (fit_to_video)" for c in project.cameras if c.change]
    backgrounds: dict[str, list[NDArray[np.uint8]]] = {}
    if background == "extrinsics":
        backgrounds = {name: [image] for name, image in extrinsic_backgrounds(project).items()}
        notes.append("background models seeded with the extrinsic calibration photos (people stand elsewhere in them)")
    n = project.frames
    seq = Sequence(root=path, rig=rig, indices=list(range(n)), source="videos", _videos=video_of)
    markers = None
    if project.reference is not None:
        from services.io.trc import read_trc

        trc = read_trc(project.reference, z_up=True)
        markers = {m: trc.marker(m)[:n] for m in trc.markers}
        notes.append(
            f"reference {project.reference.name} (Pose2Sim's own estimate, y-up converted to z-up; row k = frame k)"
        )
    try:
        yield _Source(
            name=path.name,
            rig=rig,
            indices=seq.indices,
            read_frame=seq.read_frame,
            backgrounds=backgrounds,
            markers=markers,
            notes=notes,
        )
    finally:
        seq.close()


# -- evaluation -------------------------------------------------------------------------------------------
def _iou(a: NDArray[np.bool_], b: NDArray[np.bool_]) -> float | None:
    union = int((a | b).sum())
    return None if union == 0 else int((a & b).sum()) / union


def _stats(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"mean": None, "median": None, "p90": None}
    v = np.asarray(values)
    return {"mean": float(v.mean()), "median": float(np.median(v)), "p90": float(np.percentile(v, 90))}


def _evaluate(src: _Source, config: Any, frames: int | None, radius: float) -> dict[str, Any]:
    from tqdm import tqdm

    from services.pipeline.evaluate import match_people
    from services.pipeline.frames import preprocessed_frames

    indices = src.indices[:frames] if frames else src.indices
    n_gt = n_matched = n_det = n_fp = 0
    err3: list[float] = []
    err_xy: list[float] = []
    iou_improved: list[float] = []
    iou_raw: list[float] = []
    total_ms: list[float] = []
    cpu_ms: list[float] = []
    warm_ms = 0.0
    grid_ms = 0.0
    read_s = 0.0
    people_per_frame: list[int] = []
    excluded = 0
    ref: dict[str, list[float]] = {"hips_cm": [], "neck_cm": [], "torso_mid_cm": [], "hips_xy_cm": [], "dz_mid_cm": []}
    ref_frames = ref_found = 0

    def timed_read(camera: str, index: int) -> NDArray[np.uint8]:
        nonlocal read_s
        t = time.perf_counter()
        img = src.read_frame(camera, index)
        read_s += time.perf_counter() - t
        return img

    bar = tqdm(total=len(indices), desc=src.name, unit="frame", file=sys.stderr, disable=None, leave=False)
    try:
        for frame in preprocessed_frames(
            timed_read,
            src.rig,
            indices,
            config,
            backgrounds=src.backgrounds or None,
            truth=src.truth,
            progress=bar.update,
        ):
            res = frame.preprocess
            total_ms.append(res.timings_ms["total"])
            cpu_ms.append(res.timings_ms["total_cpu"])
            warm_ms += res.timings_ms.get("warmup", 0.0)
            grid_ms += res.timings_ms.get("grid", 0.0)
            people_per_frame.append(len(res.people))
            excluded += len(src.rig) - len(res.cameras_used)
            pred = np.array([p.position for p in res.people]).reshape(-1, 3)
            n_det += len(pred)
            if frame.truth is not None:
                true = np.array([p[0] for _, p in sorted(frame.truth.items())]).reshape(-1, 3)
                pairs = match_people(pred, true, radius)
                n_gt += len(true)
                n_matched += len(pairs)
                n_fp += len(pred) - len(pairs)
                for r, c in pairs:
                    err3.append(100 * float(np.linalg.norm(pred[r] - true[c])))
                    err_xy.append(100 * float(np.linalg.norm(pred[r, :2] - true[c, :2])))
            if src.read_mask is not None:
                for cam in src.rig.cameras:
                    truth_mask = src.read_mask(cam.name, res.index)
                    a = _iou(res.improved_mask(cam.name, truth_mask.shape), truth_mask)
                    b = _iou(res.foreground[cam.name], truth_mask)
                    if a is not None:
                        iou_improved.append(a)
                    if b is not None:
                        iou_raw.append(b)
            if src.markers is not None:
                k = res.index
                hips = 0.5 * (src.markers["RHip"][k] + src.markers["LHip"][k])
                neck = src.markers["Neck"][k]
                mid = 0.5 * (hips + neck)
                finite = bool(np.all(np.isfinite(mid)))
                ref_frames += finite
                if finite and len(pred):
                    best = pred[np.argmin(np.linalg.norm(pred - mid, axis=1))]
                    ref_found += bool(np.linalg.norm(best - mid) <= radius)
                    ref["hips_cm"].append(100 * float(np.linalg.norm(best - hips)))
                    ref["neck_cm"].append(100 * float(np.linalg.norm(best - neck)))
                    ref["torso_mid_cm"].append(100 * float(np.linalg.norm(best - mid)))
                    ref["hips_xy_cm"].append(100 * float(np.linalg.norm(best[:2] - hips[:2])))
                    ref["dz_mid_cm"].append(100 * float(best[2] - mid[2]))
    finally:
        bar.close()
    n = len(total_ms)
    row: dict[str, Any] = {
        "sequence": src.name,
        "frames": n,
        "cameras": len(src.rig),
        "size": f"{src.rig.cameras[0].width}x{src.rig.cameras[0].height}",
        "detections": n_det,
        "people_per_frame": _stats([float(x) for x in people_per_frame]),
        "cameras_excluded": excluded,
        "ms_per_triplet": float(np.mean(total_ms)) if n else None,
        "ms_per_triplet_p90": float(np.percentile(total_ms, 90)) if n else None,
        "cpu_ms_per_triplet": float(np.mean(cpu_ms)) if n else None,
        "ms_per_triplet_with_warmup": (sum(total_ms) + warm_ms) / n if n else None,
        "grid_build_ms": grid_ms,
        "read_ms_per_triplet": 1e3 * read_s / n if n else None,
        "notes": src.notes,
    }
    if src.truth is not None:
        row.update(
            {
                "true_people": n_gt,
                "detection_rate": n_matched / n_gt if n_gt else None,
                "false_positives": n_fp,
                "false_positives_per_frame": n_fp / n if n else None,
                "root_error_cm": _stats(err3),
                "root_error_xy_cm": _stats(err_xy),
            }
        )
    if src.read_mask is not None:
        row["mask_iou_improved"] = float(np.mean(iou_improved)) if iou_improved else None
        row["mask_iou_raw"] = float(np.mean(iou_raw)) if iou_raw else None
    if src.markers is not None:
        row["reference"] = {k: _stats(v) for k, v in ref.items()}
        row["reference_found_rate"] = ref_found / ref_frames if ref_frames else None
    return row


# -- figures ---------------------------------------------------------------------------------------------
def pooled(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Figures over all sequences: detections and false positives summed, means weighted by frames or matches."""

    def wmean(key: str, weight: str) -> float | None:
        pairs = [(r[key], r[weight]) for r in rows if r.get(key) is not None and r.get(weight)]
        total = sum(w for _, w in pairs)
        return sum(v * w for v, w in pairs) / total if total else None

    out: dict[str, Any] = {
        "sequence": f"all ({len(rows)})",
        "frames": sum(r["frames"] for r in rows),
        "cameras": max((r["cameras"] for r in rows), default=0),
        "ms_per_triplet": wmean("ms_per_triplet", "frames"),
        "cpu_ms_per_triplet": wmean("cpu_ms_per_triplet", "frames"),
        "ms_per_triplet_with_warmup": wmean("ms_per_triplet_with_warmup", "frames"),
        "mask_iou_improved": wmean("mask_iou_improved", "frames"),
        "mask_iou_raw": wmean("mask_iou_raw", "frames"),
    }
    truth = [r for r in rows if r.get("true_people") is not None]
    if truth:
        n_gt = sum(r["true_people"] for r in truth)
        matched = [dict(r, matched=round((r["detection_rate"] or 0.0) * r["true_people"])) for r in truth]
        n_matched = sum(r["matched"] for r in matched)
        means = [(r["root_error_cm"]["mean"], r["matched"]) for r in matched if r["matched"]]
        out.update(
            {
                "true_people": n_gt,
                "detection_rate": n_matched / n_gt if n_gt else None,
                "false_positives": sum(r["false_positives"] for r in truth),
                "root_error_cm": {
                    "mean": sum(v * w for v, w in means) / n_matched if n_matched else None,
                    "median": None,
                },
            }
        )
    return out


def _fmt(x: Any, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def table_lines(rows: list[dict[str, Any]]) -> list[str]:
    """The printed table: one row per sequence (and the pooled row with several), then the notes."""
    out: list[str] = []
    head = (
        f"{'sequence':<24} {'frames':>6} {'cams':>4} {'det.rate':>8} {'FP':>5} {'root cm':>8} {'med cm':>7} "
        f"{'IoU impr':>8} {'IoU raw':>8} {'ms/trip':>8} {'cpu ms':>7} {'+warm':>7}"
    )
    out.append(head)
    for r in [*rows, pooled(rows)] if len(rows) > 1 else rows:
        root = r.get("root_error_cm") or {}
        out.append(
            f"{r['sequence'][:24]:<24} {r['frames']:>6} {r['cameras']:>4} {_fmt(r.get('detection_rate'), '.3f'):>8} "
            f"{_fmt(r.get('false_positives'), 'd'):>5} {_fmt(root.get('mean'), '.1f'):>8} "
            f"{_fmt(root.get('median'), '.1f'):>7} {_fmt(r.get('mask_iou_improved'), '.3f'):>8} "
            f"{_fmt(r.get('mask_iou_raw'), '.3f'):>8} {_fmt(r['ms_per_triplet'], '.1f'):>8} "
            f"{_fmt(r['cpu_ms_per_triplet'], '.1f'):>7} "
            f"{_fmt(r['ms_per_triplet_with_warmup'], '.1f'):>7}"
        )
    for r in rows:
        for note in r.get("notes", []):
            out.append(f"  {r['sequence']}: {note}")
        if "reference" in r:
            ref = r["reference"]
            out.append(
                f"  {r['sequence']}: a detection within --match-radius of the TRC's hips-neck midpoint in "
                f"{_fmt(r['reference_found_rate'], '.0%')} of the frames, {r['people_per_frame']['mean']:.2f} "
                f"detections/frame; nearest detection vs TRC: hips centre {_fmt(ref['hips_cm']['median'], '.1f')} cm "
                f"(horizontal {_fmt(ref['hips_xy_cm']['median'], '.1f')}), "
                f"neck {_fmt(ref['neck_cm']['median'], '.1f')} cm, "
                f"hips-neck midpoint {_fmt(ref['torso_mid_cm']['median'], '.1f')} cm "
                f"(height {_fmt(ref['dz_mid_cm']['median'], '+.1f')} cm); medians over frames"
            )
    return out
