"""Inference time of the DeepSGM matcher per pair (synthetic scenes), one CPU thread by default.

    python tools/bench_matcher_speed.py [--instances 200] [--repeats 30] [--threads 1]
        [--matching '{"shape_points": 64}'] [--json out.json]

Times ``DeepSGMMatcher.match_detailed`` end to end (collate, network, Sinkhorn, hard matches) on pairs of
N instances with K = semantics.fps_points points each, after warm-up, and the stages separately; also the
streaming cost of the per-scene encoding cache (``encode_scene`` of the new scan + ``match_encoded`` against
the previous scan's cached encoding: what odometry pays per frame).
The weights are random (timing does not depend on their values). Machines are noisy: quote medians and
compare against a baseline measured in the same run; ``cpu_ms_per_pair_median`` (thread CPU time) is less
affected by other processes than wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from sgm_odometry.config import config_from_dict
from sgm_odometry.matching.batching import collate_instances
from sgm_odometry.matching.matcher import DeepSGMMatcher
from sgm_odometry.matching.model import DeepSGM
from sgm_odometry.matching.optimal_transport import log_sinkhorn
from sgm_odometry.matching.synthetic import synthetic_pair


def _time(fn, repeats: int, cpu: list[float] | None = None) -> list[float]:
    """Wall times [ms]; with ``cpu`` also this thread's CPU times [ms] (less sensitive to a busy machine)."""
    out = []
    for _ in range(repeats):
        c = time.thread_time()
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1e3)
        if cpu is not None:
            cpu.append((time.thread_time() - c) * 1e3)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--matching", type=str, default="{}", help="JSON overrides of the matching config stage")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = config_from_dict({"matching": json.loads(args.matching)})
    names = tuple(cfg.semantics.classes)
    rng = np.random.default_rng(0)
    pair = synthetic_pair(rng, args.instances, class_names=names, fps_points=cfg.semantics.fps_points,
                          knn=cfg.semantics.graph_knn, drop_fraction=0.0, extra_fraction=0.0)
    torch.manual_seed(0)
    model = DeepSGM(cfg.matching, len(names)).eval()
    matcher = DeepSGMMatcher.from_model(model, cfg)
    run = lambda: matcher.match_detailed(pair.x, pair.graph_x, pair.y, pair.graph_y)  # noqa: E731
    for _ in range(5):
        run()
    cpu_total: list[float] = []
    total = _time(run, args.repeats, cpu_total)
    enc_x = matcher.encode_scene(pair.x, pair.graph_x)
    enc_y = matcher.encode_scene(pair.y, pair.graph_y)
    cpu_enc: list[float] = []
    t_enc = _time(lambda: matcher.encode_scene(pair.y, pair.graph_y), args.repeats, cpu_enc)
    cpu_me: list[float] = []
    t_me = _time(lambda: matcher.match_encoded_detailed(enc_x, enc_y), args.repeats, cpu_me)
    cpu_stream: list[float] = []
    stream = _time(lambda: matcher.match_encoded_detailed(enc_x, matcher.encode_scene(pair.y, pair.graph_y)),
                   args.repeats, cpu_stream)
    bx = collate_instances([pair.x], [pair.graph_x])
    by = collate_instances([pair.y], [pair.graph_y])
    with torch.inference_mode():
        enc = _time(lambda: model.encode(bx), args.repeats)
        feats = _time(lambda: model.cached_features(enc_x.features, enc_x.mask, enc_y.features, enc_y.mask), args.repeats)
        fx, fy = model.cached_features(enc_x.features, enc_x.mask, enc_y.features, enc_y.mask)
        s = model.scores(fx, fy)
        it = cfg.matching.sinkhorn_iterations
        sk_fast = _time(lambda: log_sinkhorn(s, model.dustbin, bx.mask, by.mask, it, fast=True), args.repeats)
        sk_log = _time(lambda: log_sinkhorn(s, model.dustbin, bx.mask, by.mask, it, fast=False), args.repeats)
    res = {
        "instances": args.instances,
        "fps_points": cfg.semantics.fps_points,
        "threads": args.threads,
        "repeats": args.repeats,
        "matching_overrides": json.loads(args.matching),
        "ms_per_pair_median": statistics.median(total),
        "ms_per_pair_min": min(total),
        "ms_per_pair_p90": float(np.percentile(total, 90)),
        "cpu_ms_per_pair_median": statistics.median(cpu_total),
        "cpu_ms_per_pair_min": min(cpu_total),
        "ms_stream_per_frame_median": statistics.median(stream),
        "cpu_ms_stream_per_frame_median": statistics.median(cpu_stream),
        "cpu_ms_encode_scene_median": statistics.median(cpu_enc),
        "cpu_ms_match_encoded_median": statistics.median(cpu_me),
        "ms_encode_scene_median": statistics.median(t_enc),
        "ms_match_encoded_median": statistics.median(t_me),
        "load_average_1min": os.getloadavg()[0],
        "ms_encoders_one_scene_median": statistics.median(enc),
        "ms_cross_attention_median": statistics.median(feats),
        "ms_sinkhorn_fast_median": statistics.median(sk_fast),
        "ms_sinkhorn_logdomain_median": statistics.median(sk_log),
        "parameters": sum(p.numel() for p in model.parameters()),
        "torch": str(torch.__version__),
    }
    text = json.dumps(res, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
