"""``sgm-odometry eval``: evaluate trajectories against KITTI ground truth (devkit metric, ATE, RPE, loops).

One sequence, several methods::

    sgm-odometry eval --gt poses/00.txt --est ours.txt --est kiss.txt [--calib calib.txt --est-frame lidar]

Several sequences (devkit layout: same file names in each folder; the devkit metric is pooled over all
segments of all sequences)::

    sgm-odometry eval --gt-dir poses/ --est-dir results/ours/ --est-dir results/kiss/ [--seqs 00,05]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sgm_odometry.cli.common import add_json_option, write_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    src = p.add_argument_group("inputs (either --gt with --est, or --gt-dir with --est-dir)")
    src.add_argument("--gt", type=Path, metavar="GT_FILE", help="GT poses of one sequence (KITTI camera frame)")
    src.add_argument(
        "--est", type=Path, action="append", default=[], metavar="EST_FILE",
        help="estimated trajectory (KITTI 12/13 columns or TUM); repeat for several methods",
    )
    src.add_argument("--gt-dir", type=Path, metavar="DIR", help="folder of GT files XX.txt (several sequences)")
    src.add_argument(
        "--est-dir", type=Path, action="append", default=[], metavar="DIR",
        help="folder of estimates XX.txt, one per method (repeatable); sequences = files present in both",
    )
    src.add_argument("--seqs", default=None, metavar="LIST", help="with --gt-dir: comma-separated sequence names")
    fr = p.add_argument_group("frames and association")
    fr.add_argument("--est-frame", choices=("camera", "lidar"), default="camera",
                    help="sensor frame of the estimates (default camera); lidar needs --calib/--calib-dir")
    fr.add_argument("--calib", type=Path, metavar="calib.txt", help="KITTI calib with Tr (velodyne -> camera)")
    fr.add_argument("--calib-dir", type=Path, metavar="DIR",
                    help="with --gt-dir: calib per sequence as DIR/XX/calib.txt, DIR/sequences/XX/calib.txt "
                    "or DIR/XX.txt")
    fr.add_argument("--gt-times", type=Path, metavar="times.txt",
                    help="GT timestamps: associate TUM estimates by time (nearest within --max-dt)")
    fr.add_argument("--max-dt", type=float, default=0.01, metavar="S", help="time association tolerance [s]")
    me = p.add_argument_group("metrics")
    me.add_argument("--align", choices=("none", "se3", "sim3"), default="se3",
                    help="alignment for the headline ATE and the plots (all three are always in the JSON)")
    me.add_argument("--devkit-float32", action="store_true",
                    help="mimic the devkit's single-precision distance/error arithmetic (default: float64)")
    me.add_argument("--short-ok", action="store_true",
                    help="report ATE/RPE for trajectories shorter than 100 m instead of stopping (devkit metric null)")
    me.add_argument("--loops", type=Path, metavar="loops.csv",
                    help="loop-closure metrics of the first --est from its run's loops.csv (single sequence)")
    out = p.add_argument_group("outputs")
    add_json_option(out)
    out.add_argument("--report-dir", type=Path, metavar="DIR", help="write report.md, report.json and plots here")


def _calib_for(calib_dir: Path, seq: str) -> Path:
    from sgm_odometry.errors import EvaluationError

    for cand in (calib_dir / seq / "calib.txt", calib_dir / "sequences" / seq / "calib.txt", calib_dir / f"{seq}.txt"):
        if cand.is_file():
            return cand
    raise EvaluationError(f"{calib_dir}: no calib for sequence {seq} (looked for {seq}/calib.txt and {seq}.txt)")


def _collect(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """Return (method name -> [(sequence, PosePair)], loops table owner, GT description)."""
    from sgm_odometry.errors import EvaluationError
    from sgm_odometry.evaluation.trajectories import load_pair
    from sgm_odometry.io.calib import read_calib

    single = args.gt is not None or args.est
    multi = args.gt_dir is not None or args.est_dir
    if single and multi:
        raise EvaluationError("use either --gt/--est (one sequence) or --gt-dir/--est-dir (several), not both")
    if not single and not multi:
        raise EvaluationError("nothing to evaluate: give --gt GT_FILE --est EST_FILE (or --gt-dir DIR --est-dir DIR)")
    methods: dict[str, list] = {}
    if single:
        if args.gt is None or not args.est:
            raise EvaluationError("--gt and at least one --est are both required")
        if args.calib_dir is not None or args.seqs:
            raise EvaluationError("--calib-dir/--seqs go with --gt-dir/--est-dir; use --calib with --gt/--est")
        calib = read_calib(args.calib) if args.calib is not None else None
        for est in args.est:
            name = est.name
            k = 2
            while name in methods:  # same basename from different folders
                name = f"{est.name}#{k}"
                k += 1
            pair = load_pair(args.gt, est, args.est_frame, calib, args.gt_times, args.max_dt)
            methods[name] = [("", pair)]
        return methods, str(args.gt)
    if args.gt_dir is None or not args.est_dir:
        raise EvaluationError("--gt-dir and at least one --est-dir are both required")
    if args.gt_times is not None or args.loops is not None:
        raise EvaluationError("--gt-times and --loops work with --gt/--est (one sequence), not with --gt-dir")
    if not args.gt_dir.is_dir():
        raise EvaluationError(f"{args.gt_dir}: GT folder not found")
    gt_files = {p.stem: p for p in sorted(args.gt_dir.glob("*.txt"))}
    wanted = [s.strip() for s in args.seqs.split(",")] if args.seqs else None
    for d in args.est_dir:
        if not d.is_dir():
            raise EvaluationError(f"{d}: estimate folder not found")
        seqs = wanted or sorted(p.stem for p in d.glob("*.txt") if p.stem in gt_files)
        if not seqs:
            raise EvaluationError(f"{d}: no file named like a GT file in {args.gt_dir} (e.g. 00.txt)")
        pairs = []
        for s in seqs:
            if s not in gt_files:
                raise EvaluationError(f"{args.gt_dir}: no GT file {s}.txt")
            est = d / f"{s}.txt"
            if not est.is_file():
                raise EvaluationError(f"{est}: estimate for sequence {s} not found")
            calib = read_calib(_calib_for(args.calib_dir, s)) if args.calib_dir is not None else (
                read_calib(args.calib) if args.calib is not None else None)
            pairs.append((s, load_pair(gt_files[s], est, args.est_frame, calib)))
        name = d.name or str(d)
        methods[name if name not in methods else str(d)] = pairs
    return methods, f"{args.gt_dir} ({', '.join(s for s, _ in next(iter(methods.values())))})"


def run(args: argparse.Namespace) -> int:
    import logging

    from sgm_odometry.errors import EvaluationError
    from sgm_odometry.evaluation.evaluate import evaluate_method, method_summary
    from sgm_odometry.evaluation.report import markdown_report, terminal_table

    log = logging.getLogger("sgm_odometry.cli.eval")
    methods_in, gt_desc = _collect(args)
    evals = [
        evaluate_method(name, pairs, args.align, args.devkit_float32, args.short_ok) for name, pairs in methods_in.items()
    ]
    summaries = {m.name: method_summary(m) for m in evals}
    if args.loops is not None:
        if args.gt is None:
            raise EvaluationError("--loops works with --gt/--est (one sequence)")
        from sgm_odometry.evaluation.loops import loop_metrics, read_loops_csv
        from sgm_odometry.io.calib import read_calib
        from sgm_odometry.io.poses import read_trajectory

        gt = read_trajectory(args.gt, frame="camera")
        gt_poses = gt.poses
        if args.calib is not None:  # our loops.csv poses are LiDAR-frame
            gt_poses = read_calib(args.calib).lidar_poses_from_camera(gt_poses)
        else:
            log.warning("--loops without --calib: loop poses are compared in the camera frame")
        first = evals[0].name
        summaries[first]["loops"] = loop_metrics(gt_poses, read_loops_csv(args.loops), gt.frame_indices, what=str(args.loops))
    for m in evals:
        if m.kitti_note:
            print(f"note: {m.kitti_note}")
    print(terminal_table(summaries))
    for name, s in summaries.items():
        if "loops" in s:
            lp = s["loops"]
            print(f"loops ({name}): accepted {lp['accepted']} (true {lp['accepted_true']}, false {lp['accepted_false']}), "
                  f"precision {lp['precision']:.3f}, revisits closed {lp['revisits_closed']}/{lp['revisits']}, "
                  f"loop-pose RR {lp['loop_pose_rr']:.3f}")
    write_json(args.json, summaries)
    if args.report_dir is not None:
        from sgm_odometry.evaluation.plots import write_plots

        out = args.report_dir
        plots = write_plots(evals, out)
        write_json(out / "report.json", summaries)
        md = markdown_report(summaries, gt_desc=gt_desc, plots=[p.name for p in plots])
        try:
            (out / "report.md").write_text(md)
        except OSError as err:
            raise EvaluationError(f"{out / 'report.md'}: cannot write report ({err.strerror})") from None
        print(f"report: {out / 'report.md'} ({len(plots)} plots)")
    return 0
