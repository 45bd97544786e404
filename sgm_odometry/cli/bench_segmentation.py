"""``sgm-odometry bench segmentation``: the built-in segmenter's accuracy, speed and effect on the pipeline.

    sgm-odometry bench segmentation --json seg.json       # held-out sim 08-10, real frames, pipeline on sim 08 and 06 (revisit)
    sgm-odometry bench segmentation --loop-frames 0       # without the 1000-frame comparison with a revisit
    sgm-odometry bench segmentation --no-pipeline --frames-per-sequence 20

1. Held-out simulated scans (sequences 08-10 by default; the simulator follows the KITTI poses with world seed
   ``seed*1000+XX``, as training does): per-class IoU over points (after the kNN back-projection) against the
   simulator's labels, points labelled 0 (unlabelled, beyond 50 m) left out, as SemanticKITTI does.
   ``gt_objects``: distinct ground-truth objects (instance ids) per class that show at least 100 points in one
   of those scans; a class IoU that rests on a few objects is noise. ``miou_instance_95``: the 95 % percentile
   bootstrap interval of ``miou_instance`` when the scans are resampled (1000 resamples, seed 0); the same
   for the real frames.
2. The labelled real SemanticKITTI frames in ``../shared/data/real`` (seq 07 frames 0-3; seq 00 frames 0-2, 52,
   4501): the same IoU. The network never saw real data, so this measures the simulation gap.
3. Time per scan (projection + network + kNN + object vote), median wall time and thread CPU time (robust to other processes
   on a busy machine), with ``segmentation.inference_threads`` threads, and the wall time with 2 threads. The network
   runs in ``segmentation.inference_precision`` (``precision``), with the mirror image averaged where
   ``test_time_flip`` is on. Copies that differ in one setting are timed on the same scans in turn with it: in
   float32 when the network runs in bfloat16 (``ms_per_scan_median_2_threads_float32``), with one network pass
   when the mirror image is averaged (``ms_per_scan_median_2_threads_one_pass``).
4. The pipeline (``runner.run_sequence``) twice on the same simulated sequence, ground-truth vs predicted labels:
   t_err, r_err, ATE, loops accepted / false, revisits closed (``pipeline``: sim 08, 400 frames, no revisit), and
   again on a stretch that revisits (``pipeline_loops``: sim 06 along the KITTI-06 trajectory, 1000 frames:
   the route comes back to its start from frame 832 on; 06 is validation data for the segmenter and the matcher,
   never trained on).

The segmenter's intensity normalisation (``segmentation.intensity_normalisation``) starts a new running
estimate for every sequence (mode quantile_running); the real frames of one KITTI sequence share one.

mIoU is the mean over the classes present in the ground truth: ``miou_instance`` over the configured instance
classes (``semantics.classes``), ``miou_all`` over every present train class; ``absent_classes`` lists the rest.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from sgm_odometry.cli.common import add_config_option, add_json_option, load_config_arg, write_json

# the labelled real frames listed in ../shared/data/real/INDEX.md: (sequence, frame, scan file, label file)
_REAL_FRAMES: list[tuple[str, int, str, str]] = (
    [("07", i, f"segnet4d/demo_data/velodyne/{i:06d}.bin", f"segnet4d/demo_data/labels/{i:06d}.label") for i in range(4)]
    + [("00", i, f"patchworkpp/data/{i:06d}.bin", f"semkitti_visualizer/src/example/label/{i:06d}.label") for i in range(3)]
    + [("00", i, f"sglc/demo_data/positive/{i:06d}.bin", f"sglc/demo_data/positive/{i:06d}.label") for i in (52, 4501)]
)


# range bins [m] of the ``by_range`` figures (the last one is open)
RANGE_EDGES_M: tuple[float, ...] = (0.0, 10.0, 20.0, 30.0, math.inf)

# an object counts in ``gt_objects`` once it shows this many points in one scan
_OBJECT_POINTS = 100


def _objects(train_ids: Any, instance_ids: Any) -> list[tuple[int, int]]:
    """(train id, instance id) of the labelled objects with at least ``_OBJECT_POINTS`` points in one scan."""
    import numpy as np

    key, n_pts = np.unique(np.asarray(train_ids, dtype=np.int64) * 65536 + np.asarray(instance_ids, dtype=np.int64),
                           return_counts=True)
    key = key[(n_pts >= _OBJECT_POINTS) & (key % 65536 > 0) & (key // 65536 > 0)]
    return [(int(k) // 65536, int(k) % 65536) for k in key]


def _seqs(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


def default_real_dir() -> Path:
    import sgm_odometry

    return Path(sgm_odometry.__file__).resolve().parents[1] / ".." / "shared" / "data" / "real"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--weights", type=Path, default=None, metavar="PT", help="segmenter weights (default: config / shipped)")
    p.add_argument("--poses-dir", type=Path, default=None, metavar="DIR",
                   help="KITTI poses XX.txt to simulate along (default: ../shared/data/real/mdgat_kitti/KITTI/poses)")
    p.add_argument("--sequences", type=_seqs, default=["08", "09", "10"], metavar="XX,..", help="held-out simulated sequences")
    p.add_argument("--frames-per-sequence", type=int, default=12, metavar="N", help="scans per held-out sequence (evenly spread)")
    p.add_argument("--seed", type=int, default=None, metavar="S", help="world seed base (default: segmentation.training.seed)")
    p.add_argument("--real", type=Path, default=None, metavar="DIR", help="real data folder (default: ../shared/data/real)")
    p.add_argument("--pipeline-sequence", default="08", metavar="XX", help="simulated sequence of the pipeline comparison")
    p.add_argument("--pipeline-frames", type=int, default=400, metavar="N", help="frames of the pipeline comparison")
    p.add_argument("--no-pipeline", action="store_true", help="skip the pipeline comparisons (GT vs predicted labels)")
    p.add_argument("--loop-sequence", default="06", metavar="XX",
                   help="simulated sequence of the pipeline comparison with a revisit (default 06: back at the start from 832)")
    p.add_argument("--loop-frames", type=int, default=1000, metavar="N",
                   help="frames of the comparison with a revisit (0: skip it)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="run directories of the pipeline comparison")
    p.add_argument("--plots", type=Path, default=None, metavar="DIR",
                   help="write class_iou.png, miou_by_range.png and confusion_{sim,real}.png here (default: --out, if given)")
    add_config_option(p)
    add_json_option(p)


def _iou_report(cm: Any, instance_names: list[str]) -> dict[str, Any]:
    import numpy as np

    from sgm_odometry.labelmap import semantic_kitti
    from sgm_odometry.segmentation.training import instance_class_ids, iou_from_confusion, miou

    names = semantic_kitti().train_names
    iou = iou_from_confusion(cm)
    gt = cm.sum(1)
    present = [c for c in range(1, 20) if gt[c] > 0]
    inst = instance_class_ids(instance_names)
    return {
        "points": int(cm.sum()),
        "accuracy": float(np.trace(cm) / max(cm.sum(), 1)),
        "miou_instance": miou(iou, inst, gt),
        "miou_all": miou(iou, range(1, 20), gt),
        "iou": {names[c]: float(iou[c]) for c in present},
        "gt_points": {names[c]: int(gt[c]) for c in present},
        "absent_classes": [names[c] for c in range(1, 20) if gt[c] == 0],
        "instance_classes_absent": [n for n, c in zip(instance_names, inst) if gt[c] == 0],
    }


def _by_range(cms: Any, instance_ids: list[int]) -> list[dict[str, Any]]:
    """Per range bin of ``RANGE_EDGES_M``: labelled points, accuracy and mIoU over the instance classes present in
    that bin; ``cms`` (B, 20, 20)."""
    import numpy as np

    from sgm_odometry.segmentation.training import iou_from_confusion, miou

    rows = []
    for b, cm in enumerate(cms):
        n = int(cm.sum())
        rows.append({"range_m": [RANGE_EDGES_M[b], None if math.isinf(RANGE_EDGES_M[b + 1]) else RANGE_EDGES_M[b + 1]],
                     "points": n, "accuracy": float(np.trace(cm) / n) if n else None,
                     "miou_instance": miou(iou_from_confusion(cm), instance_ids, cm.sum(1)) if n else None})
    return rows


def _range_label(r: dict[str, Any]) -> str:
    lo, hi = r["range_m"]
    return f"{lo:g}+ m" if hi is None else f"{lo:g}-{hi:g} m"


def _print_iou(title: str, rep: dict[str, Any], instance_names: list[str]) -> None:
    lo, hi = rep.get("miou_instance_95", (float("nan"), float("nan")))
    ci = "" if math.isnan(lo) else f" (95 % bootstrap over scans {lo:.3f}-{hi:.3f})"
    print(f"\n{title}: {rep['points']} labelled points, accuracy {rep['accuracy']:.3f}, "
          f"mIoU instance classes {rep['miou_instance']:.3f}{ci}, mIoU all present {rep['miou_all']:.3f}")
    for name, v in rep["iou"].items():
        star = "*" if name in instance_names else " "
        n_obj = rep.get("gt_objects", {}).get(name)
        objs = f", {n_obj} objects" if n_obj else ""
        print(f"  {star} {name:<14} {v:6.3f}   ({rep['gt_points'][name]} pts{objs})")
    if rep["absent_classes"]:
        print(f"    absent from the ground truth: {', '.join(rep['absent_classes'])}")
    if rep.get("by_range"):
        print("    by range (mIoU instance classes, points): " + ", ".join(
            f"{_range_label(r)} {r['miou_instance']:.3f} ({r['points']})" for r in rep["by_range"] if r["points"]))


def run(args: argparse.Namespace) -> int:
    import time

    import numpy as np
    from tqdm import tqdm

    from sgm_odometry.cli.cmd_train import default_poses_dir
    from sgm_odometry.datasets.synthetic import SyntheticDataset
    from sgm_odometry.errors import DataError
    from sgm_odometry.io.pointcloud import read_bin, read_label
    from sgm_odometry.labelmap import semantic_kitti
    from sgm_odometry.segmentation.dataset import simulation_seed
    from sgm_odometry.segmentation.segmenter import make_segmenter
    from sgm_odometry.segmentation.training import confusion_by_range, instance_class_ids, miou_interval

    cfg = load_config_arg(args)
    seg = make_segmenter(cfg, weights_path=args.weights)
    lut = semantic_kitti().learning_lut
    inst_names = list(cfg.semantics.classes)
    seed = cfg.segmentation.training.seed if args.seed is None else args.seed
    poses_dir = args.poses_dir or default_poses_dir()
    if poses_dir is None or not Path(poses_dir).is_dir():
        raise DataError(f"no KITTI pose folder to simulate along ({poses_dir}); pass --poses-dir DIR (poses/XX.txt)")
    out: dict[str, Any] = {"weights": seg.metadata.get("extra", {}).get("summary", ""),
                           "threads": seg.threads, "seed": seed}

    def evaluate(points: Any, gt_raw: Any) -> tuple[Any, Any]:
        """(N,) predicted and (N,) GT train ids of a scan."""
        return seg.predict_train(points), lut[np.asarray(gt_raw, dtype=np.int64) & 0xFFFF]

    def by_range(points: Any, pred: Any, gt: Any) -> Any:
        """(B, 20, 20) confusions per range bin; the bins cover [0, inf), so their sum is the scan's confusion."""
        return confusion_by_range(pred, gt, np.linalg.norm(np.asarray(points)[:, :3], axis=1), RANGE_EDGES_M)

    # 1. held-out simulated scans
    cm = np.zeros((20, 20), dtype=np.int64)
    cm_range = np.zeros((len(RANGE_EDGES_M) - 1, 20, 20), dtype=np.int64)
    per_seq: dict[str, Any] = {}
    times: list[float] = []
    cpu_times: list[float] = []
    parts: dict[str, list[float]] = {"project": [], "intensity": [], "network": [], "knn": []}
    held_scans = []
    scan_cms: list[Any] = []  # one confusion per scan: the bootstrap interval
    objects: set[tuple[str, int, int]] = set()  # (sequence, train id, instance id): one object seen in many scans
    for seq in args.sequences:
        pf = Path(poses_dir) / f"{seq}.txt"
        if not pf.is_file():
            raise DataError(f"{pf}: pose file not found; pass --poses-dir or other --sequences")
        ds = SyntheticDataset(poses_file=pf, seed=simulation_seed(seed, seq), sequence=seq, config=cfg.simulation)
        n = len(ds)
        frames = np.linspace(3, n - 1, max(1, args.frames_per_sequence)).round().astype(int)
        cm_s = np.zeros_like(cm)
        seg.reset_intensity()
        for i in tqdm(frames, desc=f"held-out sim {seq}", unit="scan", disable=None):
            s = ds.scan(int(i))
            t0, c0 = time.perf_counter(), time.thread_time()
            pred, gt = evaluate(s.points, s.semantic_raw)
            times.append(time.perf_counter() - t0)
            cpu_times.append(time.thread_time() - c0)
            c_range = by_range(s.points, pred, gt)
            cm_range += c_range
            c = c_range.sum(0)
            for k, v in seg.last_timing_s.items():
                parts.setdefault(k, []).append(v)
            cm_s += c
            scan_cms.append(c)
            if s.instance_id is not None and s.semantic_raw is not None:
                objects.update((seq, c, i) for c, i in _objects(lut[np.asarray(s.semantic_raw, dtype=np.int64) & 0xFFFF],
                                                                s.instance_id))
            if len(held_scans) < 8:
                held_scans.append(s.points)
        cm += cm_s
        per_seq[seq] = {k: v for k, v in _iou_report(cm_s, inst_names).items() if k in ("miou_instance", "miou_all")}
        per_seq[seq]["frames"] = [int(f) for f in frames]
    names = semantic_kitti().train_names
    n_obj = np.bincount([c for _s, c, _i in objects], minlength=20)
    out["held_out_sim"] = _iou_report(cm, inst_names) | {"sequences": per_seq}
    out["held_out_sim"]["gt_objects"] = {names[c]: int(n_obj[c]) for c in range(1, 20) if n_obj[c]}
    inst_ids = instance_class_ids(inst_names)
    out["held_out_sim"]["miou_instance_95"] = list(miou_interval(np.stack(scan_cms), inst_ids))
    out["held_out_sim"]["by_range"] = _by_range(cm_range, inst_ids)
    _print_iou(f"held-out simulated scans ({','.join(args.sequences)}, {len(times)} scans)", out["held_out_sim"], inst_names)
    for seq, r in per_seq.items():
        print(f"    seq {seq}: mIoU instance {r['miou_instance']:.3f}, all {r['miou_all']:.3f}")

    # 2. real labelled frames
    real = (args.real or default_real_dir()).resolve()
    cm_r = None
    if (real / "INDEX.md").is_file():
        cm_r = np.zeros_like(cm)
        cm_r_range = np.zeros_like(cm_range)
        frames_used = []
        per_frame = []
        real_cms: list[Any] = []
        prev_seq = None
        for seq, fi, scan_rel, lab_rel in _REAL_FRAMES:
            bp, lp = real / scan_rel, real / lab_rel
            if not (bp.is_file() and lp.is_file()):
                continue
            if seq != prev_seq:
                seg.reset_intensity()
                prev_seq = seq
            pts = read_bin(bp)
            lab = read_label(lp, n_points=pts.shape[0])
            c_range = by_range(pts, *evaluate(pts, lab & 0xFFFF))
            cm_r_range += c_range
            c = c_range.sum(0)
            cm_r += c
            real_cms.append(c)
            frames_used.append(f"{seq}/{fi:06d}")
            per_frame.append({"frame": f"{seq}/{fi:06d}", "accuracy": float(np.trace(c) / max(c.sum(), 1))})
        out["real"] = _iou_report(cm_r, inst_names) | {"frames": frames_used, "per_frame": per_frame}
        if real_cms:
            out["real"]["miou_instance_95"] = list(miou_interval(np.stack(real_cms), inst_ids))
        out["real"]["by_range"] = _by_range(cm_r_range, inst_ids)
        _print_iou(f"real SemanticKITTI frames ({len(frames_used)}: {', '.join(frames_used)})", out["real"], inst_names)
    else:
        out["real"] = None
        print(f"\nreal frames: skipped ({real} not found)")

    # 3. speed
    out["ms_per_scan_median"] = float(np.median(times) * 1000)
    out["cpu_ms_per_scan_median"] = float(np.median(cpu_times) * 1000)  # this thread's CPU time: robust to a busy machine
    out["ms_per_scan_parts_median"] = {k: float(np.median(v) * 1000) for k, v in parts.items() if v}
    out["intensity_normalisation"] = (seg.intensity_mode if seg.intensity_reference is not None else "none")
    out["precision"] = seg.precision
    out["test_time_flip"] = seg.test_time_flip
    # 2 threads, in turn with copies that differ in one setting each (the same machine state): float32 when the
    # network runs in bfloat16, one network pass when the mirror image is averaged
    refs: dict[str, Any] = {}
    if seg.precision != "float32":
        refs["float32"] = _variant(cfg, args, inference_precision="float32", test_time_flip=seg.test_time_flip)
    if seg.test_time_flip:
        refs["one_pass"] = _variant(cfg, args, inference_precision=seg.precision, test_time_flip=False)
    old = seg.threads
    timed = {"": seg} | refs
    t2: dict[str, list[float]] = {k: [] for k in timed}
    for s_ in timed.values():
        s_.threads = 2
    for _rep in range(2):
        for pts in held_scans:
            for key, s_ in timed.items():
                t0 = time.perf_counter()
                s_.predict(pts)
                t2[key].append(time.perf_counter() - t0)
    seg.threads = old
    out["ms_per_scan_median_2_threads"] = float(np.median(t2[""]) * 1000)
    versus = []
    for key in refs:
        ms = out[f"ms_per_scan_median_2_threads_{key}"] = float(np.median(t2[key]) * 1000)
        versus.append(f"{key.replace('_', ' ')}: {ms:.1f} ms, {ms / out['ms_per_scan_median_2_threads']:.2f}x")
    versus_txt = f" ({'; '.join(versus)})" if versus else ""
    pm = out["ms_per_scan_parts_median"]
    flip_txt = ", mirror image averaged" if seg.test_time_flip else ""
    print(f"\ntime per scan (median of {len(times)}), network in {seg.precision}{flip_txt}: "
          f"{out['ms_per_scan_median']:.1f} ms wall "
          f"({out['cpu_ms_per_scan_median']:.1f} ms CPU of this thread) with {old} thread(s) "
          f"(projection {pm['project']:.1f}, intensity {pm.get('intensity', 0.0):.1f}, network {pm['network']:.1f}, "
          f"kNN {pm['knn']:.1f}, object vote {pm.get('vote', 0.0):.1f}); "
          f"{out['ms_per_scan_median_2_threads']:.1f} ms with 2 threads{versus_txt}")

    plots_dir = args.plots or args.out
    if plots_dir is not None:
        out["plots"] = [str(p) for p in _plots(Path(plots_dir), cm, cm_r, out, inst_names)]
        print(f"\nplots: {', '.join(out['plots'])}")

    # 4. pipeline with GT vs predicted labels
    if not args.no_pipeline:
        out["pipeline"] = _pipeline(args, cfg, seg, poses_dir, seed, args.pipeline_sequence, args.pipeline_frames, "")
        if args.loop_frames > 0:
            out["pipeline_loops"] = _pipeline(args, cfg, seg, poses_dir, seed, args.loop_sequence, args.loop_frames, "loops_")
    write_json(args.json, out)
    return 0


