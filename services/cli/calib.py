"""``posetrellis calib``: intrinsic calibration from chessboard images, and import of calibrations.

``calib intrinsics IMAGES... --board COLSxROWS --square METRES --out FILE`` calibrates one camera
and writes a JSON document (width, height, K, dist, rms_px, per-view errors, images used and
rejected, board, options).

``calib convert INPUT --out calibration.json`` reads a Pose2Sim / Anipose ``.toml``, an EasyMocap
``intri.yml`` (+ ``extri.yml``) or a Qualisys ``.qca.txt`` and writes ``calibration.json``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from services.cli.errors import CliError

_INTRINSICS_EPILOG = """\
The board is given by its inner corners (where four squares meet), columns x rows: OpenCV's
sample chessboard of 10x7 squares is --board 9x6. The JSON written has width, height, K (3x3,
pixels), dist (k1 k2 p1 p2 k3), rms_px (RMS reprojection error), per_view_rms_px, images_used,
images_rejected (board not found), board and options. Defaults: the classic detector with
sub-pixel refinement, fx and fy free, k3 free (OpenCV's defaults). Exit code 2 with one line on a
bad --board, an unreadable image, images of different sizes, or fewer than 3 images with the board.
"""

_CONVERT_EPILOG = """\
Formats (--format auto tells them by name, then by content):
  toml       Pose2Sim / Anipose: a table per camera with size = [width, height], matrix,
             distortions, rotation (Rodrigues, world to camera), translation (m); [metadata] skipped
  easymocap  EasyMocap intri.yml (K_, dist_, optional H_/W_) as INPUT and extri.yml (R_ or Rot_, T_)
             with --extri (default: extri.yml beside INPUT); give --width/--height when the file
             has no H_/W_
  qca        Qualisys .qca.txt: intrinsics in 1/64 px, extrinsics in mm; only video cameras are
             kept, named by serial. The distortion is taken as written (Pose2Sim divides it by 64,
             which is wrong: see services/calibration/convert.py)
None of these formats holds the frame rate: without --fps the calibration.json has no "fps" and
must get one before it is used for a sequence. The image size is the calibrated one: videos
rescaled from those images need services.calibration.convert.fit_to_video. The output is written
atomically; nothing is written when the input is refused (exit code 2, one line naming the problem).
"""


def register(sub: Any) -> None:
    p = sub.add_parser(
        "calib",
        help="calibrate cameras and convert calibrations to calibration.json",
        description="Camera calibration: intrinsics from chessboard images, and import of calibrations "
        "made by Pose2Sim, Anipose, EasyMocap or Qualisys.",
    )
    p.set_defaults(handler=lambda a: p.print_help() or 2)
    csub = p.add_subparsers(dest="calib_command", metavar="SUBCOMMAND", parser_class=type(p))

    pi = csub.add_parser(
        "intrinsics",
        help="calibrate one camera's K and distortion from chessboard images",
        description="Find a chessboard in each image (cv2.findChessboardCorners + cornerSubPix, or\n"
        "findChessboardCornersSB) and run cv2.calibrateCamera on the images where it was found.",
        epilog=_INTRINSICS_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    pi.add_argument("images", nargs="+", metavar="IMAGE", help="chessboard images of one camera, all the same size")
    pi.add_argument("--board", required=True, metavar="COLSxROWS", help="inner corners, columns x rows, e.g. 9x6")
    pi.add_argument("--square", required=True, type=float, metavar="METRES", help="side of a square in metres")
    pi.add_argument("--out", required=True, metavar="FILE", help="JSON file to write (atomically)")
    pi.add_argument(
        "--detector",
        choices=("classic", "sb"),
        default="classic",
        help="classic: findChessboardCorners + cornerSubPix (default); sb: findChessboardCornersSB",
    )
    pi.add_argument("--fix-aspect-ratio", action="store_true", help="impose fx = fy (default: both free)")
    pi.add_argument("--fix-k3", action="store_true", help="impose k3 = 0 (steadier with few or central views)")
    pi.set_defaults(handler=_intrinsics)

    pc = csub.add_parser(
        "convert",
        help="convert a Pose2Sim/Anipose .toml, EasyMocap .yml or Qualisys .qca.txt to calibration.json",
        description="Read another tool's calibration and write it as posetrellis calibration.json\n"
        "(world to camera R and t in metres, K in pixels, OpenCV distortion, image size).",
        epilog=_CONVERT_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    pc.add_argument("input", metavar="INPUT", help="calibration file (EasyMocap: intri.yml)")
    pc.add_argument("--out", required=True, metavar="FILE", help="calibration.json to write (atomically)")
    pc.add_argument(
        "--format", choices=("auto", "toml", "easymocap", "qca"), default="auto", help="input format (default: auto)"
    )
    pc.add_argument("--extri", metavar="FILE", help="EasyMocap extri.yml (default: extri.yml beside INPUT)")
    pc.add_argument("--fps", type=float, metavar="F", help="frame rate in Hz to store (default: none stored)")
    pc.add_argument("--width", type=int, metavar="W", help="image width in pixels, for EasyMocap files without W_")
    pc.add_argument("--height", type=int, metavar="H", help="image height in pixels, for EasyMocap files without H_")
    pc.set_defaults(handler=_convert)


def _same_file(a: str, b: str) -> bool:
    try:
        return Path(a).resolve() == Path(b).resolve()
    except OSError:
        return False


def _intrinsics(args: argparse.Namespace) -> int:
    import cv2
    from tqdm import tqdm

    from services.calibration.intrinsics import calibration_result, find_chessboard, parse_board
    from services.io.files import write_json

    board = parse_board(args.board)
    if not math.isfinite(args.square) or args.square <= 0:
        raise CliError(f"--square must be a positive length in metres, got {args.square:g}")
    if any(_same_file(args.out, image) for image in args.images):
        raise CliError(f"--out {args.out} is one of the input images")
    size: tuple[int, int] | None = None
    corners, used, rejected = [], [], []
    for path in tqdm(args.images, desc="chessboard", unit="image", disable=None, leave=False):
        if not Path(path).is_file():
            raise CliError(f"{path}: no such image file")
        image = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise CliError(f"{path}: cannot read the image (not an image format OpenCV reads)")
        this = (int(image.shape[1]), int(image.shape[0]))
        if size is None:
            size = this
        elif this != size:
            raise CliError(
                f"{path} is {this[0]}x{this[1]}, {args.images[0]} is {size[0]}x{size[1]}: one camera at a time"
            )
        found = find_chessboard(image, board, args.detector)
        if found is None:
            rejected.append(path)
        else:
            corners.append(found)
            used.append(path)
    if size is None:
        raise CliError("no images given")
    result = calibration_result(
        corners,
        used,
        rejected,
        size,
        board,
        args.square,
        detector=args.detector,
        fix_aspect_ratio=args.fix_aspect_ratio,
        fix_k3=args.fix_k3,
    )
    write_json(args.out, result.to_dict())
    K = result.K
    print(
        f"wrote {args.out}: {result.width}x{result.height}, fx={K[0, 0]:.2f} fy={K[1, 1]:.2f} "
        f"cx={K[0, 2]:.2f} cy={K[1, 2]:.2f} px, rms {result.rms_px:.3f} px, "
        f"board in {len(result.used)} of {len(result.used) + len(result.rejected)} images"
    )
    for path in result.rejected:
        print(f"  rejected (no board found): {path}")
    return 0


def _convert(args: argparse.Namespace) -> int:
    from services.calibration.convert import convert
    from services.io.calibration import write_calibration

    if (args.width is None) != (args.height is None):
        raise CliError("give both --width and --height, or neither")
    if args.fps is not None and (not math.isfinite(args.fps) or args.fps <= 0):
        raise CliError(f"--fps must be a positive number, got {args.fps:g}")
    if _same_file(args.out, args.input) or (args.extri and _same_file(args.out, args.extri)):
        raise CliError(f"--out {args.out} would overwrite the input")
    rig = convert(
        args.input, fmt=args.format, extri_path=args.extri, fps=args.fps, width=args.width, height=args.height
    )
    write_calibration(rig, args.out)
    fps = f"{rig.fps:g} fps" if rig.fps is not None else "no fps (pass --fps before using it for a sequence)"
    print(f"wrote {args.out}: {len(rig)} cameras, {fps}")
    for cam in rig.cameras:
        c = cam.center
        print(
            f"  {cam.name}: {cam.width}x{cam.height}, f=({cam.K[0, 0]:.1f}, {cam.K[1, 1]:.1f}) px, "
            f"centre ({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}) m"
        )
    return 0
