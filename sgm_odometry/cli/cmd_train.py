"""``sgm-odometry train``: train the DeepSGM matcher (issue 5) or the range-image segmenter (issue 8).

    sgm-odometry train --simulate --out runs/matcher                      # simulated KITTI 00-05 / 06-07
    sgm-odometry train matcher --data /data/semantickitti --out runs/real --epochs 10
    sgm-odometry train --simulate --out runs/matcher --resume --epochs 30 # continue to epoch 30

Writes ``OUT/checkpoint.pt`` (every epoch; ``--resume`` continues from it), ``OUT/deepsgm.pt`` (best epoch,
loadable by the matcher: ``matching`` weights), ``OUT/history.json`` and ``OUT/curves.png``.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from sgm_odometry.cli.common import add_config_option, add_json_option, load_config_arg, stale_cache_note, write_json

POSES_ENV = "SGM_ODOMETRY_KITTI_POSES"


def _seq_list(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("target", nargs="?", default="matcher", choices=["matcher", "segmenter"],
                   help="what to train (default: matcher; segmenter: the range-image segmenter, config segmentation.training)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--data", type=Path, metavar="ROOT", help="KITTI-layout root with sequences/XX/{velodyne,labels} and poses")
    src.add_argument("--simulate", action="store_true",
                     help="simulated sequences along KITTI pose files (the default when --data is not given)")
    p.add_argument("--poses-dir", type=Path, metavar="DIR",
                   help=f"folder of KITTI poses XX.txt to simulate along (default: ${POSES_ENV}, else "
                        "../shared/data/real/mdgat_kitti/KITTI/poses beside the repository)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (checkpoint, weights, curves)")
    p.add_argument("--epochs", type=int, metavar="N", help="epochs to reach (default: training.epochs)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--seed", type=int, metavar="S", help="seed (default: training.seed)")
    p.add_argument("--max-minutes", type=float, metavar="M", help="time budget of this run (default: training.max_minutes; 0: none)")
    p.add_argument("--cache", type=Path, metavar="DIR", help="instance cache root (default: training.cache_dir or ~/.cache)")
    p.add_argument("--train-sequences", type=_seq_list, metavar="XX,..", help="training sequences (default 00-05)")
    p.add_argument("--val-sequences", type=_seq_list, metavar="XX,..", help="validation sequences (default 06,07)")
    p.add_argument("--frame-stride", type=int, metavar="N", help="cache every N-th frame (default: training.frame_stride)")
    p.add_argument("--max-frames", type=int, metavar="N", help="cache at most N frames per sequence (quick runs)")
    p.add_argument("--pairs-per-epoch", type=int, metavar="N", help="training pairs per epoch")
    p.add_argument("--val-pairs", type=int, metavar="N", help="validation pairs")
    p.add_argument("--export", type=Path, metavar="PATH", help="also copy the best weights to PATH")
    p.add_argument("--export-last", type=Path, metavar="PATH",
                   help="matcher: also write the last epoch's network to PATH (e.g. after --resume with the epochs done)")
    p.add_argument("--init-weights", type=Path, metavar="PT",
                   help="fine-tune from this weights file (fresh optimiser). matcher: a deepsgm.pt of the same "
                        "architecture as the config's matching stage; segmenter: network, input normalisation, "
                        "intensity reference")
    add_config_option(p)
    add_json_option(p)


def default_poses_dir() -> Path | None:
    env = os.environ.get(POSES_ENV)
    if env:
        return Path(env)
    import sgm_odometry

    cand = Path(sgm_odometry.__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "mdgat_kitti" / "KITTI" / "poses"
    return cand if cand.is_dir() else None


def _overridden(cfg, args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from sgm_odometry.config import config_from_dict

    over = {
        "train_sequences": args.train_sequences, "val_sequences": args.val_sequences,
        "frame_stride": args.frame_stride, "max_frames_per_sequence": args.max_frames,
        "pairs_per_epoch": args.pairs_per_epoch, "val_pairs": args.val_pairs,
    }
    over = {k: v for k, v in over.items() if v is not None}
    if not over:
        return cfg
    data = cfg.model_dump(mode="python")
    data["training"].update(over)
    return config_from_dict(data, "command line")


def run(args: argparse.Namespace) -> int:
    cfg = load_config_arg(args)
    if args.target == "segmenter":  # range-image segmenter (issue 8): sgm_odometry/cli/cmd_segment.py
        from sgm_odometry.cli.cmd_segment import run_train_segmenter
        from sgm_odometry.errors import SgmError

        if getattr(args, "export_last", None) is not None:
            raise SgmError("--export-last is for `train matcher`; the segmenter's run folder keeps its best epoch")

        return run_train_segmenter(args, cfg, args.poses_dir or default_poses_dir())
    import shutil
    import time

    from sgm_odometry.errors import DataError
    from sgm_odometry.matching.training import DataSpec, export_last_epoch, load_sequences, train_matcher

    cfg = _overridden(cfg, args)
    tc = cfg.training
    seed = tc.seed if args.seed is None else args.seed
    if args.data is not None:
        spec = DataSpec("kitti", root=args.data)
        data_desc = {"kind": "kitti", "root": str(args.data)}
    else:
        poses = args.poses_dir or default_poses_dir()
        if poses is None or not Path(poses).is_dir():
            raise DataError(f"no KITTI pose folder to simulate along ({poses}); pass --poses-dir DIR (poses/XX.txt) "
                            f"or set ${POSES_ENV}, or train on data with --data ROOT")
        spec = DataSpec("simulate", poses_dir=Path(poses))
        data_desc = {"kind": "simulate", "poses_dir": str(poses)}
    if args.cache is None and (note := stale_cache_note()):
        print(note)
    t0 = time.perf_counter()
    train = load_sequences(spec, tc.train_sequences, cfg, seed, args.cache)
    val = load_sequences(spec, tc.val_sequences, cfg, seed, args.cache)
    t_cache = time.perf_counter() - t0
    n_train, n_val = sum(len(s) for s in train), sum(len(s) for s in val)
    print(f"instances: {n_train} training frames ({','.join(tc.train_sequences)}), {n_val} validation frames "
          f"({','.join(tc.val_sequences)}) in {t_cache:.0f} s")
    data_desc.update({"train_sequences": tc.train_sequences, "val_sequences": tc.val_sequences,
                      "train_frames": n_train, "val_frames": n_val, "frame_stride": tc.frame_stride})

    def report(rec: dict) -> None:  # type: ignore[type-arg]
        print(f"epoch {rec['epoch']:3d}  loss {rec['train_loss']:.3f}  val loss {rec['val_loss']:.3f}  "
              f"IP {rec['val_ip_pct']:.1f}%  IR {rec['val_ir_pct']:.1f}%  registered {rec['val_registered_pct']:.1f}%  "
              f"({rec['train_s'] + rec['val_s']:.0f} s)", flush=True)

    res = train_matcher(cfg, train, val, args.out, epochs=args.epochs, resume=args.resume, seed=seed,
                        max_minutes=args.max_minutes, extra_metadata={"data": data_desc}, on_epoch=report,
                        init_weights=args.init_weights)
    if args.export is not None and res.weights_path is not None:
        args.export.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(res.weights_path, args.export)
    if getattr(args, "export_last", None) is not None:
        export_last_epoch(cfg, res.checkpoint_path, args.export_last, extra={"data": data_desc})
        print(f"last epoch {res.epochs_done} -> {args.export_last}")
    b = res.best
    print(f"best epoch {res.best_epoch} of {res.epochs_done}: IP {b.get('val_ip_pct', float('nan')):.1f}%  "
          f"IR {b.get('val_ir_pct', float('nan')):.1f}%  registered {b.get('val_registered_pct', float('nan')):.1f}%  "
          f"-> {res.weights_path}" + (f" (copied to {args.export})" if args.export else "")
          + (" [stopped by the time budget]" if res.stopped_by_budget else ""))
    write_json(args.json, {
        "target": "matcher", "epochs_done": res.epochs_done, "best_epoch": res.best_epoch, "best": res.best,
        "train_seconds": res.train_seconds, "cache_seconds": t_cache, "stopped_by_budget": res.stopped_by_budget,
        "weights": str(res.weights_path) if res.weights_path else None, "checkpoint": str(res.checkpoint_path),
        "curves": str(res.curves_path) if res.curves_path else None, "exported": str(args.export) if args.export else None,
        "data": data_desc, "seed": seed, "init_weights": res.extra.get("init_weights"), "history": res.history,
    })
    return 0
