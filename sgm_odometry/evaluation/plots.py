"""Matplotlib plots for evaluation reports (Agg canvas, no pyplot state, no screen needed).

- trajectory top view (camera frame: x right, z forward -> the x-z plane), GT vs several estimates;
- devkit error vs segment length (t_err %, r_err deg/100 m) per method;
- error over time: ATE per frame (under the chosen alignment) and per-frame RPE translation;
- segmentation: per-class IoU of several evaluations side by side, a row-normalised confusion matrix, and mIoU
  per range bin.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sgm_odometry.errors import EvaluationError
from sgm_odometry.evaluation.evaluate import MethodEvaluation


def _figure(w: float, h: float, rows: int = 1, cols: int = 1):  # type: ignore[no-untyped-def]
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=110)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False)
    return fig, axes


def _save(fig, path: Path) -> Path:  # type: ignore[no-untyped-def]
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, bbox_inches="tight")
    except OSError as err:
        raise EvaluationError(f"{path}: cannot write plot ({err.strerror})") from None
    return path


def plot_trajectories(methods: list[MethodEvaluation], path: Path, sequence_index: int = 0) -> Path:
    """Top view (x-z) of GT and every method's estimate (aligned as each method's ``align``) for one sequence."""
    fig, ax = _figure(7, 7)
    a = ax[0, 0]
    s0 = methods[0].sequences[sequence_index]
    g = s0.pair.gt_poses[:, :3, 3]
    a.plot(g[:, 0], g[:, 2], "k-", lw=1.6, label="ground truth")
    a.plot(g[:1, 0], g[:1, 2], "ks", ms=7, label="start")
    for m in methods:
        s = m.sequences[sequence_index]
        e = s.ate[m.align].aligned(s.pair.est_poses)[:, :3, 3]
        a.plot(e[:, 0], e[:, 2], lw=1.0, label=f"{m.name} ({m.align})")
    a.set_xlabel("x [m]")
    a.set_ylabel("z [m]")
    a.set_aspect("equal", adjustable="datalim")
    a.grid(alpha=0.3)
    a.legend(loc="best", fontsize=8)
    a.set_title(f"Trajectory top view {s0.sequence}".strip())
    return _save(fig, path)


def plot_error_vs_length(methods: list[MethodEvaluation], path: Path) -> Path:
    """Devkit translation [%] and rotation [deg/100 m] error per segment length, one line per method."""
    fig, ax = _figure(10, 4, 1, 2)
    for m in methods:
        if m.kitti is None:
            continue
        L = np.array([r["length_m"] for r in m.kitti.per_length])
        t = np.array([r["t_err_pct"] for r in m.kitti.per_length], dtype=float)
        r = np.array([r["r_err_deg_per_100m"] for r in m.kitti.per_length], dtype=float)
        ax[0, 0].plot(L, t, "o-", label=m.name)
        ax[0, 1].plot(L, r, "o-", label=m.name)
    ax[0, 0].set_ylabel("translation error [%]")
    ax[0, 1].set_ylabel("rotation error [deg/100 m]")
    for a in ax[0]:
        a.set_xlabel("segment length [m]")
        a.set_ylim(bottom=0)
        a.grid(alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=8)
        else:  # no method has a devkit figure (every run shorter than 100 m)
            a.text(0.5, 0.5, "trajectory shorter than 100 m:\nno devkit segments", ha="center", va="center",
                   transform=a.transAxes)
    return _save(fig, path)


def plot_error_over_time(methods: list[MethodEvaluation], path: Path, sequence_index: int = 0) -> Path:
    """ATE per frame (method's alignment) and 1-frame RPE translation over time (or frame index)."""
    fig, ax = _figure(10, 6, 2, 1)
    xlabel = "frame"
    for m in methods:
        s = m.sequences[sequence_index]
        ts = s.pair.timestamps_s
        x = ts - ts[0] if ts is not None else s.pair.frame_indices.astype(float)
        xlabel = "time [s]" if ts is not None else "frame"
        ax[0, 0].plot(x, s.ate[m.align].errors_m, lw=0.9, label=f"{m.name} ({m.align})")
        ax[1, 0].plot(x[1:], s.rpe_1f.trans_m, lw=0.7, label=m.name)
    ax[0, 0].set_ylabel("ATE [m]")
    ax[1, 0].set_ylabel("RPE 1 frame [m]")
    for a in ax[:, 0]:
        a.set_xlabel(xlabel)
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    return _save(fig, path)


def write_plots(methods: list[MethodEvaluation], out_dir: Path) -> list[Path]:
    """All report plots into ``out_dir``; per sequence for the trajectory and time plots. Returns the paths."""
    paths = [plot_error_vs_length(methods, out_dir / "error_vs_length.png")]
    n = len(methods[0].sequences)
    for k in range(n):
        tag = methods[0].sequences[k].sequence or ("" if n == 1 else str(k))
        sfx = f"_{tag}" if tag else ""
        paths.append(plot_trajectories(methods, out_dir / f"trajectory{sfx}.png", k))
        paths.append(plot_error_over_time(methods, out_dir / f"error_over_time{sfx}.png", k))
    return paths


def plot_class_iou(evaluations: dict[str, dict[str, float]], path: Path, starred: list[str] | None = None,
                   order: list[str] | None = None) -> Path:
    """Grouped bars of per-class IoU, one group per class, one bar per evaluation (e.g. held-out sim, real).

    ``evaluations``: name -> {class name: IoU}; classes missing from an evaluation get no bar. Classes in
    ``starred`` (the mIoU's classes) are marked with a * in the axis labels. ``order``: the classes' order on the
    axis (default: as they first appear); classes not in it follow.
    """
    seen = list(dict.fromkeys(c for ious in evaluations.values() for c in ious))
    classes = [c for c in (order or []) if c in seen] + [c for c in seen if c not in (order or [])]
    if not classes:
        raise EvaluationError(f"{path}: no per-class IoU to plot")
    star = set(starred or [])
    fig, ax = _figure(max(6.0, 0.55 * len(classes) + 1.5), 4)
    a = ax[0, 0]
    width = 0.8 / max(1, len(evaluations))
    x = np.arange(len(classes))
    for k, (name, ious) in enumerate(evaluations.items()):
        v = np.array([ious.get(c, np.nan) for c in classes], dtype=float)
        a.bar(x + (k - (len(evaluations) - 1) / 2) * width, np.nan_to_num(v), width, label=name)
    a.set_xticks(x)
    a.set_xticklabels([f"{c} *" if c in star else c for c in classes], rotation=60, ha="right", fontsize=8)
    a.set_ylim(0, 1)
    a.set_ylabel("IoU")
    a.grid(axis="y", alpha=0.3)
    a.legend(fontsize=8)
    a.set_title("IoU per class (* in the mIoU)")
    return _save(fig, path)


def plot_confusion(confusion: np.ndarray, class_names: list[str], path: Path, title: str = "") -> Path:
    """Row-normalised confusion matrix (each ground-truth row sums to 1: recall on the diagonal).

    ``confusion``: (C, C) int counts, rows ground truth, columns prediction, index 0 (unlabelled) left out;
    ``class_names``: (C,) names. Only classes present in the ground truth or the predictions are shown.
    """
    cm = np.asarray(confusion, dtype=np.float64)
    if cm.ndim != 2 or cm.shape[0] != cm.shape[1] or cm.shape[0] != len(class_names):
        raise EvaluationError(f"{path}: confusion must be (C, C) with C = {len(class_names)} names, got {cm.shape}")
    keep = [c for c in range(1, cm.shape[0]) if cm[c].sum() > 0 or cm[1:, c].sum() > 0]
    if not keep:
        raise EvaluationError(f"{path}: the confusion matrix is empty")
    sub = cm[np.ix_(keep, keep)]
    rows = sub / np.maximum(sub.sum(axis=1, keepdims=True), 1.0)
    fig, ax = _figure(0.42 * len(keep) + 2.5, 0.42 * len(keep) + 1.5)
    a = ax[0, 0]
    im = a.imshow(rows, vmin=0.0, vmax=1.0, cmap="viridis")
    names = [class_names[c] for c in keep]
    a.set_xticks(range(len(keep)))
    a.set_xticklabels(names, rotation=60, ha="right", fontsize=7)
    a.set_yticks(range(len(keep)))
    a.set_yticklabels(names, fontsize=7)
    a.set_xlabel("predicted")
    a.set_ylabel("ground truth")
    for i in range(len(keep)):
        for j in range(len(keep)):
            if rows[i, j] >= 0.05:
                a.text(j, i, f"{rows[i, j]:.2f}", ha="center", va="center", fontsize=5,
                       color="black" if rows[i, j] > 0.6 else "white")
    fig.colorbar(im, ax=a, fraction=0.046, pad=0.04, label="share of the ground-truth class")
    a.set_title(title or "confusion (rows: ground truth)")
    return _save(fig, path)


def plot_by_range(series: dict[str, list[float | None]], bin_labels: list[str], path: Path,
                  ylabel: str = "mIoU") -> Path:
    """One line per evaluation of a figure per range bin (``series``: name -> (B,) values, None where a bin is
    empty); ``bin_labels`` (B,) name the bins on the x axis."""
    if not series or not bin_labels:
        raise EvaluationError(f"{path}: nothing to plot per range bin")
    fig, ax = _figure(6, 3.6)
    a = ax[0, 0]
    x = np.arange(len(bin_labels))
    for name, values in series.items():
        if len(values) != len(bin_labels):
            raise EvaluationError(f"{path}: {name} has {len(values)} values for {len(bin_labels)} range bins")
        a.plot(x, [np.nan if v is None else v for v in values], "o-", label=name)
    a.set_xticks(x)
    a.set_xticklabels(bin_labels)
    a.set_xlabel("range from the sensor")
    a.set_ylabel(ylabel)
    a.set_ylim(0, 1)
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    a.set_title(f"{ylabel} per range bin")
    return _save(fig, path)
