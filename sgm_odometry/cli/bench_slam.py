"""``sgm-odometry bench slam --data ROOT --sequence XX [--frames N] [--json PATH]``.

Runs, on the same data in the same process run: the full pipeline (odometry + loop closure + pose graph),
the KISS-ICP baseline in process (same settings, per-frame times without IO; by default stepped right after
each of our frames, so both are timed under the same machine load; ``--sequential`` runs it afterwards), and the external
``kiss_icp_pipeline --dataloader kitti`` (the reference tool, timed by wall clock). Prints accuracy against
GT and speed ratios; ``--json`` writes them with unit-suffixed keys.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

from sgm_odometry.cli.common import add_config_option, add_json_option, load_config_arg, write_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=Path, required=True, metavar="ROOT", help="KITTI-layout dataset root")
    p.add_argument("--sequence", default="00", metavar="XX")
    p.add_argument("--frames", type=int, default=None, metavar="N", help="first N frames only")
    p.add_argument("--out", type=Path, default=None, metavar="RUN_DIR", help="run directory of our pipeline")
    p.add_argument("--no-external", action="store_true", help="skip the external kiss_icp_pipeline run")
    p.add_argument("--sequential", action="store_true",
                   help="run the in-process KISS-ICP after our pipeline instead of frame by frame beside it "
                        "(interleaved, the default, times both under the same machine load)")
    add_config_option(p)
    add_json_option(p)


def _external_kiss(root: Path, sequence: str, n: int) -> tuple[Path | None, float, str]:
    """Run kiss_icp_pipeline; returns (camera-frame KITTI pose file or None, wall seconds, note)."""
    exe = shutil.which("kiss_icp_pipeline")
    if exe is None:
        return None, 0.0, "kiss_icp_pipeline not on PATH"
    out = Path(tempfile.mkdtemp(prefix="kiss_icp_bench_"))
    env = dict(os.environ, kiss_icp_out_dir=str(out))
    t0 = time.perf_counter()
    proc = subprocess.run([exe, "--dataloader", "kitti", "--sequence", sequence, "-n", str(n), str(root)],
                          capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    files = sorted(out.glob(f"*/{sequence}_poses_kitti.txt"))
    note = "" if proc.returncode == 0 else (
        "kiss_icp_pipeline exited with an error after writing its poses (its TUM writer fails under numpy 2)"
        if files else f"kiss_icp_pipeline failed: {proc.stderr.strip().splitlines()[-1:]}"
    )
    return (files[0] if files else None), wall, note


def _stage_times(stats_csv: Path) -> dict[str, dict[str, float]]:
    """Per-stage times of a run's stats.csv: {stage: {mean, median, p90}} [ms] (``t_<stage>_ms`` columns)."""
    import csv

    import numpy as np

    with stats_csv.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    out: dict[str, dict[str, float]] = {}
    for col in (rows[0].keys() if rows else ()):
        if not (col.startswith("t_") and col.endswith("_ms")):
            continue
        v = np.array([float(r[col]) for r in rows if r.get(col) not in (None, "")], dtype=np.float64)
        if v.size:
            out[col[2:-3]] = {"mean": float(v.mean()), "median": float(np.median(v)), "p90": float(np.percentile(v, 90))}
    return out


