"""``posetrellis inspect``: validate a sequence and print what it holds."""

from __future__ import annotations

import argparse
from typing import Any


def register(sub: Any) -> None:
    p = sub.add_parser(
        "inspect",
        help="validate a sequence (directory, .zip or .tar.gz) and print a summary",
        description="Check a sequence against the format (README: 'The sequence format') and print its cameras, "
        "frames and optional parts. Exit code 2 and one line naming the problem if it is invalid.",
    )
    p.add_argument("sequence", metavar="SEQUENCE", help="sequence directory or .zip / .tar.gz of one")
    p.set_defaults(handler=_inspect)


def _inspect(args: argparse.Namespace) -> int:
    from services.io.sequence import open_sequence

    with open_sequence(args.sequence) as seq:
        print(f"sequence   {args.sequence}")
        print(
            f"frames     {seq.n_frames} ({seq.indices[0]}..{seq.indices[-1]}) from {seq.source}/ at {seq.rig.fps:g} fps"
        )
        for cam in seq.rig.cameras:
            bg = len(seq.background_frames(cam.name))
            print(
                f"camera     {cam.name}: {cam.width}x{cam.height}, f=({cam.K[0, 0]:.1f}, {cam.K[1, 1]:.1f}) px, "
                f"centre ({cam.center[0]:.2f}, {cam.center[1]:.2f}, {cam.center[2]:.2f}) m, {bg} background frames"
            )
        gt = seq.groundtruth
        if gt is None:
            print("truth      none")
        else:
            people = sorted({pid for fr in gt.positions.values() for pid in fr})
            print(f"truth      {len(gt.positions)} frames, people {people}")
        print(f"masks      {'yes' if seq.has_masks else 'no'}")
    return 0
