"""``posetrellis calib``: camera calibration import and intrinsic calibration (being written)."""

from __future__ import annotations

import argparse
from typing import Any


def register(sub: Any) -> None:
    p = sub.add_parser("calib", help="calibrate cameras and convert calibrations to calibration.json")
    p.set_defaults(handler=lambda a: p.print_help())
    _ = argparse