def run(args: argparse.Namespace) -> int:
    import numpy as np

    import dataclasses

    from sgm_odometry.baseline import run_kiss_baseline
    from sgm_odometry.datasets.kitti import KittiDataset
    from sgm_odometry.errors import DataError
    from sgm_odometry.evaluation.evaluate import evaluate_poses
    from sgm_odometry.evaluation.slam import slam_figures
    from sgm_odometry.io.loops_csv import read_loops_csv
    from sgm_odometry.io.poses import read_kitti_poses
    from sgm_odometry.runner import run_sequence

    config = load_config_arg(args)
    ds = KittiDataset(args.data, args.sequence)
    gt = ds.gt_poses_lidar()
    if gt is None:
        raise DataError(f"{ds.seq_dir}: bench slam needs ground-truth poses (poses/{args.sequence}.txt)")
    frames = ds.frame_indices if args.frames is None else ds.frame_indices[: args.frames]
    if not (frames[0] == 0 and np.all(np.diff(frames) == 1)):
        raise DataError(f"{ds.seq_dir}: bench slam needs consecutive frames from 000000 (kiss_icp_pipeline reads them so)")
    from tqdm import tqdm

    from sgm_odometry.baseline import KissBaseline

    stepper = KissBaseline(ds, config)
    side_s = [0.0]  # wall time spent in the baseline inside our run (taken out of our fps)

    def beside(done: int, total: int, res: Any) -> None:
        bar.update(1)
        if not args.sequential:
            t0 = time.perf_counter()
            stepper.step(int(frames[done - 1]) if res is None else res.frame_index)
            side_s[0] += time.perf_counter() - t0

    desc = "sgm-odometry" + ("" if args.sequential else " + KISS-ICP (interleaved)")
    with tqdm(total=len(frames), unit="scan", desc=desc, disable=None) as bar:
        s = run_sequence(ds, config, args.out, progress=beside, max_frames=len(frames))
    if args.sequential:
        with tqdm(total=len(frames), unit="scan", desc="KISS-ICP (in process)", disable=None) as bar:
            base = run_kiss_baseline(ds, config, frames, progress=lambda d, t: bar.update(1))
    else:
        base = stepper.result()
        own = s.wall_s - side_s[0]
        s = dataclasses.replace(s, wall_s=own, fps=(s.frames / own) if own > 0 else 0.0)
    loops = read_loops_csv(s.run_dir / "loops.csv")
    figs = slam_figures(gt, ds.calib, s.frame_indices, s.odometry_poses_lidar, s.optimised_poses_lidar, loops,
                        (base.frame_indices, base.poses_lidar), plot_dir=s.run_dir / "plots")
    ours_ms = s.per_frame_ms_median
    kiss_ms = float(np.median(base.per_frame_ms))
    out: dict[str, Any] = {k: v for k, v in figs.items() if k != "plots"}
    out.update({"frames": s.frames, "fps": s.fps, "per_frame_ms_median": ours_ms, "fallback_frames": s.fallback_frames,
                "run_dir": str(s.run_dir)})
    out["kiss_icp"].update({"fps": base.fps, "per_frame_ms_median": kiss_ms,
                            "per_frame_ms_mean": float(np.mean(base.per_frame_ms)),
                            "per_frame_ms_p90": float(np.percentile(base.per_frame_ms, 90))})
    out["per_frame_cost_ratio"] = ours_ms / kiss_ms if kiss_ms > 0 else None
    out["stages_ms"] = _stage_times(s.run_dir / "stats.csv")
    tot = out["stages_ms"].get("total")
    if tot and out["kiss_icp"]["per_frame_ms_mean"] > 0:
        out["per_frame_cost_ratio_mean"] = tot["mean"] / out["kiss_icp"]["per_frame_ms_mean"]
    if not args.no_external:
        path, wall, note = _external_kiss(args.data, args.sequence, len(frames))
        ext: dict[str, Any] = {"wall_s": wall, "fps": len(frames) / wall if wall > 0 else None, "note": note}
        if path is not None:
            est = read_kitti_poses(path).poses
            n = min(len(est), len(frames))
            e = evaluate_poses(ds.gt_poses_camera()[frames[:n]], est[:n], name="kiss_icp_pipeline",
                               frame_indices=frames[:n])
            ext.update({"t_err_pct": e.get("t_err_pct"), "r_err_deg_per_100m": e.get("r_err_deg_per_100m"),
                        "ate_se3_m": e["ate_m"]["se3"]})
        out["kiss_icp_pipeline"] = ext

    def f(v: Any, fmt: str = ".3f") -> str:
        return "n/a" if v is None else format(v, fmt)

    k, x = out["kiss_icp"], out.get("kiss_icp_pipeline", {})
    print(f"bench slam: {args.data} seq {args.sequence}, {s.frames} frames ({s.fallback_frames} KISS-ICP fallback), "
          f"loops {out['loops_accepted']} accepted / {out['loops_false']} false, revisits closed "
          f"{out['revisits_closed']}/{out['revisits']}")
    rows = [
        ("t_err [%] (odometry)", f(out.get("t_err_pct")), f(k.get("t_err_pct")), f(x.get("t_err_pct"))),
        ("r_err [deg/100 m]", f(out.get("r_err_deg_per_100m"), ".4f"), f(k.get("r_err_deg_per_100m"), ".4f"),
         f(x.get("r_err_deg_per_100m"), ".4f")),
        ("ATE SE(3) [m] final", f(out.get("ate_se3_m")), f(k.get("ate_se3_m")), f(x.get("ate_se3_m"))),
        ("frames/s", f(s.fps, ".1f"), f(base.fps, ".1f"), f(x.get("fps"), ".1f")),
        ("per-frame median [ms]", f(ours_ms, ".1f"), f(kiss_ms, ".1f"), "-"),
    ]
    w = max(len(r[0]) for r in rows)
    print(f"  {'':<{w}}  {'sgm-odometry':>13}  {'KISS (ours)':>11}  {'kiss_icp_pipeline':>17}")
    for r in rows:
        print(f"  {r[0]:<{w}}  {r[1]:>13}  {r[2]:>11}  {r[3]:>17}")
    if out["per_frame_cost_ratio"] is not None:
        print(f"  per-frame cost ratio sgm-odometry / KISS-ICP (same run): {out['per_frame_cost_ratio']:.2f}")
    if out.get("per_frame_cost_ratio_mean") is not None:
        print(f"  per-frame mean [ms] sgm-odometry {out['stages_ms']['total']['mean']:.1f} vs KISS-ICP "
              f"{k['per_frame_ms_mean']:.1f}: ratio {out['per_frame_cost_ratio_mean']:.2f}; stage means [ms]: "
              + ", ".join(f"{n} {v['mean']:.1f}" for n, v in out["stages_ms"].items() if n != "total"))
    if out.get("ate_se3_m") is not None and k.get("ate_se3_m"):
        print(f"  ATE ratio sgm-odometry / KISS-ICP: {out['ate_se3_m'] / k['ate_se3_m']:.2f}")
    if x.get("note"):
        print(f"  note: {x['note']}")
    write_json(args.json, out)
    return 0
