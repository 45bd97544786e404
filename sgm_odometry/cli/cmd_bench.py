"""``sgm-odometry bench NAME ...``: benchmarks that print tables and ratios against a same-run baseline.

Each benchmark is a module ``sgm_odometry.cli.bench_<name>`` (dashes become underscores) with
``add_arguments(p)`` and ``run(args) -> int``; it is imported only to parse its own arguments or run.
"""

from __future__ import annotations

import argparse
import importlib

# name -> one-line help. Add a benchmark by adding its module and a line here.
BENCHES: dict[str, str] = {
    "instances": "semantic instance extraction: counts, time, repeatability, purity, picture (issue 4)",
    "pairs": "pair registration: RTE/RRE/RR/IP/IR vs ICP and KISS-ICP (issue 5)",
    "slam": "full pipeline vs kiss_icp_pipeline on the same data (issue 6)",
    "sim-realism": "simulated vs real SemanticKITTI scans side by side (issue 3)",
    "segmentation": "built-in segmenter: IoU on held-out sim and real frames, ms/scan, pipeline GT vs predicted labels (issue 8)",
    "matcher": "DeepSGM inference ms per pair and per frame with the encoding cache, 50/100/200 instances (issue 5)",
}


def _module(name: str) -> str:
    return f"sgm_odometry.cli.bench_{name.replace('-', '_')}"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="bench", metavar="BENCH", required=True)
    for name, help_text in BENCHES.items():
        bp = sub.add_parser(name, help=help_text, description=help_text)
        try:
            mod = importlib.import_module(_module(name))
        except ModuleNotFoundError:
            bp.set_defaults(_bench_missing=True)
            continue
        mod.add_arguments(bp)


def run(args: argparse.Namespace) -> int:
    from sgm_odometry.cli.common import not_available

    if getattr(args, "_bench_missing", False):
        return not_available(f"bench {args.bench}", 0, "this benchmark is not built yet")
    return int(importlib.import_module(_module(args.bench)).run(args) or 0)
