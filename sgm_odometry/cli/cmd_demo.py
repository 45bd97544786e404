"""``sgm-odometry demo``: simulate the built-in route (if needed), run SLAM, evaluate vs GT and KISS-ICP.

    sgm-odometry demo                       # data/sim_demo (simulated once), runs/<timestamp>
    sgm-odometry demo --frames 300 --json demo.json
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from sgm_odometry.cli.common import add_config_option, add_json_option, load_config_arg, write_json

DEFAULT_DATA = Path("data") / "sim_demo"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=None, metavar="RUN_DIR", help="run directory (default runs/<timestamp>)")
    p.add_argument("--data", type=Path, default=DEFAULT_DATA, metavar="ROOT",
                   help=f"where the simulated demo sequence lives / is written (default {DEFAULT_DATA})")
    p.add_argument("--route", default="demo", metavar="NAME", help="built-in route to simulate (default demo)")
    p.add_argument("--frames", type=int, default=None, metavar="N", help="use only the first N frames of the route")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="simulation seed (default 0)")
    p.add_argument("--no-rerun", action="store_true", help="do not write the rerun recording")
    add_config_option(p)
    add_json_option(p)


def _ensure_simulated(root: Path, route_name: str, frames: int | None, seed: int, config: Any) -> None:
    from sgm_odometry.datasets.synthetic import simulation_metadata, simulator_code_hash
    from sgm_odometry.io.provenance import read_simulation_marker, write_simulation_marker
    from sgm_odometry.simulation import LidarSimulator, SimSettings, make_route, write_sequence

    seq = root / "sequences" / "00"
    route = make_route(route_name, None, frames=None, seed=seed)
    need = len(route) if frames is None else min(frames, len(route))
    have = len(list((seq / "velodyne").glob("*.bin"))) if (seq / "velodyne").is_dir() else 0
    why = "not there yet"
    if have >= need and (root / "poses" / "00.txt").is_file():
        marker = read_simulation_marker(seq)
        old, now = (marker or {}).get("simulator_code_hash"), simulator_code_hash()
        if old is None or (old == now and marker.get("seed") in (None, seed)):  # None: an older marker, kept
            print(f"demo data: {seq} ({have} frames, simulated earlier)")
            if marker is None:  # simulated by a version that wrote no marker
                write_simulation_marker(seq, {**simulation_metadata(route_name, seed, have), "note": "marker added by the demo"})
            return
        why = (f"simulated by another simulator version ({old}, now {now})" if old != now
               else f"simulated with seed {marker.get('seed')}")
    from tqdm import tqdm

    print(f"demo data: simulating route {route_name!r} ({len(route)} frames, seed {seed}) into {seq} ({why})")
    sim = LidarSimulator(route, seed=seed, settings=SimSettings.from_config(getattr(config, "simulation", None)))
    with tqdm(total=len(route), unit="scan", desc="simulate", disable=None) as bar:
        seq_dir = write_sequence(sim, root, "00", overwrite=True, progress=bar.update)
    write_simulation_marker(seq_dir, simulation_metadata(route_name, seed, len(route)))


def _table(ours: dict[str, Any], kiss: dict[str, Any] | None, speed: dict[str, float]) -> str:
    def f(v: Any, fmt: str = ".3f") -> str:
        return "n/a" if v is None else format(v, fmt)

    rows = [
        ("KITTI t_err [%] (odometry)", f(ours.get("t_err_pct")), f(kiss and kiss.get("t_err_pct"))),
        ("KITTI r_err [deg/100 m]", f(ours.get("r_err_deg_per_100m"), ".4f"), f(kiss and kiss.get("r_err_deg_per_100m"), ".4f")),
        ("ATE SE(3) [m], odometry", f(ours.get("ate_se3_m_odometry")), f(kiss and kiss.get("ate_se3_m"))),
        ("ATE SE(3) [m], final", f(ours.get("ate_se3_m")), f(kiss and kiss.get("ate_se3_m"))),
        ("per-frame median [ms]", f(speed["ours_ms"], ".1f"), f(speed["kiss_ms"], ".1f")),
    ]
    w = max(len(r[0]) for r in rows)
    lines = [f"  {'':<{w}}  {'sgm-odometry':>13}  {'KISS-ICP':>10}"]
    lines += [f"  {a:<{w}}  {b:>13}  {c:>10}" for a, b, c in rows]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from sgm_odometry.baseline import run_kiss_baseline
    from sgm_odometry.datasets.kitti import KittiDataset
    from sgm_odometry.evaluation.slam import slam_figures
    from sgm_odometry.io.loops_csv import read_loops_csv
    from sgm_odometry.runner import run_sequence

    config = load_config_arg(args)
    _ensure_simulated(args.data, args.route, args.frames, args.seed, config)
    dataset = KittiDataset(args.data, "00")
    frames = dataset.frame_indices if args.frames is None else dataset.frame_indices[: args.frames]

    logger_factory = None
    if not args.no_rerun:
        from sgm_odometry.viz import make_logger

        def logger_factory(run_dir: Path, append: bool) -> Any:
            return make_logger(run_dir / "recording.rrd", config=getattr(config, "viz", None), append=append)

    from tqdm import tqdm

    with tqdm(total=len(frames), unit="scan", desc="sgm-odometry", disable=None) as bar:
        summary = run_sequence(dataset, config, args.out, logger_factory=logger_factory,
                               progress=lambda d, t, r: bar.update(1), max_frames=len(frames))
    with tqdm(total=len(frames), unit="scan", desc="KISS-ICP baseline", disable=None) as bar:
        base = run_kiss_baseline(dataset, config, frames, progress=lambda d, t: bar.update(1))
    loops = read_loops_csv(summary.run_dir / "loops.csv") if (summary.run_dir / "loops.csv").is_file() else []
    figs = slam_figures(dataset.gt_poses_lidar(), dataset.calib, summary.frame_indices, summary.odometry_poses_lidar,
                        summary.optimised_poses_lidar, loops, (base.frame_indices, base.poses_lidar),
                        plot_dir=summary.run_dir / "plots")
    kiss = figs.get("kiss_icp")
    if kiss is not None:
        kiss.update({"fps": base.fps, "per_frame_ms_median": float(np.median(base.per_frame_ms))})
    speed = {"ours_ms": summary.per_frame_ms_median, "kiss_ms": float(np.median(base.per_frame_ms))}
    print()
    print(f"demo: {summary.frames} frames of route {args.route!r}; run directory {summary.run_dir}")
    print(f"  {summary.fallback_frames} frames used the KISS-ICP fallback; loops: {figs['loops_accepted']} accepted "
          f"({figs['loops_false']} false), revisits closed {figs['revisits_closed']}/{figs['revisits']}")
    print(_table(figs, kiss, speed))
    if speed["kiss_ms"] > 0:
        print(f"  per-frame cost ratio sgm-odometry / KISS-ICP: {speed['ours_ms'] / speed['kiss_ms']:.2f}")
    for p in figs.get("plots", []):
        print(f"  plot: {p}")
    payload = {**summary.to_json(), **{k: v for k, v in figs.items() if k != "plots"}, "plots": figs.get("plots", [])}
    (summary.run_dir / "demo.json").write_text(__import__("json").dumps(payload, indent=2, default=str) + "\n")
    write_json(args.json, payload)
    return 0
