"""``posetrellis import pose2sim``: another tool's project folder as a sequence."""

from __future__ import annotations

import argparse
from typing import Any


def register(sub: Any) -> None:
    p = sub.add_parser("import", help="turn another tool's project folder into a sequence")
    isub = p.add_subparsers(dest="import_command", metavar="FORMAT", parser_class=type(p))
    isub.required = True
    q = isub.add_parser(
        "pose2sim",
        help="a Pose2Sim project (Config.toml, calibration/, videos/) as a sequence folder",
        description=(
            "Write a Pose2Sim project as a sequence: calibration.json from its Qualisys .qca.txt (preferred: "
            "Pose2Sim's TOML of it divides the distortion by 64) or its .toml, the cameras named as the videos "
            "(cam_01 in the calibration is videos/cam01.mp4), every video whose size differs from its calibration "
            "taken as the calibrated image scaled and padded to centre (K and the principal point adjusted; a "
            "mismatch that is not such a rescaling is refused), the videos copied, Pose2Sim's TRC copied to "
            "reference/ (not ground truth) and import.json saying what was decided. Prints each decision."
        ),
    )
    q.add_argument("project", metavar="DIR", help="the Pose2Sim project folder")
    q.add_argument("--out", required=True, metavar="SEQ", help="the sequence folder to write (must not exist)")
    q.add_argument("--calibration", metavar="FILE", help="the calibration file to use (default: found in calibration/)")
    q.add_argument(
        "--prefer",
        choices=["qca", "toml"],
        default="qca",
        help="which calibration/ file to take when both exist (default qca)",
    )
    q.add_argument(
        "--background",
        choices=["none", "extrinsics"],
        default="none",
        help="extrinsics: write the extrinsic calibration photos as background/ (empty-scene frames; the room "
        "may have changed since); default none (the empty scene is estimated from the sequence)",
    )
    q.set_defaults(handler=_pose2sim)


def _pose2sim(args: argparse.Namespace) -> int:
    from services.io.pose2sim import import_pose2sim

    project = import_pose2sim(
        args.project, args.out, calibration=args.calibration, prefer=args.prefer, background=args.background
    )
    for note in project.notes:
        print(note)
    changed = sum(c.change is not None for c in project.cameras)
    print(
        f"sequence written to {args.out}: {len(project.cameras)} cameras, {project.frames} frames at "
        f"{project.fps:g} fps; {changed} camera(s) fitted to a video of another size"
    )
    return 0
