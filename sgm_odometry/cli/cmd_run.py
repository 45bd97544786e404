"""``sgm-odometry run --data ROOT --sequence XX --out RUN_DIR [--resume] [--no-rerun] [--json PATH]``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from sgm_odometry.cli.common import add_config_option, add_json_option, load_config_arg, write_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=Path, required=True, metavar="ROOT", help="dataset root holding sequences/XX/")
    p.add_argument("--sequence", default="00", metavar="XX", help="sequence name (default 00)")
    p.add_argument("--out", type=Path, default=None, metavar="RUN_DIR",
                   help="run directory (default: runs/<timestamp>, with runs/latest pointing to it)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in --out (or runs/latest)")
    p.add_argument("--no-rerun", action="store_true", help="do not write the rerun recording")
    p.add_argument("--frames", type=int, default=None, metavar="N", help="process only the first N frames")
    p.add_argument("--labels-dir", type=Path, default=None, metavar="DIR",
                   help="predicted .label files to use instead of sequences/XX/labels (same as data.labels: files)")
    add_config_option(p)
    add_json_option(p)


def make_dataset_from_args(args: argparse.Namespace, config: Any):  # type: ignore[no-untyped-def]
    """KittiDataset for --data/--sequence honouring ``data.labels`` / ``--labels-dir``."""
    from sgm_odometry.datasets.kitti import KittiDataset
    from sgm_odometry.errors import ConfigError

    labels_dir = args.labels_dir
    if labels_dir is None and config.data.labels == "files":
        if config.data.labels_dir is None:
            raise ConfigError("data.labels is 'files' but data.labels_dir is not set; set it or pass --labels-dir")
        labels_dir = Path(config.data.labels_dir)
    if config.data.labels == "predicted" and args.labels_dir is None:  # built-in segmenter on the fly (issue 8)
        from sgm_odometry.datasets.predicted import PredictedLabelsDataset
        from sgm_odometry.segmentation.segmenter import make_segmenter

        return PredictedLabelsDataset(KittiDataset(args.data, args.sequence, load_labels=False), make_segmenter(config))
    return KittiDataset(args.data, args.sequence, labels_dir=labels_dir)


def print_summary(summary: Any, accuracy: dict[str, Any] | None) -> None:
    rows = [
        ("run directory", str(summary.run_dir)),
        ("frames", f"{summary.frames} ({summary.frames_skipped} skipped, {summary.fallback_frames} KISS-ICP fallback)"),
        ("speed", f"{summary.fps:.1f} frames/s, median {summary.per_frame_ms_median:.1f} ms/frame"),
        ("loops", f"{summary.loops_accepted} accepted, {summary.loops_rejected} rejected"),
    ]
    if accuracy:
        for key, label in (("t_err_pct", "KITTI t_err [%]"), ("r_err_deg_per_100m", "KITTI r_err [deg/100 m]"),
                           ("ate_se3_m", "ATE SE(3) [m]")):
            v = accuracy.get(key)
            rows.append((label, "n/a (< 100 m)" if v is None else f"{v:.4f}"))
    width = max(len(r[0]) for r in rows)
    for k, v in rows:
        print(f"  {k:<{width}}  {v}")
    if summary.interrupted:
        print("  (interrupted: output is valid up to the last frame; continue with --resume)")


def accuracy_vs_gt(dataset: Any, summary: Any) -> dict[str, Any] | None:
    """Devkit metric and ATE of the optimised (or odometry) trajectory against the dataset's GT, if any."""
    import numpy as np

    from sgm_odometry.evaluation.evaluate import evaluate_poses

    gt = dataset.gt_poses_lidar()
    if gt is None or summary.frames < 2:
        return None
    idx = summary.frame_indices
    if idx.max() >= gt.shape[0]:
        return None
    est = summary.optimised_poses_lidar if summary.optimised_poses_lidar is not None else summary.odometry_poses_lidar
    calib = dataset.calib
    # camera-frame poses, exactly what the KITTI devkit / evo would read from the run directory
    ev = evaluate_poses(calib.camera_poses_from_lidar(gt[idx]), calib.camera_poses_from_lidar(est), frame_indices=idx)
    odo = evaluate_poses(calib.camera_poses_from_lidar(gt[idx]),
                         calib.camera_poses_from_lidar(summary.odometry_poses_lidar), frame_indices=idx)
    return {
        "t_err_pct": odo.get("t_err_pct"),
        "r_err_deg_per_100m": odo.get("r_err_deg_per_100m"),
        "ate_se3_m": ev["ate_m"]["se3"],
        "ate_se3_m_odometry": odo["ate_m"]["se3"],
        "t_err_pct_optimised": ev.get("t_err_pct"),
        "gt_length_m": ev.get("gt_length_m"),
        "_est": np.asarray(est),
    }


def run(args: argparse.Namespace) -> int:
    config = load_config_arg(args)
    dataset = make_dataset_from_args(args, config)
    from sgm_odometry.runner import run_sequence

    logger_factory = None
    if not args.no_rerun:
        from sgm_odometry.viz import make_logger

        def logger_factory(run_dir: Path, append: bool) -> Any:
            return make_logger(run_dir / "recording.rrd", config=getattr(config, "viz", None), append=append)

    from tqdm import tqdm

    bar = tqdm(total=len(dataset) if args.frames is None else min(args.frames, len(dataset)), unit="scan",
               desc=f"seq {args.sequence}", dynamic_ncols=True, disable=None)

    def progress(done: int, total: int, res: Any) -> None:
        bar.total = total
        bar.update(1)
        if res is not None:
            bar.set_postfix_str(f"{res.path} inst={res.n_instances}", refresh=False)

    try:
        summary = run_sequence(dataset, config, args.out, resume=args.resume, logger_factory=logger_factory,
                               progress=progress, max_frames=args.frames)
    finally:
        bar.close()
    acc = accuracy_vs_gt(dataset, summary)
    print_summary(summary, acc)
    payload = summary.to_json()
    if acc:
        payload.update({k: v for k, v in acc.items() if not k.startswith("_")})
    write_json(args.json, payload)
    return 130 if summary.interrupted else 0
