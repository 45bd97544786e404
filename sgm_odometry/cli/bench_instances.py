"""``sgm-odometry bench instances``: semantic instance extraction on every labelled frame of a sequence.

Reports scan loading, extraction and graph time per scan (median and mean over frames x repeats, one process;
the extraction kernels are serial, ``--threads`` caps the thread pools, default 2 as on the target machine),
the one-off cost of the first extraction in the process (numba kernels: compiled once, then loaded from their
cache), instances per scan, per-class counts, repeatability on consecutive frames (share of instances with at least
``--min-points`` points that have a GT counterpart within beta in the next frame, GT poses from the dataset)
and car purity against the SemanticKITTI instance ids; optionally a PNG top view of one scan::

    sgm-odometry bench instances --data ROOT --sequence 07 [--config FILE] [--json PATH] [--png PATH]
        [--every S] [--max-frames N] [--repeats R] [--threads T]
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from sgm_odometry.cli.common import add_config_option, add_json_option, load_config_arg, write_json

# issue 4: extraction <= 30 ms, graph <= 2 ms; issue 6 (SLAM at 10 frames/s): extraction + graph <= 8 ms per scan
TARGETS = {
    "extract_ms_median": 30.0,
    "graph_ms_median": 2.0,
    "instances_ms_median": 8.0,
    "repeatability": 0.9,
    "car_purity": 0.9,
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=Path, required=True, metavar="ROOT", help="KITTI-layout root (sequences/XX/...)")
    p.add_argument("--sequence", required=True, metavar="XX", help="sequence name, e.g. 07")
    add_config_option(p)
    add_json_option(p)
    p.add_argument("--png", type=Path, default=None, metavar="PATH", help="write a top view of one scan here")
    p.add_argument("--png-frame", type=int, default=None, metavar="N", help="frame drawn in the PNG (default: first)")
    p.add_argument("--repeats", type=int, default=5, metavar="R", help="timed extractions per frame (default 5)")
    p.add_argument("--every", type=int, default=1, metavar="S", help="use every S-th labelled frame (default 1: all)")
    p.add_argument("--max-frames", type=int, default=None, metavar="N", help="at most N frames (after --every)")
    p.add_argument("--threads", type=int, default=2, metavar="T", help="thread cap for numba/BLAS pools (default 2)")
    p.add_argument(
        "--min-points", type=int, default=300, metavar="N", help="repeatability counts instances with >= N points"
    )


def _labelled_frames(ds: Any) -> tuple[list[int], list[int]]:
    have, missing = [], []
    for i in ds.frame_indices:
        (have if (ds.labels_dir / f"{int(i):06d}.label").is_file() else missing).append(int(i))
    return have, missing


def _draw(path: Path, scan: Any, extraction: Any, graph: Any, title: str, max_range_m: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.collections import LineCollection

    inst = extraction.instances
    pi = extraction.point_instance
    xyz = scan.xyz
    fig, ax = plt.subplots(figsize=(10, 10), dpi=110)
    rest = np.flatnonzero(pi < 0)[::4]
    ax.scatter(xyz[rest, 0], xyz[rest, 1], s=0.2, c="0.8", linewidths=0, rasterized=True)
    mem = np.flatnonzero(pi >= 0)
    cmap = plt.get_cmap("tab20")
    ax.scatter(xyz[mem, 0], xyz[mem, 1], s=0.4, c=cmap((pi[mem] * 7) % 20), linewidths=0, rasterized=True)
    c = inst.centroids_m
    if graph.edges.size:
        ax.add_collection(LineCollection(c[graph.edges][:, :, :2], colors="k", linewidths=0.4, alpha=0.5))
    ax.scatter(c[:, 0], c[:, 1], s=14, c="k", zorder=3)
    for i in range(len(inst)):
        ax.annotate(inst.class_names[inst.class_ids[i]], c[i, :2], fontsize=5, xytext=(2, 2), textcoords="offset points")
    ax.add_patch(plt.Circle((0.0, 0.0), max_range_m, fill=False, ls="--", lw=0.6, color="0.5"))
    ax.set_xlim(-max_range_m - 2, max_range_m + 2)
    ax.set_ylim(-max_range_m - 2, max_range_m + 2)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (LiDAR frame)")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def _limit_threads(n: int) -> None:
    """Cap the thread pools this process may use (BLAS/OpenMP variables only reach libraries loaded later)."""
    import os

    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ.setdefault(var, str(n))
    from sgm_odometry.semantics._kernels import set_num_threads

    set_num_threads(n)


def run(args: argparse.Namespace) -> int:
    import time

    _limit_threads(max(1, int(args.threads)))
    import numpy as np

    from sgm_odometry.datasets.kitti import KittiDataset
    from sgm_odometry.errors import DataError, SgmError
    from sgm_odometry.semantics import (
        build_graph,
        class_purity,
        extract_instances_with_assignment,
        repeatability,
    )
    from sgm_odometry.semantics.instances import NO_LABELS_HINT

    cfg = load_config_arg(args)
    sem = cfg.semantics
    if cfg.data.labels == "predicted":
        raise SgmError("bench instances: data.labels 'predicted' is not supported here; use ground_truth or files")
    labels_dir = cfg.data.labels_dir if cfg.data.labels == "files" else None
    ds = KittiDataset(args.data, args.sequence, labels_dir=labels_dir)
    frames, unlabelled = _labelled_frames(ds)
    if not frames:
        raise DataError(f"{ds.labels_dir}: no NNNNNN.label files for the scans of sequence {args.sequence}; {NO_LABELS_HINT}")
    frames = frames[:: max(1, int(args.every))]
    if args.max_frames is not None:
        frames = frames[: max(1, int(args.max_frames))]
    repeats = max(1, int(args.repeats))

    extract_ms: list[float] = []
    extract_cpu_ms: list[float] = []
    extract_best_ms: list[float] = []  # per frame: fastest of the repeats (least disturbed by other processes)
    graph_ms: list[float] = []
    load_ms: list[float] = []
    instances_ms: list[float] = []  # per frame: median extraction + median graph
    first_call_ms: float | None = None
    results: dict[int, Any] = {}
    scans: dict[int, Any] = {}
    per_frame: list[dict[str, Any]] = []
    names = tuple(sem.classes)
    counts = np.zeros(len(names), dtype=np.int64)
    pur_major = pur_total = pur_n = 0
    for f in frames:
        t0 = time.perf_counter()
        scan = ds.scan(f)
        load_ms.append(1e3 * (time.perf_counter() - t0))
        t0 = time.perf_counter()
        extraction = extract_instances_with_assignment(scan, sem)  # warm-up, not timed
        if first_call_ms is None:
            first_call_ms = 1e3 * (time.perf_counter() - t0)
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            extraction = extract_instances_with_assignment(scan, sem)
            extract_ms.append(1e3 * (time.perf_counter() - t0))
            extract_cpu_ms.append(1e3 * (time.process_time() - c0))
        extract_best_ms.append(min(extract_ms[-repeats:]))
        inst = extraction.instances
        for _ in range(repeats):
            t0 = time.perf_counter()
            graph = build_graph(inst, sem.graph_knn)
            graph_ms.append(1e3 * (time.perf_counter() - t0))
        instances_ms.append(float(np.median(extract_ms[-repeats:]) + np.median(graph_ms[-repeats:])))
        counts += np.bincount(inst.class_ids, minlength=len(names))
        row: dict[str, Any] = {"frame": f, "points": len(scan), "instances": len(inst)}
        if scan.instance_id is not None:
            p = class_purity(inst, extraction.point_instance, scan.instance_id, "car")
            pur_major, pur_total, pur_n = pur_major + p.points_majority, pur_total + p.points_total, pur_n + p.n_instances
            row["car_instances"] = p.n_instances
            row["car_purity"] = p.purity
        per_frame.append(row)
        results[f] = (extraction, graph)
        scans[f] = scan if args.png is not None and (args.png_frame in (None, f)) else None

    poses = ds.gt_poses_lidar()
    pairs: list[dict[str, Any]] = []
    found = eligible = 0
    for a, b in zip(frames[:-1], frames[1:]):
        if b != a + 1 or poses is None or b >= poses.shape[0]:
            continue
        T_a_b = np.linalg.inv(poses[a]) @ poses[b]
        fa, el = repeatability(results[a][0].instances, results[b][0].instances, T_a_b, sem.gt_match_radius_m, args.min_points)
        found, eligible = found + fa, eligible + el
        pairs.append({"a": a, "b": b, "found": fa, "eligible": el, "repeatability": fa / el if el else None})

    n_scans = len(frames)
    payload: dict[str, Any] = {
        "data": str(args.data),
        "sequence": args.sequence,
        "frames": frames,
        "frames_without_labels": unlabelled,
        "cluster_method": sem.cluster_method,
        "threads": int(args.threads),
        "repeats": repeats,
        "load_ms_median": float(np.median(load_ms)),
        "load_ms_mean": float(np.mean(load_ms)),
        "extract_ms_median": float(np.median(extract_ms)),
        "extract_ms_mean": float(np.mean(extract_ms)),
        "extract_cpu_ms_median": float(np.median(extract_cpu_ms)),
        "extract_ms_best_median": float(np.median(extract_best_ms)),
        "graph_ms_median": float(np.median(graph_ms)),
        "graph_ms_mean": float(np.mean(graph_ms)),
        "instances_ms_median": float(np.median(instances_ms)),
        "instances_ms_mean": float(np.mean(instances_ms)),
        "first_call_ms": first_call_ms,
        "instances_per_scan_mean": float(sum(r["instances"] for r in per_frame) / n_scans),
        "repeatability": found / eligible if eligible else None,
        "repeatability_min_points": int(args.min_points),
        "repeatability_pairs": pairs,
        "car_purity": pur_major / pur_total if pur_total else None,
        "car_instances": pur_n,
        "class_counts": {n: {"total": int(c), "per_scan_mean": float(c) / n_scans} for n, c in zip(names, counts)},
        "per_frame": per_frame,
        "targets": TARGETS,
    }

    print(f"bench instances: {args.data} sequence {args.sequence}: {n_scans} labelled frames"
          + (f" ({len(unlabelled)} without labels skipped)" if unlabelled else ""))
    print(f"{'class':<15}{'total':>7}{'per scan':>10}")
    for n, c in zip(names, counts):
        print(f"{n:<15}{int(c):>7}{c / n_scans:>10.1f}")

    def fmt(v: Any, spec: str) -> str:
        return "n/a" if v is None else format(v, spec)

    rep_txt = fmt(payload["repeatability"], ".3f") + (f" ({found}/{eligible} over {len(pairs)} pairs)" if pairs else " (no consecutive frames with GT)")
    print(f"extract_ms_median       {payload['extract_ms_median']:.2f}   (target <= {TARGETS['extract_ms_median']:.0f}; "
          f"CPU time {payload['extract_cpu_ms_median']:.2f} ms, fastest repeat {payload['extract_ms_best_median']:.2f} ms; "
          "wall time includes waiting on a busy machine)")
    print(f"graph_ms_median         {payload['graph_ms_median']:.3f}  (target <= {TARGETS['graph_ms_median']:.0f})")
    print(f"ms per scan ({n_scans} scans x {repeats} repeats, threads {args.threads}): "
          f"load median {payload['load_ms_median']:.2f} mean {payload['load_ms_mean']:.2f} | "
          f"extract median {payload['extract_ms_median']:.2f} mean {payload['extract_ms_mean']:.2f} | "
          f"graph median {payload['graph_ms_median']:.3f} mean {payload['graph_ms_mean']:.3f} | "
          f"extract+graph median {payload['instances_ms_median']:.2f} mean {payload['instances_ms_mean']:.2f} "
          f"(target <= {TARGETS['instances_ms_median']:.0f})")
    print(f"first extraction in this process {first_call_ms:.0f} ms (compiles the kernels once, later loads their cache)")
    print(f"instances_per_scan_mean {payload['instances_per_scan_mean']:.1f}")
    print(f"repeatability           {rep_txt}  (target >= {TARGETS['repeatability']})")
    print(f"car_purity              {fmt(payload['car_purity'], '.3f')} ({pur_n} car instances)  (target >= {TARGETS['car_purity']})")

    if args.png is not None:
        f = args.png_frame if args.png_frame is not None else frames[0]
        if f not in results:
            raise DataError(f"--png-frame {f}: not a labelled frame of sequence {args.sequence} (have {frames})")
        extraction, graph = results[f]
        _draw(args.png, scans[f], extraction, graph, f"sequence {args.sequence} frame {f:06d}: {len(extraction.instances)} instances, "
              f"kNN graph k={sem.graph_knn} (dashed: max_range_m)", sem.max_range_m)
        payload["png"] = str(args.png)
        print(f"wrote {args.png}")
    write_json(args.json, payload)
    return 0
