"""Shrink trained DeepSGM weights to a narrower architecture, as the start point of a fine-tune::

    python tools/shrink_matcher.py --weights SRC.pt --config SMALL.yaml --out INIT.pt [--frames DIR] [--source-config FILE]

``SMALL.yaml`` holds the target ``matching`` architecture; ``--source-config`` the source's (default: the
built-in defaults). ``--frames``: an instance-cache sequence directory of ``sgm-odometry train`` (``.npz``
frames) for the shape / T-Net channel scores and refits and the attention subspaces (without it, weights alone decide). What is kept and how:
:mod:`sgm_odometry.matching.shrink`. Then ``sgm-odometry train matcher --init-weights INIT.pt --config SMALL.yaml``.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

import torch

from sgm_odometry.config import load_config
from sgm_odometry.matching.batching import collate_instances
from sgm_odometry.matching.matcher import class_names_of, read_weights, save_weights
from sgm_odometry.matching.model import DeepSGM
from sgm_odometry.matching.pair_dataset import load_frame
from sgm_odometry.matching.shrink import attention_inputs, point_mlp_activations, shrink_state
from sgm_odometry.semantics.graph import build_graph


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="shrink DeepSGM weights to a narrower architecture (fine-tune start point)")
    p.add_argument("--weights", type=Path, required=True, help="trained source weights (.pt)")
    p.add_argument("--config", type=Path, required=True, help="config file with the target matching architecture")
    p.add_argument("--source-config", type=Path, default=None, help="config of the source weights (default: built-in defaults)")
    p.add_argument("--frames", type=Path, default=None, help="instance-cache sequence directory for the channel scores, refits and attention subspaces")
    p.add_argument("--max-frames", type=int, default=30, help="at most this many (evenly strided) frames of --frames")
    p.add_argument("--out", type=Path, required=True, help="weights file to write")
    p.add_argument("--note", default="pruned / refitted start point of a fine-tune", help="note stored in the file's metadata")
    args = p.parse_args(argv)

    cfg_dst = load_config(args.config)
    cfg_src = load_config(args.source_config)
    names = class_names_of(cfg_dst)
    meta, state = read_weights(args.weights)
    src_model = DeepSGM(cfg_src.matching, len(names))
    try:
        src_model.load_state_dict(state)
    except RuntimeError:
        print(f"shrink_matcher: {args.weights} does not fit the source architecture; pass its config as --source-config "
              "(e.g. the matching keys of its model-card section)", file=sys.stderr)
        return 2
    batches = []
    if args.frames is not None:
        files = sorted(args.frames.glob("*.npz"))
        for path in files[:: max(1, len(files) // max(args.max_frames, 1))][: args.max_frames]:
            inst = load_frame(path).instances
            if len(inst) >= 3 and inst.class_names == names:
                batches.append(collate_instances([inst], [build_graph(inst, cfg_dst.semantics.graph_knn)]))
    acts = point_mlp_activations(src_model, batches) if src_model.shape_branch is not None and batches else None
    stats = attention_inputs(src_model, batches) if len(batches) > 1 else None
    try:
        new, missing = shrink_state(state, cfg_src.matching, cfg_dst.matching, len(names), acts, stats)
    except ValueError as err:
        print(f"shrink_matcher: {err}", file=sys.stderr)
        return 2
    model = DeepSGM(cfg_dst.matching, len(names))
    model.load_state_dict(new)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    frames = None if args.frames is None else {"dir": str(args.frames), "frames_used": len(batches)}
    save_weights(model, args.out, names, extra={"shrunk_from": str(args.weights), "source_sha256": hashlib.sha256(args.weights.read_bytes()).hexdigest()[:16],
                                                "source_architecture_hash": meta.get("architecture_hash"),
                                                "shrink_frames": frames, "note": args.note})
    count = sum(t.numel() for k, t in new.items() if not k.endswith("num_batches_tracked"))
    print(f"wrote {args.out}: {count} parameters, {len(missing)} tensors without a source{' ' + str(missing[:4]) if missing else ''}")
    return 0


if __name__ == "__main__":
    torch.set_num_threads(1)
    sys.exit(main())
