"""Segmenter training on cached range images (``sgm-odometry train segmenter``).

Loss: class-weighted cross-entropy (weights ``1 / sqrt(frequency)`` of the labelled training pixels, normalised
to mean 1 over the classes present; class 0 = unlabelled is ignored) plus the Lovasz-softmax loss (Berman et
al. 2018, the convex surrogate of the per-class Jaccard index), as SalsaNext does. Crops are augmented (see
:mod:`sgm_odometry.segmentation.dataset`). The learning rate follows a cosine schedule over the larger of the
epoch progress and the time-budget progress, so a budget-limited run still anneals. ``rare_class_crops``: that share
of the crops is centred on a class drawn with probability ~ 1 / sqrt(pixel frequency) among the instance classes,
in a frame that holds it (rare-class sampling, as DAFormer's RCS), so other-vehicle, poles and signs are seen often.
``paste_crops``: that share of the crops gets 1..``paste_max_objects`` objects of ``paste_classes`` (drawn the same
way) pasted in from other training frames at random azimuths (:func:`~sgm_odometry.segmentation.dataset.paste_object`),
so a rare class is seen in new places, beside other objects and partly hidden.

Writes into ``out_dir``: ``checkpoint.pt`` (every epoch; resume continues from it), ``segmenter.pt`` (best
epoch by validation mIoU over the instance classes, loadable by :func:`~sgm_odometry.segmentation.segmenter.load_weights`),
``history.json`` and ``curves.png``.

Intensity normalisation (``intensity_normalisation`` quantile or quantile_running): 101 reference quantiles of
the intensity of the valid pixels of up to 64 random training frames are computed once (or taken from
``init_weights``), every training crop and validation image is histogram-matched onto them before augmentation
(:mod:`~sgm_odometry.segmentation.intensity`; quantile_running: through the mean quantile function of up to 32
evenly spread frames of its sequence, as inference does through its running estimate), and the reference and
mode are stored in the weights file so inference does the same.
``init_weights`` fine-tunes from a weights file (its network, input normalisation and reference; fresh optimiser);
a ``spec`` that differs from the file's grows the network first (:func:`~sgm_odometry.segmentation.model.grow_from`:
added residual blocks start as the identity, the stem stride may change).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray

from sgm_odometry.errors import ConfigError, ModelError
from sgm_odometry.labelmap import semantic_kitti
from sgm_odometry.segmentation.dataset import (
    N_TRAIN_CLASSES,
    AugmentSettings,
    CachedSequence,
    RareClassIndex,
    augment,
    paste_object,
    pixel_counts,
    rare_class_index,
)
from sgm_odometry.segmentation.intensity import MODES, normalise_image_intensity, reference_quantiles, sequence_quantiles
from sgm_odometry.segmentation.model import RangeSegNet, SegNetSpec, grow_from
from sgm_odometry.segmentation.projection import ProjectionParams
from sgm_odometry.segmentation.segmenter import (
    load_weights,
    network_input,
    resolve_precision,
    save_weights,
    weights_intensity_reference,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainSettings:
    """Optimisation settings of :func:`train_segmenter`."""

    epochs: int = 30
    steps_per_epoch: int = 150
    batch_size: int = 8
    lr: float = 3e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    lovasz_weight: float = 1.0
    lovasz_pixels: int = 16384
    max_minutes: float = 0.0
    threads: int = 1
    seed: int = 0
    rare_class_crops: float = 0.0
    paste_crops: float = 0.0
    paste_max_objects: int = 3
    paste_classes: tuple[str, ...] = ()
    #: arithmetic of the forward and backward passes: float32, or bfloat16 autocast (float32 weights and
    #: optimiser; ~2x faster on CPUs with Intel AMX); the config's ``auto`` is resolved before (train_from_config)
    precision: str = "float32"
    augment: AugmentSettings = field(default_factory=AugmentSettings)


@dataclass
class TrainResult:
    epochs_done: int
    best_epoch: int
    best: dict[str, Any]
    history: list[dict[str, Any]]
    weights_path: Path | None
    checkpoint_path: Path
    curves_path: Path | None
    train_seconds: float
    stopped_by_budget: bool


def instance_class_ids(class_names: Sequence[str]) -> list[int]:
    """Train ids of the named SemanticKITTI train classes (the configured instance classes)."""
    inv = {v: k for k, v in semantic_kitti().train_names.items()}
    return [inv[n] for n in class_names]


def class_weights(counts: NDArray[np.integer]) -> NDArray[np.float32]:
    """(20,) inverse-sqrt-frequency weights, 0 for class 0 and absent classes, mean 1 over the present ones."""
    c = np.asarray(counts, dtype=np.float64).copy()
    c[0] = 0
    w = np.zeros_like(c)
    present = c > 0
    freq = c[present] / c[present].sum()
    w[present] = 1.0 / np.sqrt(freq)
    w[present] /= w[present].mean()
    return w.astype(np.float32)


def _sample_images(seqs: Sequence[CachedSequence], rng: np.random.Generator, n_frames: int) -> NDArray[np.float32]:
    imgs = []
    for s in seqs:
        idx = rng.choice(len(s), size=min(len(s), max(1, n_frames // len(seqs))), replace=False)
        imgs.append(np.asarray(s.images[np.sort(idx)], dtype=np.float32))
    return np.concatenate(imgs)


def intensity_reference(seqs: Sequence[CachedSequence], rng: np.random.Generator, n_frames: int = 64) -> NDArray[np.float32]:
    """(101,) reference quantiles of the intensity over valid pixels of up to ``n_frames`` random frames."""
    a = _sample_images(seqs, rng, n_frames)
    return reference_quantiles(a[:, 4][a[:, 0] > 0])


def channel_stats(seqs: Sequence[CachedSequence], rng: np.random.Generator, n_frames: int = 64,
                  intensity_ref: NDArray[np.floating] | None = None) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """(mean, std) (5,) of the projected channels (intensities matched onto ``intensity_ref`` if given) over
    valid pixels of up to ``n_frames`` random frames."""
    a = normalise_image_intensity(_sample_images(seqs, rng, n_frames), intensity_ref)
    valid = a[:, 0] > 0
    vals = a.transpose(1, 0, 2, 3)[:, valid]
    std = vals.std(axis=1)
    return vals.mean(axis=1).astype(np.float32), np.maximum(std, 1e-3).astype(np.float32)


def lovasz_softmax(probs: torch.Tensor, labels: torch.Tensor, ignore: int = 0) -> torch.Tensor:
    """Lovasz-softmax loss averaged over the classes present in ``labels``.

    Args:
        probs: (P, C) class probabilities of P pixels.
        labels: (P,) int64 ground truth; pixels equal to ``ignore`` are left out.
    """
    keep = labels != ignore
    probs, labels = probs[keep], labels[keep]
    if labels.numel() == 0:
        return probs.sum() * 0.0
    classes = torch.unique(labels)  # (K,) present classes, sorted all at once along the pixels
    fg = (classes[:, None] == labels[None, :]).to(probs.dtype)  # (K, P)
    err = (fg - probs[:, classes].T).abs()
    err_sorted, perm = torch.sort(err, dim=1, descending=True)
    fg_sorted = torch.gather(fg, 1, perm)
    gts = fg_sorted.sum(1, keepdim=True)
    inter = gts - fg_sorted.cumsum(1)
    union = gts + (1.0 - fg_sorted).cumsum(1)
    jac = 1.0 - inter / union
    grad = torch.cat([jac[:, :1], jac[:, 1:] - jac[:, :-1]], dim=1)
    return (err_sorted * grad).sum(1).mean()


def confusion(pred: NDArray[np.integer], gt: NDArray[np.integer], n: int = N_TRAIN_CLASSES) -> NDArray[np.int64]:
    """(n, n) confusion matrix [gt, pred] over entries with gt > 0."""
    g = np.asarray(gt, dtype=np.int64).ravel()
    p = np.asarray(pred, dtype=np.int64).ravel()
    k = g > 0
    return np.bincount(g[k] * n + p[k], minlength=n * n).reshape(n, n)


def confusion_by_range(pred: NDArray[np.integer], gt: NDArray[np.integer], range_m: NDArray[np.floating],
                       edges_m: Sequence[float], n: int = N_TRAIN_CLASSES) -> NDArray[np.int64]:
    """(B, n, n) confusion matrices [bin, gt, pred] of the points whose range [m] lies in each of the B =
    len(edges_m) - 1 bins [edges_m[b], edges_m[b + 1]); entries with gt > 0 and a range outside the edges are left out."""
    g = np.asarray(gt, dtype=np.int64).ravel()
    p = np.asarray(pred, dtype=np.int64).ravel()
    e = np.asarray(edges_m, dtype=np.float64)
    b = np.searchsorted(e, np.asarray(range_m, dtype=np.float64).ravel(), side="right") - 1
    k = (g > 0) & (b >= 0) & (b < e.size - 1)
    nb = e.size - 1
    return np.bincount((b[k] * n + g[k]) * n + p[k], minlength=nb * n * n).reshape(nb, n, n)


def iou_from_confusion(cm: NDArray[np.integer]) -> NDArray[np.float64]:
    """(n,) per-class IoU, NaN for classes absent from both ground truth and predictions (and class 0)."""
    cm = np.asarray(cm, dtype=np.float64)
    tp = np.diag(cm)
    denom = cm.sum(0) + cm.sum(1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(denom > 0, tp / denom, np.nan)
    iou[0] = np.nan
    return iou


def miou(iou: NDArray[np.floating], class_ids: Sequence[int], gt_counts: NDArray[np.integer]) -> float:
    """Mean IoU over ``class_ids`` that occur in the ground truth (``gt_counts`` > 0)."""
    sel = [c for c in class_ids if gt_counts[c] > 0 and np.isfinite(iou[c])]
    return float(np.mean([iou[c] for c in sel])) if sel else float("nan")


def miou_interval(confusions: NDArray[np.integer], class_ids: Sequence[int], level: float = 0.95,
                  n_resamples: int = 1000, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of the mIoU over ``class_ids`` when the scans are resampled.

    Args:
        confusions: (S, n, n) one confusion matrix per scan (rows ground truth, columns prediction).
        class_ids: the classes averaged (those present in each resample's ground truth).
        level: coverage of the interval.
        n_resamples: bootstrap resamples (scans drawn with replacement, ``seed``).

    Returns:
        (low, high) mIoU; (nan, nan) without scans.
    """
    cms = np.asarray(confusions, dtype=np.float64)
    if cms.ndim != 3 or cms.shape[0] == 0:
        return float("nan"), float("nan")
    n = cms.shape[0]
    draws = np.random.default_rng(seed).multinomial(n, np.full(n, 1.0 / n), size=n_resamples)  # (R, S) counts
    resampled = np.tensordot(draws.astype(np.float64), cms, axes=(1, 0))  # (R, n, n)
    vals = np.array([miou(iou_from_confusion(c), class_ids, c.sum(1)) for c in resampled])
    a = (1.0 - level) / 2.0
    lo, hi = np.nanquantile(vals, [a, 1.0 - a])
    return float(lo), float(hi)


