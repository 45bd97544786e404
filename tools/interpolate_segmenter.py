"""Interpolate two segmenter weights files of one network in weight space (WiSE-FT)::

    python tools/interpolate_segmenter.py --a START.pt --b FINETUNED.pt --alpha 0.5 --out MIXED.pt

``FINETUNED.pt`` must be a fine-tune of ``START.pt`` (same network, projection, input normalisation and intensity
reference). Writes ``(1 - alpha) * START + alpha * FINETUNED``: see :mod:`sgm_odometry.segmentation.interpolate`.
Then ``sgm-odometry bench segmentation --weights MIXED.pt``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sgm_odometry.errors import ModelError
from sgm_odometry.segmentation.interpolate import interpolate_weights


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="weight-space interpolation of a segmenter and its fine-tune (WiSE-FT)")
    p.add_argument("--a", type=Path, required=True, help="the starting weights (.pt)")
    p.add_argument("--b", type=Path, required=True, help="their fine-tune (.pt)")
    p.add_argument("--alpha", type=float, default=0.5, help="0: a, 1: b (default 0.5)")
    p.add_argument("--out", type=Path, required=True, help="weights file to write")
    args = p.parse_args(argv)
    try:
        out = interpolate_weights(args.a, args.b, args.alpha, args.out)
    except ModelError as err:
        print(f"interpolate_segmenter: {err}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
