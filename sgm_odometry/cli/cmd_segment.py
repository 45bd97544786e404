"""``sgm-odometry segment``: label bare scans with the built-in range-image segmenter (issue 8).

    sgm-odometry segment --data ROOT --sequence 11 --out preds/11        # writes preds/11/NNNNNN.label
    sgm-odometry run --data ROOT --sequence 11 --labels-dir preds/11 --out runs/11

Labels are SemanticKITTI ``.label`` files (uint32: raw semantic id in the low 16 bits, instance id 0). The
segmenter is also what ``data.labels: predicted`` runs on the fly. ``sgm-odometry train segmenter`` is routed
to :func:`run_train_segmenter` here.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from sgm_odometry.cli.common import (
    add_config_option, add_json_option, load_config_arg, stale_cache_note, write_json,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=Path, required=True, metavar="ROOT", help="KITTI-layout root holding sequences/XX/velodyne")
    p.add_argument("--sequence", required=True, metavar="XX", help="sequence name, e.g. 11")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder for the NNNNNN.label files")
    p.add_argument("--weights", type=Path, default=None, metavar="PT",
                   help="segmenter weights (default: segmentation.weights_path, else the shipped weights)")
    p.add_argument("--frames", type=int, default=None, metavar="N", help="only the first N frames")
    p.add_argument("--overwrite", action="store_true", help="replace label files that exist (default: skip them)")
    add_config_option(p)
    add_json_option(p)


def run(args: argparse.Namespace) -> int:
    import time

    import numpy as np
    from tqdm import tqdm

    from sgm_odometry.datasets.kitti import KittiDataset
    from sgm_odometry.errors import DataError
    from sgm_odometry.io.pointcloud import write_label
    from sgm_odometry.segmentation.segmenter import make_segmenter

    cfg = load_config_arg(args)
    ds = KittiDataset(args.data, args.sequence, load_labels=False)
    seg = make_segmenter(cfg, weights_path=args.weights)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise DataError(f"{args.out}: cannot create the output folder ({err.strerror})") from None
    frames = ds.frame_indices if args.frames is None else ds.frame_indices[: max(0, args.frames)]
    times, written, skipped = [], 0, 0
    counts = np.zeros(1 << 16, dtype=np.int64)
    for i in tqdm(frames, unit="scan", desc=f"segment {args.sequence}", disable=None):
        path = args.out / f"{int(i):06d}.label"
        if path.exists() and not args.overwrite:
            skipped += 1
            continue
        scan = ds.scan(int(i))
        t0 = time.perf_counter()
        labels = seg.predict(scan.points)
        times.append(time.perf_counter() - t0)
        write_label(path, labels)
        counts += np.bincount(labels & 0xFFFF, minlength=1 << 16)
        written += 1
    med_ms = float(np.median(times) * 1000) if times else float("nan")
    print(f"wrote {written} label files to {args.out} ({skipped} existed, skipped); median {med_ms:.1f} ms per scan")
    from sgm_odometry.labelmap import semantic_kitti

    names = semantic_kitti().raw_names
    total = max(int(counts.sum()), 1)
    fractions = {names.get(int(k), str(k)): float(counts[k] / total) for k in np.flatnonzero(counts)}
    write_json(args.json, {"sequence": args.sequence, "out": str(args.out), "written": written, "skipped": skipped,
                           "median_ms_per_scan": med_ms, "weights": str(seg.metadata.get("extra", {}).get("summary", "")),
                           "class_fractions": fractions})
    return 0


def run_train_segmenter(args: argparse.Namespace, cfg: Any, poses_dir: Path | None) -> int:
    """``sgm-odometry train segmenter``: cache range images of simulated (or --data) sequences and train."""
    import shutil

    from sgm_odometry.config import config_from_dict
    from sgm_odometry.errors import DataError
    from sgm_odometry.segmentation.dataset import DataSource
    from sgm_odometry.segmentation.training import train_from_config

    if args.frame_stride is not None:
        data = cfg.model_dump(mode="python")
        data["segmentation"]["training"]["frame_stride"] = args.frame_stride
        cfg = config_from_dict(data, "command line")
    if args.data is not None:
        source = DataSource("kitti", root=args.data)
    else:
        if poses_dir is None or not Path(poses_dir).is_dir():
            raise DataError(f"no KITTI pose folder to simulate along ({poses_dir}); pass --poses-dir DIR (poses/XX.txt) "
                            "or train on labelled data with --data ROOT")
        source = DataSource("simulate", poses_dir=Path(poses_dir))

    def report(rec: dict) -> None:  # type: ignore[type-arg]
        print(f"epoch {rec['epoch']:3d}  loss {rec['train_loss']:.3f}  val loss {rec['val_loss']:.3f}  "
              f"val mIoU instance classes {rec['val_miou_instance']:.3f}  all present {rec['val_miou_all']:.3f}  "
              f"({rec['train_s'] + rec['val_s']:.0f} s, total {rec['elapsed_s'] / 60:.1f} min)", flush=True)

    if args.cache is None and (note := stale_cache_note()):
        print(note)
    res, data = train_from_config(cfg, source, args.out, resume=args.resume, epochs=args.epochs, seed=args.seed,
                                  max_minutes=args.max_minutes, cache_root=args.cache,
                                  train_sequences=args.train_sequences, val_sequences=args.val_sequences,
                                  max_frames=args.max_frames, on_epoch=report,
                                  init_weights=getattr(args, "init_weights", None))
    print(f"range images: {data['train_frames']} training frames ({','.join(data['train_sequences'])}), "
          f"{data['val_frames']} validation frames ({','.join(data['val_sequences'])})")
    if args.export is not None and res.weights_path is not None:
        args.export.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(res.weights_path, args.export)
    b = res.best
    print(f"best epoch {res.best_epoch} of {res.epochs_done}: val mIoU instance classes "
          f"{b.get('val_miou_instance', float('nan')):.3f} -> {res.weights_path}"
          + (f" (copied to {args.export})" if args.export else "") + (" [stopped by the time budget]" if res.stopped_by_budget else ""))
    write_json(args.json, {
        "target": "segmenter", "epochs_done": res.epochs_done, "best_epoch": res.best_epoch, "best": res.best,
        "train_seconds": res.train_seconds, "stopped_by_budget": res.stopped_by_budget,
        "weights": str(res.weights_path) if res.weights_path else None, "checkpoint": str(res.checkpoint_path),
        "curves": str(res.curves_path) if res.curves_path else None, "exported": str(args.export) if args.export else None,
        "data": data, "history": res.history,
    })
    return 0
