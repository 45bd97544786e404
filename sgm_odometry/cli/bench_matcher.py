"""``sgm-odometry bench matcher``: DeepSGM inference time per pair with the shipped (or given) weights::

    sgm-odometry bench matcher [--instances 50,100,200] [--repeats 30] [--warmup 5] [--threads 1]
        [--weights FILE] [--config FILE] [--json PATH]

Synthetic instance sets (:func:`sgm_odometry.matching.synthetic.synthetic_pair`, seeded, exactly N instances
on both sides, K = ``semantics.fps_points`` FPS points each, kNN graph with k = ``semantics.graph_knn``).
Two figures per size, timed in alternation so that both see the same machine load:

* ``pair``: ``match_detailed`` from scratch, i.e. both scans collated and encoded, cross-attention,
  Sinkhorn and hard matches (matching two arbitrary scans, e.g. a loop candidate seen for the first time);
* ``cached``: what odometry pays per frame: ``encode_scene`` of the new scan + ``match_encoded_detailed``
  against the previous scan's cached encoding.

Medians over ``--repeats`` after ``--warmup`` runs, wall time and this thread's CPU time (less affected by
other processes on a shared machine). The CLI's malloc tuning (:mod:`sgm_odometry.malloc_tuning`) is part of
what is measured; ``sgm-odometry --no-malloc-tuning bench matcher`` measures glibc's defaults. Issue 5's target is <= 20 ms per pair at <= 200 instances on one core.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from sgm_odometry.cli.common import add_config_option, add_json_option, load_config_arg, write_json

TARGET_MS = 20.0
TARGET_INSTANCES = 200


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--instances", default="50,100,200", metavar="N,N,...", help="instance counts per scan (default 50,100,200)")
    p.add_argument("--repeats", type=int, default=30, metavar="R", help="timed runs per figure and size (default 30)")
    p.add_argument("--warmup", type=int, default=5, metavar="W", help="untimed runs first (default 5)")
    p.add_argument("--threads", type=int, default=1, metavar="T", help="torch threads (default 1: one CPU core)")
    p.add_argument("--seed", type=int, default=0, help="seed of the synthetic scenes (default 0)")
    p.add_argument("--weights", type=Path, default=None, metavar="FILE",
                   help="DeepSGM weights file (overrides matching.weights_path / the shipped weights)")
    add_config_option(p)
    add_json_option(p)


def _stats(wall_ms: list[float], cpu_ms: list[float]) -> dict[str, float]:
    import numpy as np

    w, c = np.asarray(wall_ms), np.asarray(cpu_ms)
    return {"median": float(np.median(w)), "min": float(w.min()), "p90": float(np.percentile(w, 90)),
            "cpu_median": float(np.median(c))}


def _measure(matcher: Any, pair: Any, repeats: int, warmup: int) -> dict[str, dict[str, float]]:
    import time

    def pair_run() -> None:
        matcher.match_detailed(pair.x, pair.graph_x, pair.y, pair.graph_y)

    enc_prev = matcher.encode_scene(pair.x, pair.graph_x)

    def cached_run() -> None:
        matcher.match_encoded_detailed(enc_prev, matcher.encode_scene(pair.y, pair.graph_y))

    enc_y = matcher.encode_scene(pair.y, pair.graph_y)
    runs = {
        "pair": pair_run,
        "cached": cached_run,
        "encode_scene": lambda: matcher.encode_scene(pair.y, pair.graph_y),
        "match_encoded": lambda: matcher.match_encoded_detailed(enc_prev, enc_y),
    }
    for _ in range(warmup):
        for fn in runs.values():
            fn()
    wall: dict[str, list[float]] = {k: [] for k in runs}
    cpu: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(repeats):  # alternate the figures: they see the same load
        for name, fn in runs.items():
            c0, t0 = time.thread_time(), time.perf_counter()
            fn()
            wall[name].append((time.perf_counter() - t0) * 1e3)
            cpu[name].append((time.thread_time() - c0) * 1e3)
    return {k: _stats(wall[k], cpu[k]) for k in runs}


def run(args: argparse.Namespace) -> int:
    from importlib.metadata import version

    import numpy as np

    from sgm_odometry.errors import ModelError, SgmError
    from sgm_odometry.matching.matcher import make_matcher, resolve_weights_path
    from sgm_odometry.matching.synthetic import synthetic_pair

    try:
        sizes = [int(s) for s in str(args.instances).split(",") if s.strip()]
    except ValueError:
        raise SgmError(f"--instances {args.instances!r}: expected comma-separated integers, e.g. 50,100,200") from None
    if not sizes or min(sizes) < 3:
        raise SgmError("--instances: every size must be >= 3 (matching.min_instances)")
    if args.repeats < 1 or args.warmup < 0 or args.threads < 1:
        raise SgmError("--repeats and --threads must be >= 1, --warmup >= 0")
    cfg = load_config_arg(args)
    update: dict[str, Any] = {"inference_threads": args.threads}  # the matcher sets torch's threads per call
    if args.weights is not None:
        if not args.weights.is_file():
            raise ModelError(f"{args.weights}: weights file not found (--weights)")
        update["weights_path"] = str(args.weights)
    cfg = cfg.model_copy(update={"matching": cfg.matching.model_copy(update=update)})
    matcher = make_matcher(cfg)
    if matcher is None:
        raise ModelError(f"{resolve_weights_path(cfg)}: no DeepSGM weights; pass --weights FILE or set matching.weights_path")
    names = tuple(cfg.semantics.classes)
    rows = []
    for n in sizes:
        pair = synthetic_pair(np.random.default_rng([args.seed, n]), n, class_names=names, fps_points=cfg.semantics.fps_points,
                              knn=cfg.semantics.graph_knn, drop_fraction=0.0, extra_fraction=0.0)
        res = _measure(matcher, pair, args.repeats, args.warmup)
        rows.append({
            "instances": n,
            "ms_per_pair_median": res["pair"]["median"],
            "ms_per_pair_min": res["pair"]["min"],
            "ms_per_pair_p90": res["pair"]["p90"],
            "cpu_ms_per_pair_median": res["pair"]["cpu_median"],
            "ms_per_frame_cached_median": res["cached"]["median"],
            "ms_per_frame_cached_min": res["cached"]["min"],
            "ms_per_frame_cached_p90": res["cached"]["p90"],
            "cpu_ms_per_frame_cached_median": res["cached"]["cpu_median"],
            "ms_encode_scene_median": res["encode_scene"]["median"],
            "ms_match_encoded_median": res["match_encoded"]["median"],
        })
    at_target = [r for r in rows if r["instances"] == TARGET_INSTANCES]
    payload: dict[str, Any] = {
        "weights": str(matcher.weights_path),
        "architecture_hash": (matcher.metadata or {}).get("architecture_hash"),
        "fps_points": cfg.semantics.fps_points,
        "graph_knn": cfg.semantics.graph_knn,
        "sinkhorn_iterations": cfg.matching.sinkhorn_iterations,
        "threads": args.threads,
        "repeats": args.repeats,
        "warmup": args.warmup,
        "seed": args.seed,
        "sizes": rows,
        "target_ms": TARGET_MS,
        "target_instances": TARGET_INSTANCES,
        "target_met_pair": bool(at_target[0]["ms_per_pair_median"] <= TARGET_MS) if at_target else None,
        "target_met_cached": bool(at_target[0]["ms_per_frame_cached_median"] <= TARGET_MS) if at_target else None,
        "load_average_1min": os.getloadavg()[0],
        "malloc_tuning": bool(getattr(args, "malloc_tuning", False)),
        "torch": version("torch"),
    }
    print(f"DeepSGM inference, {args.threads} torch thread(s), K = {cfg.semantics.fps_points} points, "
          f"median of {args.repeats} after {args.warmup} warm-up runs (wall ms; CPU ms in brackets)")
    print(f"{'instances':>9} | {'pair (2 encodes + match)':>26} | {'per frame, cached prev':>24} | {'encode':>7} | {'match':>7}")
    for r in rows:
        print(f"{r['instances']:>9} | {r['ms_per_pair_median']:>10.1f} ({r['cpu_ms_per_pair_median']:5.1f}) min {r['ms_per_pair_min']:5.1f} | "
              f"{r['ms_per_frame_cached_median']:>8.1f} ({r['cpu_ms_per_frame_cached_median']:5.1f}) min {r['ms_per_frame_cached_min']:5.1f} | "
              f"{r['ms_encode_scene_median']:>7.1f} | {r['ms_match_encoded_median']:>7.1f}")
    if at_target:
        for key, label in (("target_met_pair", "pair"), ("target_met_cached", "cached per frame")):
            print(f"target <= {TARGET_MS:.0f} ms at {TARGET_INSTANCES} instances ({label}): {'met' if payload[key] else 'NOT met'}")
    print(f"load average (1 min): {payload['load_average_1min']:.2f}; glibc malloc thresholds: "
          f"{'tuned by the CLI' if payload['malloc_tuning'] else 'defaults (--no-malloc-tuning)'}")
    write_json(args.json, payload)
    return 0