def _forward_batch(model: RangeSegNet, imgs: NDArray[np.float32], mean: NDArray[np.float32],
                   std: NDArray[np.float32], precision: str = "float32") -> torch.Tensor:
    """(B, n_classes, H, W) float32 logits of (B, 5, H, W) images; ``bfloat16``: the network runs under autocast."""
    x = network_input(imgs, imgs[:, 0] > 0, mean, std, model.spec.in_channels)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bfloat16"):
        out = model(torch.from_numpy(x).contiguous(memory_format=torch.channels_last))
    return out.float()


def validate(model: RangeSegNet, seqs: Sequence[CachedSequence], mean: NDArray[np.float32], std: NDArray[np.float32],
             weights: torch.Tensor, instance_ids: Sequence[int], batch_size: int = 4,
             intensity_ref: NDArray[np.floating] | None = None,
             intensity_sources: Sequence[NDArray[np.floating] | None] | None = None,
             precision: str = "float32") -> dict[str, Any]:
    """Pixel-level validation on full range images: loss, per-class IoU, mIoU (instance classes / all present);
    the network runs in ``precision`` (float32 or bfloat16 autocast)."""
    model.eval()
    cm = np.zeros((N_TRAIN_CLASSES, N_TRAIN_CLASSES), dtype=np.int64)
    loss_sum, n = 0.0, 0
    with torch.inference_mode():
        for j, s in enumerate(seqs):
            src = intensity_sources[j] if intensity_sources is not None else None
            for i in range(0, len(s), batch_size):
                imgs = normalise_image_intensity(np.asarray(s.images[i:i + batch_size], dtype=np.float32), intensity_ref,
                                                 source=src)
                labs = torch.from_numpy(np.asarray(s.labels[i:i + batch_size], dtype=np.int64))
                logits = _forward_batch(model, imgs, mean, std, precision)
                loss_sum += float(F.cross_entropy(logits, labs, weight=weights, ignore_index=0)) * imgs.shape[0]
                n += imgs.shape[0]
                logits[:, 0] = -float("inf")
                cm += confusion(logits.argmax(1).numpy(), labs.numpy())
    iou = iou_from_confusion(cm)
    gt_counts = cm.sum(1)
    names = semantic_kitti().train_names
    return {
        "val_loss": loss_sum / max(n, 1),
        "val_miou_instance": miou(iou, instance_ids, gt_counts),
        "val_miou_all": miou(iou, range(1, N_TRAIN_CLASSES), gt_counts),
        "val_iou": {names[c]: (None if not np.isfinite(iou[c]) else float(iou[c])) for c in range(1, N_TRAIN_CLASSES)},
        "val_pixel_acc": float(np.trace(cm) / max(cm.sum(), 1)),
    }


