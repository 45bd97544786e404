"""``sgm-odometry simulate``: write a simulated KITTI/SemanticKITTI sequence (issue 3).

    sgm-odometry simulate --route demo --frames 200 --seed 0 --out data/sim
    sgm-odometry simulate --poses ../shared/data/real/mdgat_kitti/KITTI/poses/00.txt --frames 4541 --out data/sim00

writes ``OUT/sequences/XX/{velodyne,labels,calib.txt,times.txt,poses.txt}`` and ``OUT/poses/XX.txt``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sgm_odometry.cli.common import add_config_option, add_json_option, load_config_arg, write_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--route", metavar="NAME", help="built-in route: demo (closed ~1.8 km, revisits) or test (short)")
    src.add_argument("--poses", type=Path, metavar="FILE", help="KITTI pose file (camera frame, 12 columns) to follow")
    p.add_argument("--frames", type=int, default=None, metavar="N", help="number of frames (default: the whole route)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="world and noise seed (default 0)")
    p.add_argument("--out", type=Path, required=True, metavar="ROOT", help="dataset root to write (holds sequences/, poses/)")
    p.add_argument("--sequence", default="00", metavar="XX", help="sequence name, two digits (default 00)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing ROOT/sequences/XX")
    add_config_option(p)
    add_json_option(p)


def run(args: argparse.Namespace) -> int:
    import time

    from tqdm import tqdm

    from sgm_odometry.errors import SimulationError
    from sgm_odometry.datasets.synthetic import simulation_metadata
    from sgm_odometry.io.provenance import write_simulation_marker
    from sgm_odometry.simulation import LidarSimulator, SimSettings, check_output, make_route, write_sequence

    cfg = load_config_arg(args)
    if args.frames is not None and args.frames <= 0:
        raise SimulationError(f"--frames must be positive, got {args.frames}")
    check_output(args.out, args.sequence, args.overwrite)  # fail before any work
    route = make_route(args.route, args.poses, frames=args.frames, seed=args.seed)
    sim = LidarSimulator(route, seed=args.seed, settings=SimSettings.from_config(getattr(cfg, "simulation", None)))
    t0 = time.perf_counter()
    with tqdm(total=len(route), unit="scan", desc=f"simulate {route.name} -> {args.sequence}") as bar:
        seq_dir = write_sequence(sim, args.out, args.sequence, overwrite=args.overwrite, progress=bar.update)
    write_simulation_marker(seq_dir, simulation_metadata(route.name, args.seed, len(route)))
    dt = time.perf_counter() - t0
    print(f"wrote {len(route)} frames of route {route.name!r} (seed {args.seed}) to {seq_dir} in {dt:.1f} s "
          f"({len(route) / max(dt, 1e-9):.1f} scans/s incl. disk)")
    write_json(args.json, {"route": route.name, "frames": len(route), "seed": args.seed, "sequence_dir": str(seq_dir),
                           "poses_file": str(Path(args.out) / "poses" / f"{args.sequence}.txt"), "seconds": dt})
    return 0
