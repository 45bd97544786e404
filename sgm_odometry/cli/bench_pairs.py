"""``sgm-odometry bench pairs``: pair registration (RTE/RRE/RR/IP/IR, time) of the instance method, coarse
only and after ICP, side by side with plain point-to-plane ICP from identity and two-frame KISS-ICP::

    sgm-odometry bench pairs --data ROOT --sequence XX --pairs FILE [--config FILE] [--json PATH]
        [--matcher auto|deepsgm|descriptor|both] [--weights FILE] [--refine-gt auto|always|never]
        [--refine-gt-min-gap N] [--yaw-source-deg DEG] [--no-baselines] [--threads N]

FILE holds one ``i j`` per line (``#`` comments allowed): frame j (source) is registered to frame i
(target); ``T_i_j`` maps points of frame j into frame i (LiDAR frames), GT from the sequence's poses via
calib. ``tools/make_pair_lists.py`` writes consecutive and >= 10 m pair lists. See
:mod:`sgm_odometry.evaluation.pair_bench` for the protocol (success, accepted, GT refinement, timing).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from sgm_odometry.cli.common import add_config_option, add_json_option, load_config_arg, write_json

# issue 5 targets (simulated pairs >= 10 m apart; the real ones are printed with their numbers)
TARGETS = {"rr_pct": 99.0, "rte_cm_mean": 6.0, "rre_deg_mean": 0.2, "ip_pct": 93.0, "ir_pct": 55.0, "match_ms_median": 20.0}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=Path, required=True, metavar="ROOT", help="KITTI-layout root (sequences/XX/...)")
    p.add_argument("--sequence", required=True, metavar="XX", help="sequence name, e.g. 08")
    p.add_argument("--pairs", type=Path, required=True, metavar="FILE", help="one 'i j' per line: register frame j to frame i")
    add_config_option(p)
    add_json_option(p)
    p.add_argument(
        "--matcher", choices=("auto", "deepsgm", "descriptor", "both"), default="auto",
        help="instance correspondences: DeepSGM matches (needs weights), the weight-free loop-closure "
             "descriptors, both (their union), or auto (DeepSGM when a weights file exists, else descriptors; default)",
    )
    p.add_argument("--weights", type=Path, default=None, metavar="FILE",
                   help="DeepSGM weights file (overrides matching.weights_path / the shipped weights)")
    p.add_argument("--refine-gt", choices=("auto", "always", "never"), default="auto",
                   help="judge against GT refined by ICP started from GT: auto (pairs more than --refine-gt-min-gap "
                        "frames apart, i.e. loop pairs; default), always, never")
    p.add_argument("--refine-gt-min-gap", type=int, default=100, metavar="N",
                   help="auto refines GT of pairs more than N frames apart (default 100)")
    p.add_argument("--yaw-source-deg", type=float, default=0.0, metavar="DEG",
                   help="turn each source scan (frame j) by DEG about z first (180 emulates a reverse revisit)")
    p.add_argument("--no-baselines", action="store_true", help="skip plain ICP and KISS-ICP")
    p.add_argument("--threads", type=int, default=1, metavar="N",
                   help="CPU threads for torch/open3d/BLAS (OMP_NUM_THREADS; default 1, the timing protocol)")


def _fmt(v: Any, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def _print_table(summary: dict[str, Any]) -> None:
    from sgm_odometry.evaluation.pair_bench import table_rows

    cols = ("method", "RR %", "RTE cm", "RRE deg", "RRE geo", "RTE all", "RRE all", "acc %", "acc&fail", "ms/pair", "IP %", "IR %")
    rows = table_rows(summary)
    widths = (max(26, 2 + max(len(label) for label, _ in rows)), 7, 8, 8, 8, 9, 8, 7, 9, 8, 7, 7)
    print("".join(c.ljust(w) if k == 0 else c.rjust(w) for k, (c, w) in enumerate(zip(cols, widths))))
    for k, (label, s) in enumerate(rows):
        vals = [
            label,
            _fmt(s["rr_pct"], ".1f"),
            _fmt(s["rte_cm_mean"], ".2f"),
            _fmt(s["rre_deg_mean"], ".3f"),
            _fmt(s["rre_geodesic_deg_mean"], ".3f"),
            _fmt(s["rte_cm_mean_all"], ".1f"),
            _fmt(s["rre_deg_mean_all"], ".2f"),
            _fmt(s["accepted_pct"], ".1f"),
            str(s["accepted_but_failed"]),
            _fmt(s["ms_per_pair_median"], ".1f"),
            _fmt(summary["ip_pct"], ".1f") if k < 2 else "",
            _fmt(summary["ir_pct"], ".1f") if k < 2 else "",
        ]
        print("".join(v.ljust(w) if n == 0 else v.rjust(w) for n, (v, w) in enumerate(zip(vals, widths))))


_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def run(args: argparse.Namespace) -> int:
    # thread counts are read when torch/open3d/BLAS load: set them first, restore them afterwards
    threads = max(1, int(args.threads))
    saved = {v: os.environ.get(v) for v in _THREAD_VARS}
    os.environ.update({v: str(threads) for v in _THREAD_VARS})
    try:
        return _run(args, threads)
    finally:
        for v, old in saved.items():
            if old is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = old


def _run(args: argparse.Namespace, threads: int) -> int:
    import numpy as np

    from sgm_odometry.datasets.kitti import KittiDataset
    from sgm_odometry.errors import DataError, ModelError, SgmError
    from sgm_odometry.evaluation.pair_bench import (
        BenchOptions,
        DescriptorCorrespondences,
        MatcherCorrespondences,
        UnionCorrespondences,
        check_pairs_present,
        parse_pairs,
        run_pair_bench,
    )

    cfg = load_config_arg(args)
    if args.weights is not None:
        if not args.weights.is_file():
            raise ModelError(f"{args.weights}: weights file not found (--weights)")
        cfg = cfg.model_copy(update={"matching": cfg.matching.model_copy(update={"weights_path": str(args.weights)})})
    if cfg.data.labels == "predicted":
        raise SgmError("bench pairs: data.labels 'predicted' is not supported here; use ground_truth or files")
    try:
        text = args.pairs.read_text()
    except OSError as err:
        raise DataError(f"{args.pairs}: cannot read the pairs file ({err.strerror})") from None
    pairs = parse_pairs(text, str(args.pairs))
    labels_dir = cfg.data.labels_dir if cfg.data.labels == "files" else None
    ds = KittiDataset(args.data, args.sequence, labels_dir=labels_dir, require_labels=True)
    poses = ds.gt_poses_lidar()
    if poses is None:
        raise DataError(f"{args.data}: no GT poses for sequence {args.sequence} (poses/{args.sequence}.txt); the benchmark needs them")
    check_pairs_present(pairs, ds.frame_indices.tolist(), int(poses.shape[0]), str(args.pairs))
    unlabelled = sorted({int(f) for f in np.unique(pairs) if not (ds.labels_dir / f"{int(f):06d}.label").is_file()})
    if unlabelled:
        raise DataError(f"{ds.labels_dir}: no label file for frame {unlabelled[0]:06d} ({len(unlabelled)} frames of the pairs "
                        "lack labels); instances need per-point labels (ground truth or a segmenter's, data.labels_dir)")
    if args.refine_gt_min_gap < 0:
        raise SgmError("--refine-gt-min-gap must be >= 0")

    weights_note = None
    if args.matcher in ("auto", "deepsgm", "both"):
        from sgm_odometry.matching import make_matcher
        from sgm_odometry.matching.matcher import resolve_weights_path

        matcher = make_matcher(cfg)
        wpath = resolve_weights_path(cfg)
        if matcher is None and args.matcher in ("deepsgm", "both"):
            raise ModelError(f"{wpath}: no DeepSGM weights; pass --weights FILE, set matching.weights_path, "
                             "or use --matcher descriptor")
    else:
        matcher, wpath = None, None
    if matcher is not None:
        source: Any = UnionCorrespondences(matcher, cfg) if args.matcher == "both" else MatcherCorrespondences(
            matcher, cfg.matching.registration_top_k, cfg.matching.registration_min_prob)
        meta = matcher.metadata or {}
        weights_note = {"path": str(wpath), "ablation": meta.get("ablation"), "architecture_hash": meta.get("architecture_hash"),
                        "extra": meta.get("extra", {})}
        corr_line = f"DeepSGM matches (weights {wpath}, {meta.get('ablation')})"
        if args.matcher == "both":
            corr_line += " united with the weight-free descriptor proposals"
    else:
        source = DescriptorCorrespondences(cfg)
        why = f"no DeepSGM weights at {wpath}" if wpath is not None else "--matcher descriptor"
        corr_line = f"weight-free loop-closure descriptor proposals ({why}); NOT the DeepSGM matcher"

    options = BenchOptions(
        refine_gt=args.refine_gt,
        refine_gt_min_gap=int(args.refine_gt_min_gap),
        yaw_source_deg=float(args.yaw_source_deg),
        baselines=not args.no_baselines,
    )
    print(f"bench pairs: {args.data} sequence {args.sequence}, {len(pairs)} pairs from {args.pairs}")
    print(f"correspondences: {corr_line}")
    if options.yaw_source_deg:
        print(f"source scans turned by {options.yaw_source_deg:g} deg about z before registration")

    def progress(done: int, total: int) -> None:
        if sys.stderr.isatty() and (done % 10 == 0 or done == total):
            print(f"\r  {done}/{total} pairs", end="\n" if done == total else "", file=sys.stderr, flush=True)

    summary = run_pair_bench(ds.scan, poses, pairs, source, cfg, options, progress=progress)
    summary = {
        "data": str(args.data),
        "sequence": args.sequence,
        "pairs_file": str(args.pairs),
        "matcher": source.name,
        "weights": weights_note,
        "threads": threads,
        **summary,
        "targets": TARGETS,
    }
    gaps = [p["frame_gap"] for p in summary["pairs"]]
    dist = [p["gt_distance_m"] for p in summary["pairs"]]
    print(f"pairs: GT distance {np.min(dist):.2f}..{np.max(dist):.2f} m (mean {np.mean(dist):.2f}), frame gap "
          f"{min(gaps)}..{max(gaps)}; GT refined by ICP from GT on {summary['n_gt_refined']} pairs (--refine-gt {args.refine_gt})")
    print("RTE/RRE (Euler sum), RRE geo (geodesic): means over successful pairs (RR: RRE < 5 deg and RTE < 2 m); "
          "RTE/RRE all: over every pair with an estimate; acc: own verdict without GT; acc&fail: accepted but failed")
    _print_table(summary)
    refined = [p for p in summary["pairs"] if p.get("gt_refined")]
    if refined:
        d_cm = [p["gt_refine_delta_cm"] for p in refined]
        raw = [p for p in refined if p.get("rte_cm_raw_gt") is not None]
        line = f"GT refinement moved GT by {np.mean(d_cm):.1f} cm mean ({np.max(d_cm):.1f} max)"
        if raw:
            line += (f"; against the raw GT the instance method's RTE is {np.mean([p['rte_cm_raw_gt'] for p in raw]):.1f} cm, "
                     f"RRE {np.mean([p['rre_deg_raw_gt'] for p in raw]):.3f} deg (mean over {len(raw)} refined pairs)")
        print(line)
    notes = [p for p in summary["pairs"] if p.get("gt_refine_note")]
    if notes:
        print(f"GT refinement discarded on {len(notes)} pairs (raw GT used), e.g. {notes[0]['i']} {notes[0]['j']}: {notes[0]['gt_refine_note']}")
    print(f"IP {_fmt(summary['ip_pct'], '.1f')} % / IR {_fmt(summary['ir_pct'], '.1f')} % (beta {cfg.semantics.gt_match_radius_m} m) over "
          f"{_fmt(summary['matches_per_pair_mean'], '.1f')} correspondences and "
          f"{_fmt(summary['gt_correspondences_per_pair_mean'], '.1f')} GT correspondences per pair; "
          f"IP of the RANSAC inliers {_fmt(summary['ip_ransac_inliers_pct'], '.1f')} %")
    prep = summary["frame_prep_ms_median"]
    print(f"time: correspondences {_fmt(summary['match_ms_median'], '.1f')} ms/pair median wall, "
          f"{_fmt(summary['match_cpu_ms_median'], '.1f')} ms thread CPU ({threads} thread(s)); per frame: "
          + ", ".join(f"{k} {_fmt(v, '.1f')} ms" for k, v in prep.items())
          + f"; {_fmt(summary['instances_per_frame_mean'], '.1f')} instances per frame")
    write_json(args.json, summary)
    if args.json is not None:
        print(f"wrote {args.json}")
    return 0