def _plots(out_dir: Path, cm_sim: Any, cm_real: Any, figs: dict[str, Any], instance_names: list[str]) -> list[Path]:
    """class_iou.png (held-out sim and real side by side), miou_by_range.png and one confusion matrix per
    evaluation."""
    from sgm_odometry.evaluation.plots import plot_by_range, plot_class_iou, plot_confusion
    from sgm_odometry.labelmap import semantic_kitti

    names = [semantic_kitti().train_names[c] for c in range(20)]
    runs = [("held-out sim", "sim", cm_sim, figs["held_out_sim"])]
    if cm_real is not None and figs.get("real"):
        runs.append(("real frames", "real", cm_real, figs["real"]))
    paths, ious, ranges = [], {}, {}
    for title, tag, cm, rep in runs:
        label = f"{title} (mIoU {rep['miou_instance']:.3f})"
        ious[label] = rep["iou"]
        ranges[title] = [r["miou_instance"] for r in rep["by_range"]]
        paths.append(plot_confusion(cm, names, out_dir / f"confusion_{tag}.png", f"{label}, rows: ground truth"))
    bins = [_range_label(r) for r in figs["held_out_sim"]["by_range"]]
    return [plot_class_iou(ious, out_dir / "class_iou.png", instance_names, order=names[1:]),
            plot_by_range(ranges, bins, out_dir / "miou_by_range.png", "mIoU over the instance classes")] + paths