def _lr_factor(step: int, progress: float, warmup: int) -> float:
    w = min(1.0, (step + 1) / max(1, warmup))
    return w * (0.02 + 0.98 * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress))))


def plot_curves(history: list[dict[str, Any]], path: Path) -> Path:
    """Training/validation loss and validation mIoU per epoch as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [r["epoch"] for r in history]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].plot(ep, [r["train_loss"] for r in history], "o-", label="train (CE + Lovasz)")
    ax[0].plot(ep, [r["val_loss"] for r in history], "s-", label="validation (CE)")
    ax[0].set_xlabel("epoch")
    ax[0].set_ylabel("loss")
    ax[0].legend()
    ax[0].grid(alpha=0.3)
    ax[1].plot(ep, [r["val_miou_instance"] for r in history], "o-", label="mIoU, instance classes")
    ax[1].plot(ep, [r["val_miou_all"] for r in history], "s-", label="mIoU, all present classes")
    ax[1].set_xlabel("epoch")
    ax[1].set_ylabel("validation (pixels)")
    ax[1].set_ylim(0, 1)
    ax[1].legend()
    ax[1].grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _np_state(rng: np.random.Generator) -> str:
    return json.dumps(rng.bit_generator.state)


def _with_pasted_objects(seqs: Sequence[CachedSequence], sources: Sequence[NDArray[np.float32] | None], si: int, i: int,
                         index: RareClassIndex, max_objects: int, iref: NDArray[np.float32] | None,
                         rng: np.random.Generator) -> tuple[NDArray[np.float32], NDArray[np.int64], int | None]:
    """Frame ``i`` of ``seqs[si]`` with 1..``max_objects`` objects drawn from ``index`` pasted in: (5, H, W) image,
    (H, W) labels and the class of the last object in view (None if none is). The intensities of target and donors
    are matched image by image first (with ``iref``), so they agree and the crop needs no more matching."""
    image = np.array(normalise_image_intensity(np.asarray(seqs[si].images[i], np.float32), iref, source=sources[si]),
                     dtype=np.float32)
    label = np.array(seqs[si].labels[i], dtype=np.int64)
    shown: int | None = None
    for _ in range(int(rng.integers(1, max_objects + 1))):
        cls, sj, j = index.draw(rng)
        donor = normalise_image_intensity(np.asarray(seqs[sj].images[j], np.float32), iref, source=sources[sj])
        if paste_object(image, label, donor, seqs[sj].labels[j], cls, rng):
            shown = cls
    return image, label, shown


def train_segmenter(train: Sequence[CachedSequence], val: Sequence[CachedSequence], out_dir: Path | str,
                    projection: ProjectionParams, instance_classes: Sequence[str], spec: SegNetSpec | None = None,
                    settings: TrainSettings | None = None, resume: bool = False,
                    extra_metadata: dict[str, Any] | None = None,
                    on_epoch: Callable[[dict[str, Any]], None] | None = None,
                    intensity_normalisation: str = "none", init_weights: Path | str | None = None) -> TrainResult:
    """Train (or resume) a segmenter; see the module docstring for the files written."""
    st = settings or TrainSettings()
    if st.precision not in ("float32", "bfloat16"):
        raise ModelError(f"training precision {st.precision!r}: float32 or bfloat16 (resolve auto first)")
    if intensity_normalisation not in MODES:
        raise ModelError(f"intensity_normalisation {intensity_normalisation!r}: use one of {', '.join(MODES)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "checkpoint.pt"
    torch.manual_seed(st.seed)
    rng = np.random.default_rng(st.seed)
    if st.threads > 0:
        torch.set_num_threads(st.threads)
    counts = pixel_counts(train)
    weights_np = class_weights(counts)
    weights = torch.from_numpy(weights_np)
    instance_ids = instance_class_ids(instance_classes)
    history: list[dict[str, Any]] = []
    best: dict[str, Any] = {}
    best_epoch, epoch0, step, elapsed0 = -1, 0, 0, 0.0
    if resume and ckpt_path.is_file():
        try:
            ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        except Exception as err:
            raise ModelError(f"{ckpt_path}: cannot resume ({type(err).__name__}: {err}); delete it to start over") from None
        spec = SegNetSpec.from_dict(ck["spec"])
        mean, std = np.asarray(ck["mean"], np.float32), np.asarray(ck["std"], np.float32)
        model = RangeSegNet(spec)
        model.load_state_dict(ck["model"])
        opt = torch.optim.AdamW(model.parameters(), lr=st.lr, weight_decay=st.weight_decay)
        opt.load_state_dict(ck["opt"])
        rng.bit_generator.state = json.loads(ck["rng"])
        torch.set_rng_state(ck["torch_rng"])
        history, best, best_epoch = ck["history"], ck["best"], ck["best_epoch"]
        iref = None if ck.get("intensity_reference") is None else np.asarray(ck["intensity_reference"], np.float32)
        intensity_normalisation = ck.get("intensity_mode", "none" if iref is None else "quantile")
        epoch0, step, elapsed0 = ck["epoch"], ck["step"], ck["elapsed_s"]
        log.info("resumed from %s at epoch %d", ckpt_path, epoch0)
    elif init_weights is not None:
        model, meta = load_weights(init_weights)
        if spec is not None and spec != model.spec:  # a larger net from these weights (added blocks, stem stride)
            try:
                model = grow_from(model, spec)
            except ValueError as err:
                raise ModelError(f"{init_weights}: {err} (segmentation.training widths / blocks / stem_stride_w / row_curvature)") from None
            log.info("grew %s into %s", meta.get("spec"), spec.to_dict())
        spec = model.spec
        mean, std = np.asarray(meta["channel_mean"], np.float32), np.asarray(meta["channel_std"], np.float32)
        iref, _bins = weights_intensity_reference(meta, init_weights)
        if intensity_normalisation != "none" and iref is None:
            iref = intensity_reference(train, rng)
        elif intensity_normalisation == "none":
            iref = None
        model.train()
        opt = torch.optim.AdamW(model.parameters(), lr=st.lr, weight_decay=st.weight_decay)
        log.info("fine-tuning from %s", init_weights)
    else:
        spec = spec or SegNetSpec()
        iref = intensity_reference(train, rng) if intensity_normalisation != "none" else None
        mean, std = channel_stats(train, rng, intensity_ref=iref)
        model = RangeSegNet(spec)
        opt = torch.optim.AdamW(model.parameters(), lr=st.lr, weight_decay=st.weight_decay)
    model = model.to(memory_format=torch.channels_last)

    def _sources(seqs: Sequence[CachedSequence]) -> list[NDArray[np.float32] | None]:
        if iref is None or intensity_normalisation != "quantile_running":
            return [None] * len(seqs)
        return [sequence_quantiles(np.asarray(s.images[np.unique(np.linspace(0, len(s) - 1, min(len(s), 32)).round()
                                                                  .astype(np.int64))]), iref.size) for s in seqs]

    src_train, src_val = _sources(train), _sources(val)
    sizes = np.array([len(s) for s in train])
    if sizes.sum() == 0:
        raise ModelError("no training frames")
    seq_p = sizes / sizes.sum()
    rare = rare_class_index(train, instance_ids) if st.rare_class_crops > 0 else None
    paste = (rare_class_index(train, instance_class_ids(st.paste_classes))
             if st.paste_crops > 0 and st.paste_classes else None)
    t_start = time.perf_counter()
    budget_s = st.max_minutes * 60.0
    stopped = False
    weights_path: Path | None = out / "segmenter.pt" if (out / "segmenter.pt").is_file() else None
    curves: Path | None = None
    for epoch in range(epoch0 + 1, st.epochs + 1):
        model.train()
        t_ep = time.perf_counter()
        losses = []
        for _ in range(st.steps_per_epoch):
            elapsed = elapsed0 + time.perf_counter() - t_start
            if budget_s > 0 and elapsed > budget_s:
                stopped = True
                break
            progress = max((step + 1) / (st.epochs * st.steps_per_epoch), elapsed / budget_s if budget_s > 0 else 0.0)
            for g in opt.param_groups:
                g["lr"] = st.lr * _lr_factor(step, progress, st.warmup_steps)
            imgs, labs = [], []
            for _b in range(st.batch_size):
                centre: int | None = None
                if rare is not None and rng.random() < st.rare_class_crops:
                    centre, si, i = rare.draw(rng)
                else:
                    si = int(rng.choice(len(train), p=seq_p))
                    i = int(rng.integers(len(train[si])))
                s = train[si]
                if paste is not None and rng.random() < st.paste_crops:
                    image, label, pasted = _with_pasted_objects(train, src_train, si, i, paste, st.paste_max_objects,
                                                                iref, rng)
                    centre = pasted if centre is None else centre
                    im, lb = augment(image, label, rng, st.augment, None, None, centre_class=centre)  # matched already
                else:
                    im, lb = augment(s.images[i], s.labels[i], rng, st.augment, iref, src_train[si], centre_class=centre)
                imgs.append(im)
                labs.append(lb)
            x = np.stack(imgs)
            y = torch.from_numpy(np.stack(labs))
            logits = _forward_batch(model, x, mean, std, st.precision)
            loss = F.cross_entropy(logits, y, weight=weights, ignore_index=0)
            if st.lovasz_weight > 0:
                flat = y.reshape(-1)
                lab_idx = torch.nonzero(flat > 0).squeeze(1)
                if st.lovasz_pixels > 0 and lab_idx.numel() > st.lovasz_pixels:  # sorting every pixel is slow
                    lab_idx = lab_idx[torch.randperm(lab_idx.numel())[: st.lovasz_pixels]]
                # the softmax of the sampled pixels only (16 384 of the default batch's 262 144: ~30 ms less per step)
                probs = logits.permute(0, 2, 3, 1).reshape(-1, logits.shape[1])[lab_idx].softmax(1)
                loss = loss + st.lovasz_weight * lovasz_softmax(probs, flat[lab_idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
            step += 1
        if not losses:
            break
        t_train = time.perf_counter() - t_ep
        t_v = time.perf_counter()
        rec: dict[str, Any] = {"epoch": epoch, "steps": step, "train_loss": float(np.mean(losses)),
                               "lr": opt.param_groups[0]["lr"], "train_s": t_train}
        rec.update(validate(model, val, mean, std, weights, instance_ids, intensity_ref=iref, intensity_sources=src_val,
                            precision=st.precision))
        rec["val_s"] = time.perf_counter() - t_v
        rec["elapsed_s"] = elapsed0 + time.perf_counter() - t_start
        history.append(rec)
        score = rec["val_miou_instance"]
        if best_epoch < 0 or (np.isfinite(score) and score > best.get("val_miou_instance", -1.0)):
            best, best_epoch = dict(rec), epoch
            extra = dict(extra_metadata or {})
            extra.update({"epoch": epoch, "seed": st.seed, "val": {k: v for k, v in rec.items() if k.startswith("val_")},
                          "train_settings": {k: v for k, v in asdict(st).items() if k != "augment"},
                          "augment": asdict(st.augment), "class_weights": weights_np.tolist(),
                          "train_pixel_counts": counts.tolist(),
                          "intensity_normalisation": "none" if iref is None else intensity_normalisation,
                          "init_weights": None if init_weights is None else str(init_weights),
                          "summary": f"epoch {epoch}, val mIoU(instance) {score:.3f}"})
            weights_path = save_weights(out / "segmenter.pt", model, projection, mean, std, extra, intensity_reference=iref,
                                        intensity_mode=intensity_normalisation if iref is not None else "quantile")
        torch.save({"spec": spec.to_dict(), "mean": mean.tolist(), "std": std.tolist(), "model": model.state_dict(),
                    "opt": opt.state_dict(), "rng": _np_state(rng), "torch_rng": torch.get_rng_state(),
                    "history": history, "best": best, "best_epoch": best_epoch, "epoch": epoch, "step": step,
                    "elapsed_s": rec["elapsed_s"], "intensity_reference": None if iref is None else iref.tolist(),
                    "intensity_mode": intensity_normalisation},
                   ckpt_path)
        (out / "history.json").write_text(json.dumps(history, indent=1))
        curves = plot_curves(history, out / "curves.png")
        if on_epoch is not None:
            on_epoch(rec)
        if stopped:
            break
    return TrainResult(len(history), best_epoch, best, history, weights_path, ckpt_path, curves,
                       elapsed0 + time.perf_counter() - t_start, stopped)


def default_cache_root() -> Path:
    """``$XDG_CACHE_HOME/sgm-odometry/segmentation`` (default ``~/.cache/sgm-odometry/segmentation``)."""
    from sgm_odometry.cache_store import cache_home

    return cache_home() / "segmentation"


def train_from_config(config: Any, source: Any, out_dir: Path | str, *, resume: bool = False, epochs: int | None = None,
                      seed: int | None = None, max_minutes: float | None = None, cache_root: Path | None = None,
                      train_sequences: Sequence[str] | None = None, val_sequences: Sequence[str] | None = None,
                      max_frames: int | None = None, on_epoch: Callable[[dict[str, Any]], None] | None = None,
                      progress: Callable[[int], None] | None = None,
                      init_weights: Path | str | None = None) -> tuple[TrainResult, dict[str, Any]]:
    """Cache the range images named by ``config.segmentation.training`` (overridable) and train.

    Returns (result, data description). ``source`` is a :class:`~sgm_odometry.segmentation.dataset.DataSource`.
    """
    from sgm_odometry.segmentation.dataset import cache_sequences

    tc = config.segmentation.training
    seed = tc.seed if seed is None else int(seed)
    root = Path(cache_root) if cache_root is not None else (Path(tc.cache_dir) if tc.cache_dir else default_cache_root())
    mult = 8 * tc.stem_stride_w
    if tc.image_width % mult:
        raise ModelError(f"segmentation.training.image_width {tc.image_width} must be a multiple of {mult}")
    proj = ProjectionParams(width=tc.image_width)
    tseq = list(train_sequences or tc.train_sequences)
    vseq = list(val_sequences or tc.val_sequences)
    mf = max_frames if max_frames is not None else tc.max_frames_per_sequence
    t0 = time.perf_counter()
    world_seeds = [seed] if tc.train_world_seeds is None else [int(s) for s in tc.train_world_seeds]
    if source.kind != "simulate" and world_seeds != [seed]:
        raise ConfigError("segmentation.training.train_world_seeds applies to simulated data only; remove it for --data")
    train = [c for ws in world_seeds
             for c in cache_sequences(source, tseq, root, proj, ws, tc.frame_stride, mf, 0, config.simulation, progress)]
    val = cache_sequences(source, vseq, root, proj, seed, tc.val_frame_stride, mf, tc.val_frame_stride // 2,
                          config.simulation, progress)
    data = {"kind": source.kind, "poses_dir": str(source.poses_dir) if source.poses_dir else None,
            "root": str(source.root) if source.root else None, "train_sequences": tseq, "val_sequences": vseq,
            "train_world_seeds": world_seeds,
            "train_frames": int(sum(len(s) for s in train)), "val_frames": int(sum(len(s) for s in val)),
            "frame_stride": tc.frame_stride, "val_frame_stride": tc.val_frame_stride, "cache_seconds": time.perf_counter() - t0}
    spec = SegNetSpec(in_channels=7 if tc.row_curvature else 6, widths=tuple(tc.widths), blocks=tuple(tc.blocks),
                      stem_stride_w=tc.stem_stride_w)
    if len(spec.blocks) != len(spec.widths) - 1:
        raise ModelError("segmentation.training.blocks needs len(widths) - 1 entries")
    st = TrainSettings(epochs=epochs or tc.epochs, steps_per_epoch=tc.steps_per_epoch, batch_size=tc.batch_size, lr=tc.lr,
                       lovasz_weight=tc.lovasz_weight, threads=tc.threads, seed=seed, rare_class_crops=tc.rare_class_crops,
                       paste_crops=tc.paste_crops, paste_max_objects=tc.paste_max_objects,
                       paste_classes=tuple(tc.paste_classes), precision=resolve_precision(tc.precision),
                       max_minutes=tc.max_minutes if max_minutes is None else float(max_minutes),
                       augment=AugmentSettings(flip_y_prob=tc.flip_y_prob, max_dropout=tc.max_dropout,
                                               crop_width=tc.crop_width, intensity_scale=tc.intensity_scale,
                                               intensity_noise=tc.intensity_noise, range_noise_m=tc.range_noise_m, ring_bias_m=tc.ring_bias_m,
                                               ring_dropout=tc.ring_dropout, height_jitter_m=tc.height_jitter_m,
                                               pitch_jitter_deg=tc.pitch_jitter_deg, roll_jitter_deg=tc.roll_jitter_deg,
                                               intensity_dropout=tc.intensity_dropout,
                                               ring_intensity_gain=tc.ring_intensity_gain,
                                               intensity_field=tc.intensity_field))
    res = train_segmenter(train, val, out_dir, proj, list(config.semantics.classes), spec, st, resume=resume,
                          extra_metadata={"data": data}, on_epoch=on_epoch,
                          intensity_normalisation=config.segmentation.intensity_normalisation, init_weights=init_weights)
    return res, data
