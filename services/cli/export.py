"""``posetrellis export``: a job's result as OpenSim / Pose2Sim TRC or as BVH."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from services.cli.errors import CliError


def register(sub: Any) -> None:
    p = sub.add_parser(
        "export",
        help="write a job's result as TRC (markers) or BVH (the upper-body model's motion)",
        description=(
            "Write the result document of a job (posetrellis run --out RESULT.json, GET /jobs/{id}/result) as an "
            "OpenSim / Pose2Sim TRC file (our 8 joints as markers, metres, Pose2Sim's y-up axes) or as a BVH file "
            "(the upper-body model's hierarchy with its angles, metres, y up; Blender imports it). "
            "Axes and names: docs/formats.md."
        ),
    )
    p.add_argument("result", metavar="RESULT.json", help="a result document")
    p.add_argument(
        "--format",
        required=True,
        choices=["trc", "bvh", "overlay"],
        help="trc: joint markers; bvh: the model's motion; overlay: an MP4 of the model drawn on the views "
        "(needs --sequence)",
    )
    p.add_argument("--out", required=True, metavar="FILE", help="where to write it")
    p.add_argument(
        "--person", type=int, default=None, help="bvh: whose motion (default: the person answered most often)"
    )
    p.add_argument(
        "--smoothed",
        action="store_true",
        help="trc: the temporal configurations' smoothed answers instead of the on-line ones",
    )
    p.add_argument("--sequence", metavar="SEQ", help="overlay: the sequence the result was made from")
    p.add_argument("--scale", type=float, default=0.25, help="overlay: size of each view in the video (default 0.25)")
    p.set_defaults(handler=_export)


def _export(args: argparse.Namespace) -> int:
    from services.io.bvh import person_angles, write_result_bvh
    from services.io.files import atomic_write_bytes, read_json
    from services.io.trc import write_result_trc

    doc = read_json(args.result)
    if not isinstance(doc, dict):
        raise CliError(f"{args.result}: not a result document (expected a JSON object)")
    out = Path(args.out)
    if args.format != "overlay" and args.sequence is not None:
        raise CliError("--sequence is for --format overlay")
    if args.format == "overlay":
        from services.io.overlay import write_overlay_video

        if args.sequence is None:
            raise CliError("--format overlay needs --sequence SEQ (the sequence the result was made from)")
        n = write_overlay_video(doc, args.sequence, out, scale=args.scale)
        print(f"overlay video written to {out} ({n} frames)")
        return 0
    if args.format == "trc":
        if args.person is not None:
            raise CliError("--person is for --format bvh; a TRC file holds every person")
        text = write_result_trc(doc, smoothed=args.smoothed, name=out.name)
        what = "markers of every person"
    else:
        if args.smoothed:
            raise CliError("--smoothed is for --format trc; the smoothed answers have no angles")
        person, _, angles, _, _, _ = person_angles(doc, args.person)
        text = write_result_bvh(doc, person=person)
        missing = int((~np.isfinite(angles).all(axis=1)).sum())
        what = f"person {person}" + (
            f"; {missing} of {len(angles)} frames without an answer hold the nearest earlier pose" if missing else ""
        )
    atomic_write_bytes(out, text.encode("utf-8"))
    print(f"{args.format.upper()} written to {out} ({what})")
    return 0