def _variant(cfg: Any, args: argparse.Namespace, **segmentation: Any) -> Any:
    """The benchmarked segmenter with other ``segmentation`` settings (same weights)."""
    from sgm_odometry.segmentation.segmenter import make_segmenter

    return make_segmenter(cfg.model_copy(update={"segmentation": cfg.segmentation.model_copy(update=segmentation)}),
                          weights_path=args.weights)


def _pipeline(args: argparse.Namespace, cfg: Any, seg: Any, poses_dir: Path, seed: int, seq: str, n_frames: int,
              tag: str) -> dict[str, Any]:
    import tempfile

    from tqdm import tqdm

    from sgm_odometry.datasets.predicted import PredictedLabelsDataset
    from sgm_odometry.datasets.synthetic import SyntheticDataset
    from sgm_odometry.evaluation.slam import slam_figures
    from sgm_odometry.io.loops_csv import read_loops_csv
    from sgm_odometry.runner import run_sequence
    from sgm_odometry.segmentation.dataset import simulation_seed

    pf = Path(poses_dir) / f"{seq}.txt"
    base_out = args.out or Path(tempfile.mkdtemp(prefix="bench_segmentation_"))
    res: dict[str, Any] = {"sequence": seq, "frames": n_frames, "world_seed": simulation_seed(seed, seq)}
    for name in ("ground_truth", "predicted"):
        ds: Any = SyntheticDataset(poses_file=pf, frames=n_frames, seed=simulation_seed(seed, seq),
                                   sequence=seq, config=cfg.simulation)
        if name == "predicted":
            seg.reset_intensity()
            ds = PredictedLabelsDataset(ds, seg)
        with tqdm(total=len(ds), unit="scan", desc=f"pipeline {seq}, {name} labels", disable=None) as bar:
            s = run_sequence(ds, cfg, base_out / f"{tag}{name}", progress=lambda d, t, r: bar.update(1))
        loops = read_loops_csv(s.run_dir / "loops.csv")
        figs = slam_figures(ds.gt_poses_lidar(), ds.calib, s.frame_indices, s.odometry_poses_lidar,
                            s.optimised_poses_lidar, loops)
        figs = {k: v for k, v in figs.items() if k != "plots"}
        figs.update({"fallback_frames": s.fallback_frames, "per_frame_ms_median": s.per_frame_ms_median,
                     "run_dir": str(s.run_dir)})
        res[name] = figs
    g, p = res["ground_truth"], res["predicted"]
    res["t_err_ratio"] = (p["t_err_pct"] / g["t_err_pct"]) if g.get("t_err_pct") and p.get("t_err_pct") is not None else None
    print(f"\npipeline on simulated {seq}, {n_frames} frames:")
    print(f"  {'labels':<13} {'t_err %':>8} {'r_err/100m':>10} {'ATE m':>7} {'ATE odo m':>9} {'loops':>6} {'false':>6} "
          f"{'revisits closed':>15} {'fallback':>8}")
    for name in ("ground_truth", "predicted"):
        r = res[name]

        def f(v: Any, fmt: str) -> str:
            return "-".rjust(int(fmt.split(".")[0])) if v is None else format(v, fmt)

        print(f"  {name:<13} {f(r.get('t_err_pct'), '8.3f')} {f(r.get('r_err_deg_per_100m'), '10.3f')} "
              f"{f(r.get('ate_se3_m'), '7.3f')} {f(r.get('ate_se3_m_odometry'), '9.3f')} {r.get('loops_accepted', 0):>6} "
              f"{r.get('loops_false', 0):>6} {str(r.get('revisits_closed', 0)) + '/' + str(r.get('revisits', 0)):>15} "
              f"{r.get('fallback_frames', 0):>8}")
    if res["t_err_ratio"] is not None:
        print(f"  t_err predicted / GT labels: {res['t_err_ratio']:.2f} (target <= 1.2)")
    return res
