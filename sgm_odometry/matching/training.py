"""DeepSGM matcher training (paper §IV-A): instance cache, seeded pairs, Adam, checkpoints/resume, validation.

Data: per sequence, the instances of every ``frame_stride``-th frame (plus some next frames, for truly
consecutive pairs) are cached (:mod:`sgm_odometry.matching.pair_dataset`) from simulated sequences along KITTI
pose files (default; 00-05 train, 06-07 validation, 08-10 are left for testing) or from a KITTI-layout dataset
with labels and poses. Pairs are drawn by GT distance bins and augmented (yaw over the full circle, jitter,
instance dropout, centroid noise); GT correspondences plus dustbins are the targets of the paper's loss.

Each epoch: ``pairs_per_epoch`` fresh pairs from ``default_rng([seed, epoch])`` (so a resumed run sees the
same pairs as an uninterrupted one), Adam steps on batches, then validation on a fixed set of pairs from the
validation sequences (with ``training.ema_decay`` > 0: of the exponential moving average of the weights,
updated after every step, which smooths the epoch-to-epoch swings of the IP / IR balance): loss, IP / IR of
the hard matches at T (mutual, P > T; IP with beta = 1 m), the fraction of pairs registered by RANSAC on the
matches (RTE < 2 m, RRE < 5 deg), per distance group.

With ``training.distill_from`` (knowledge distillation, e.g. a narrower network from a wider trained one) the
loss mixes in the cross-entropy of the student's assignment rows and columns to the teacher's on the same
augmented pairs (:func:`~sgm_odometry.matching.loss.distillation_loss`), weight ``training.distill_weight``;
the teacher's architecture comes from its weights file.

Outputs in ``out_dir``: ``checkpoint.pt`` (last epoch: model, optimiser, scheduler, epoch, RNG states,
history), ``deepsgm.pt`` (best epoch, :func:`save_weights` format, loadable by :class:`DeepSGMMatcher`),
``history.json`` and ``curves.png``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sgm_odometry.config import Config, MatchingConfig
from sgm_odometry.datasets.synthetic import simulation_seed
from sgm_odometry.errors import DataError, ModelError
from sgm_odometry.matching.batching import collate_instances, collate_matches
from sgm_odometry.matching.loss import distillation_loss, matching_loss
from sgm_odometry.matching.matcher import architecture_hash, class_names_of, hard_matches, read_weights, save_weights
from sgm_odometry.matching.model import DeepSGM, ablation_name
from sgm_odometry.matching.pair_dataset import (
    AugmentSettings,
    CachedSequence,
    PairSampler,
    TrainingPair,
    build_sequence_cache,
    cache_key,
    default_cache_root,
    make_pairs,
    select_frames,
)

log = logging.getLogger(__name__)

CHECKPOINT_NAME = "checkpoint.pt"
WEIGHTS_NAME = "deepsgm.pt"
CHECKPOINT_FORMAT = "sgm-odometry/deepsgm-checkpoint"
#: validation distance groups [m]: near (consecutive-like) and far (the >= 10 m protocol)
FAR_PAIR_M = 10.0


# -- data sources ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class DataSpec:
    """Where the training frames come from.

    Attributes:
        kind: ``simulate`` (simulated sequences along KITTI pose files) or ``kitti`` (a KITTI-layout root).
        poses_dir: folder with ``XX.txt`` KITTI pose files (camera frame) to drive (``simulate``).
        root: dataset root holding ``sequences/XX/{velodyne,labels}`` and poses (``kitti``).
        labels_dir: optional labels folder for ``kitti`` (single-sequence use only).
    """

    kind: str
    poses_dir: Path | None = None
    root: Path | None = None
    labels_dir: Path | None = None


def _file_sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]



def open_source(spec: DataSpec, sequence: str, config: Config, seed: int) -> tuple[Any, dict[str, Any]]:
    """(dataset, source description for the cache key) of one sequence. Raises DataError."""
    if spec.kind == "simulate":
        from sgm_odometry.datasets.synthetic import SyntheticDataset, simulator_code_hash

        if spec.poses_dir is None:
            raise DataError("simulated training needs a folder of KITTI pose files (--poses-dir)")
        pf = Path(spec.poses_dir) / f"{sequence}.txt"
        if not pf.is_file():
            raise DataError(f"{pf}: pose file not found; pass --poses-dir with KITTI poses/XX.txt files")
        sseed = simulation_seed(seed, sequence)
        ds = SyntheticDataset(poses_file=pf, seed=sseed, sequence=sequence, config=config.simulation)
        desc = {"kind": "simulate", "poses_sha": _file_sha(pf), "seed": sseed,
                "simulation": config.simulation.model_dump(mode="json"), "simulator_code": simulator_code_hash()}
        return ds, desc
    if spec.kind == "kitti":
        from sgm_odometry.datasets.kitti import KittiDataset

        if spec.root is None:
            raise DataError("KITTI-layout training needs --data ROOT")
        ds = KittiDataset(spec.root, sequence, labels_dir=spec.labels_dir, require_labels=True)
        if ds.gt_poses_lidar() is None:
            raise DataError(f"{spec.root}: sequence {sequence} has no poses (poses/{sequence}.txt); training needs GT poses")
        desc = {"kind": "kitti", "root": str(Path(spec.root).resolve()), "sequence": sequence,
                "labels_dir": str(spec.labels_dir) if spec.labels_dir else None}
        return ds, desc
    raise DataError(f"unknown data kind {spec.kind!r} (simulate or kitti)")


def load_sequences(
    spec: DataSpec,
    sequences: Sequence[str],
    config: Config,
    seed: int,
    cache_root: Path | None = None,
    progress: bool | None = None,
) -> list[CachedSequence]:
    """Cache (or reuse) the instances of the selected frames of each sequence and load them."""
    tc = config.training
    root = Path(cache_root) if cache_root is not None else (Path(tc.cache_dir) if tc.cache_dir else default_cache_root())
    out = []
    for seq in sequences:
        ds, desc = open_source(spec, seq, config, seed)
        frames = select_frames(ds.frame_indices, tc.frame_stride, tc.consecutive_every, tc.max_frames_per_sequence)
        key = cache_key(desc, config.semantics)
        cdir = root / key / seq
        cdir.mkdir(parents=True, exist_ok=True)
        meta = cdir.parent / "source.json"
        if not meta.is_file():
            meta.write_text(json.dumps({"source": desc, "semantics": config.semantics.model_dump(mode="json")}, indent=1))
        out.append(build_sequence_cache(ds, frames, cdir, config.semantics, seq, progress))
        out[-1] = CachedSequence(seq, out[-1].frames)
    return out


# -- batches & metrics ------------------------------------------------------------------------------


def _batch(pairs: Sequence[TrainingPair], device: torch.device) -> tuple[Any, Any, Any]:
    bx = collate_instances([p.x for p in pairs], [p.graph_x for p in pairs], device=device)
    by = collate_instances([p.y for p in pairs], [p.graph_y for p in pairs], device=device)
    return bx, by, collate_matches([p.matches for p in pairs], bx, by)


@dataclass
class PairEval:
    """Validation outcome of one pair."""

    distance_m: float
    n_pred: int
    n_inlier: int
    n_gt: int
    n_gt_found: int
    registered: bool


def evaluate_pair(pair: TrainingPair, prob: np.ndarray, config: Config) -> PairEval:
    """Hard matches at T from the (M+1, N+1) assignment ``prob``; IP (beta), IR, RANSAC registration."""
    from sgm_odometry.evaluation.pairs import inlier_mask, pair_metrics
    from sgm_odometry.registration.coarse import register_instances

    mt = hard_matches(prob, config.matching.match_threshold)
    p = mt.pairs
    beta = config.semantics.gt_match_radius_m
    # inlier: Y's centroid mapped into X lies within beta of X's centroid (T_x_y maps y -> x)
    inl = inlier_mask(pair.y.centroids_m[p[:, 1]], pair.x.centroids_m[p[:, 0]], pair.T_x_y, beta) if len(p) else np.zeros(0, bool)
    gt = pair.matches.pairs
    if len(gt) and len(p):
        w = max(len(pair.x), len(pair.y)) + 1
        found = int(np.isin(gt[:, 0] * w + gt[:, 1], p[:, 0] * w + p[:, 1]).sum())
    else:
        found = 0
    registered = False
    if len(p) >= 3:
        res = register_instances(pair.x, pair.y, mt, config.registration.coarse)  # T_target(y)_source(x)
        if res.success:
            m = pair_metrics(np.linalg.inv(pair.T_x_y), res.T_target_source)
            registered = bool(np.asarray(m["success"]).reshape(-1)[0])
    return PairEval(pair.distance_m, len(p), int(inl.sum()), len(gt), found, registered)


def summarize(evals: Sequence[PairEval]) -> dict[str, float]:
    """Pooled IP / IR [%], F1, registered [%] over pairs, plus the per-pair mean IP."""
    n_pred = sum(e.n_pred for e in evals)
    n_gt = sum(e.n_gt for e in evals)
    ip = 100.0 * sum(e.n_inlier for e in evals) / n_pred if n_pred else float("nan")
    ir = 100.0 * sum(e.n_gt_found for e in evals) / n_gt if n_gt else float("nan")
    per = [e.n_inlier / e.n_pred for e in evals if e.n_pred]
    f1 = 2 * ip * ir / (ip + ir) if n_pred and n_gt and ip + ir > 0 else 0.0
    return {
        "ip_pct": ip, "ir_pct": ir, "f1_pct": f1,
        "ip_pair_mean_pct": 100.0 * float(np.mean(per)) if per else float("nan"),
        "registered_pct": 100.0 * float(np.mean([e.registered for e in evals])) if evals else float("nan"),
        "matches_per_pair": n_pred / len(evals) if evals else float("nan"),
        "pairs": float(len(evals)),
    }


@torch.no_grad()
def validate(model: DeepSGM, pairs: Sequence[TrainingPair], config: Config, batch_size: int,
             device: torch.device) -> dict[str, float]:
    """Validation loss and match/registration metrics (all, near < 10 m, far >= 10 m). Model left in eval."""
    model.eval()
    losses, evals = [], []
    for s in range(0, len(pairs), batch_size):
        chunk = pairs[s : s + batch_size]
        bx, by, tg = _batch(chunk, device)
        lp = model(bx, by, fast_sinkhorn=True)
        losses.append(float(matching_loss(lp, tg)) * len(chunk))
        big_m, big_n = bx.max_instances, by.max_instances
        prob_all = torch.exp(lp).double().cpu().numpy()
        for b, pr in enumerate(chunk):
            m, n = len(pr.x), len(pr.y)
            rows = np.r_[np.arange(m), big_m]
            cols = np.r_[np.arange(n), big_n]
            evals.append(evaluate_pair(pr, prob_all[b][np.ix_(rows, cols)], config))
    out = {"val_loss": sum(losses) / max(len(pairs), 1)}
    for name, sel in (("", evals), ("near_", [e for e in evals if e.distance_m < FAR_PAIR_M]),
                      ("far_", [e for e in evals if e.distance_m >= FAR_PAIR_M])):
        for k, v in summarize(sel).items():
            out[f"val_{name}{k}"] = v
    return out


# -- checkpoints ------------------------------------------------------------------------------------


def _np_state(rng: np.random.Generator) -> str:
    return json.dumps(rng.bit_generator.state)


def save_checkpoint(path: Path, model: DeepSGM, opt: torch.optim.Optimizer, sched: Any, epoch: int,
                    history: list[dict[str, float]], best: dict[str, Any], class_names: tuple[str, ...],
                    rng: np.random.Generator, train_seconds: float, init: dict[str, Any] | None = None,
                    ema: torch.optim.swa_utils.AveragedModel | None = None) -> None:
    """Write the training state after ``epoch`` (1-based count of finished epochs) atomically.

    ``init`` describes the weights the run started from (:func:`init_from_weights`; None: random init);
    ``ema`` the moving average of the weights (``training.ema_decay``), stored under ``ema``."""
    blob = {
        "format": CHECKPOINT_FORMAT,
        "epoch": int(epoch),
        "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "optimizer": opt.state_dict(),
        "scheduler": sched.state_dict(),
        "history_json": json.dumps(history),
        "best_json": json.dumps(best),
        "architecture_hash": architecture_hash(model.cfg, class_names),
        "numpy_rng_json": _np_state(rng),
        "torch_rng": torch.get_rng_state(),
        "train_seconds": float(train_seconds),
        "init_json": json.dumps(init),
    }
    if ema is not None:
        blob["ema"] = {k: v.detach().cpu() for k, v in ema.state_dict().items()}
    tmp = path.with_suffix(".tmp")
    torch.save(blob, tmp)
    tmp.replace(path)


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`. Raises ModelError."""
    if not path.is_file():
        raise ModelError(f"{path}: no checkpoint to resume; run without --resume first")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds for a damaged file
        raise ModelError(f"{path}: unreadable checkpoint ({type(err).__name__}); delete it and train from scratch") from None
    if not isinstance(blob, dict) or blob.get("format") != CHECKPOINT_FORMAT:
        raise ModelError(f"{path}: not a DeepSGM training checkpoint")
    return blob


# -- training ---------------------------------------------------------------------------------------


def init_from_weights(model: DeepSGM, path: Path | str, class_names: tuple[str, ...]) -> dict[str, Any]:
    """Load the network weights of a :func:`save_weights` file into ``model`` (fine-tuning start point).

    Only the network is taken: the optimiser, scheduler and epoch count start fresh. Returns a description
    (path, sha256 prefix, architecture hash, the source's epoch/seed) for the checkpoint and the exported
    weights. Raises ModelError: file unreadable or architecture (matching config / class list) differs.
    """
    path = Path(path)
    meta, state = read_weights(path)
    want = architecture_hash(model.cfg, class_names)
    if meta.get("architecture_hash") != want:
        raise ModelError(f"{path}: weights architecture {meta.get('architecture_hash')} differs from the config's "
                         f"matching stage ({want}); pass the matching config those weights were trained with")
    try:
        model.load_state_dict(state)
    except RuntimeError as err:
        first = (str(err).strip().splitlines() or [""])[0][:200]
        raise ModelError(f"{path}: weights do not fit the network ({first}); re-export them") from None
    src = meta.get("extra", {}) if isinstance(meta.get("extra"), dict) else {}
    return {"path": str(path), "sha256": _file_sha(path), "architecture_hash": want, "source_epoch": src.get("epoch"),
            "source_seed": src.get("seed"), "optimizer": "fresh (Adam state, learning-rate schedule and epochs restart)"}


def load_teacher(path: Path | str, class_names: tuple[str, ...], device: torch.device | str = "cpu") -> DeepSGM:
    """The network of a weights file in eval mode, built from the architecture stored in the file (any width),
    for knowledge distillation. Raises ModelError: unreadable file, other class list, unusable architecture."""
    from pydantic import ValidationError

    from sgm_odometry.matching.matcher import _LATER_KEYS

    path = Path(path)
    meta, state = read_weights(path, device)
    if tuple(meta.get("class_names", ())) != tuple(class_names):
        raise ModelError(f"{path}: teacher was trained for classes {meta.get('class_names')}, config semantics.classes is {list(class_names)}")
    arch = dict(meta.get("architecture", {}))
    for key, (legacy, _) in _LATER_KEYS.items():  # files from before a key existed have its legacy value
        arch.setdefault(key, legacy)
    try:
        cfg = MatchingConfig(**arch)
        teacher = DeepSGM(cfg, len(class_names)).to(device)
        teacher.load_state_dict(state)
    except (ValidationError, RuntimeError, TypeError) as err:
        first = (str(err).strip().splitlines() or [""])[0][:200]
        raise ModelError(f"{path}: cannot build the teacher network from the file's architecture ({first})") from None
    for prm in teacher.parameters():
        prm.requires_grad_(False)
    return teacher.eval()


def export_last_epoch(config: Config, checkpoint_path: Path | str, out_path: Path | str,
                      extra: dict[str, Any] | None = None) -> Path:
    """Write the network of a checkpoint's last epoch (its weight average with ``training.ema_decay``) as a
    weights file, with that epoch's validation metrics in the metadata (the run's ``deepsgm.pt`` holds the best
    epoch by ``training.select_metric`` instead). Raises ModelError: missing checkpoint or other architecture."""
    names = class_names_of(config)
    blob = load_checkpoint(Path(checkpoint_path))
    if blob["architecture_hash"] != architecture_hash(config.matching, names):
        raise ModelError(f"{checkpoint_path}: checkpoint architecture differs from the config's matching stage; "
                         "export with the config it was trained with")
    model = DeepSGM(config.matching, len(names))
    if "ema" in blob:
        avg = _make_ema(model, max(config.training.ema_decay, 1e-6))
        avg.load_state_dict(blob["ema"])
        model = avg.module
    else:
        model.load_state_dict(blob["model"])
    history = json.loads(blob["history_json"])
    last = history[-1] if history else {}
    meta = {"epoch": int(blob["epoch"]), "selection": "last epoch of the run", "train_seconds": float(blob["train_seconds"]),
            "validation": {k: v for k, v in last.items() if k.startswith("val_")},
            "training": config.training.model_dump(mode="json"), "init_weights": json.loads(blob.get("init_json", "null")),
            **(extra or {})}
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    return save_weights(model, out, names, extra=meta)


@dataclass
class TrainResult:
    """Outcome of :func:`train_matcher`.

    Attributes:
        epochs_done: finished epochs in total (including resumed ones).
        best_epoch: epoch (1-based) whose weights are in ``weights_path`` (0: none yet).
        best: validation metrics of the best epoch.
        history: one dict per epoch (train loss, lr, seconds, validation metrics).
        weights_path / checkpoint_path / curves_path: files written.
        train_seconds: wall time spent in training epochs (all runs together).
        stopped_by_budget: True when ``max_minutes`` ended the run before ``epochs``.
    """

    epochs_done: int
    best_epoch: int
    best: dict[str, float]
    history: list[dict[str, float]]
    weights_path: Path | None
    checkpoint_path: Path
    curves_path: Path | None
    train_seconds: float
    stopped_by_budget: bool = False
    extra: dict[str, Any] = field(default_factory=dict)


def _make_ema(model: DeepSGM, decay: float) -> torch.optim.swa_utils.AveragedModel:
    """Exponential moving average of ``model``'s parameters and buffers (BatchNorm statistics), ``decay`` per
    :meth:`update_parameters` call; starts at the model's current weights."""
    from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

    return AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(decay), use_buffers=True)


def _score(metrics: dict[str, float], select: str) -> float:
    if select == "val_loss":
        return -metrics["val_loss"]
    v = metrics.get("val_f1_pct", 0.0)
    return v if math.isfinite(v) else 0.0


def sample_epoch_pairs(sampler: PairSampler, sequences: Sequence[CachedSequence], rng: np.random.Generator, n: int,
                       aug: AugmentSettings, config: Config) -> list[TrainingPair]:
    """``n`` augmented pairs with at least ``training.min_gt_matches`` GT correspondences (resampling others)."""
    need = config.training.min_gt_matches
    out: list[TrainingPair] = []
    for _ in range(50):
        specs = sampler.sample(rng, max(n - len(out), 1) + (n - len(out)) // 4)
        got = make_pairs(sequences, specs, rng, aug, config.semantics.graph_knn, config.semantics.gt_match_radius_m)
        out.extend(p for p in got if len(p.matches) >= need and len(p.x) >= 3 and len(p.y) >= 3)
        if len(out) >= n:
            return out[:n]
    raise DataError(f"could not draw {n} pairs with >= {need} GT correspondences; lower training.min_gt_matches")


def size_buckets(pairs: Sequence[TrainingPair], batch_size: int, rng: np.random.Generator) -> list[list[TrainingPair]]:
    """Batches of pairs of similar size (sorted by the larger instance count, cut into ``batch_size`` chunks,
    chunk order shuffled): padding to the largest scene of a batch wastes less compute."""
    size = np.array([max(len(p.x), len(p.y)) for p in pairs])
    order = np.argsort(size + rng.uniform(0.0, 0.5, size.size), kind="stable")  # random among equal sizes
    chunks = [order[s : s + batch_size] for s in range(0, order.size, batch_size)]
    return [[pairs[int(i)] for i in chunks[int(c)]] for c in rng.permutation(len(chunks))]


def train_matcher(
    config: Config,
    train_sequences: Sequence[CachedSequence],
    val_sequences: Sequence[CachedSequence],
    out_dir: Path | str,
    epochs: int | None = None,
    resume: bool = False,
    seed: int | None = None,
    max_minutes: float | None = None,
    device: torch.device | str = "cpu",
    progress: bool | None = None,
    extra_metadata: dict[str, Any] | None = None,
    on_epoch: Callable[[dict[str, float]], None] | None = None,
    init_weights: Path | str | None = None,
) -> TrainResult:
    """Train DeepSGM on pairs of cached frames; see the module docstring for the schedule and outputs.

    Args:
        config: root config (``matching`` architecture, ``training`` schedule, ``semantics`` radius/kNN).
        train_sequences / val_sequences: cached sequences.
        out_dir: output folder (created).
        epochs: total epochs to reach (default ``training.epochs``); with ``resume`` training continues from the
            checkpoint's epoch up to this.
        resume: continue from ``out_dir/checkpoint.pt``.
        seed: overrides ``training.seed`` (pairs, augmentation, initialisation).
        max_minutes: overrides ``training.max_minutes`` (0: no limit); counts this run only.
        device: torch device.
        progress: tqdm bars (None: only on a terminal).
        extra_metadata: stored in the exported weights' ``extra`` (data description etc.).
        on_epoch: called with each epoch's record.
        init_weights: start from this weights file (:func:`init_from_weights`: same architecture hash, fresh
            optimiser) instead of a random init; ignored on ``resume`` (the checkpoint holds the network).

    Raises:
        ModelError: checkpoint missing / incompatible on resume. DataError: no usable pairs.
    """
    from tqdm import tqdm

    tc = config.training
    seed = tc.seed if seed is None else int(seed)
    epochs = tc.epochs if epochs is None else int(epochs)
    budget_s = 60.0 * (tc.max_minutes if max_minutes is None else float(max_minutes))
    dev = torch.device(device)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path, weights_path = out / CHECKPOINT_NAME, out / WEIGHTS_NAME
    names = class_names_of(config)
    threads_before = torch.get_num_threads()
    torch.set_num_threads(tc.threads)
    try:
        torch.manual_seed(seed)
        model = DeepSGM(config.matching, len(names)).to(dev)
        opt = torch.optim.Adam(model.parameters(), lr=tc.learning_rate, weight_decay=tc.weight_decay)
        sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=tc.lr_decay_per_epoch)
        ema = None  # built after the start weights are in place (init or resume)
        history: list[dict[str, float]] = []
        best: dict[str, Any] = {"epoch": 0, "score": -math.inf, "metrics": {}}
        start_epoch, train_seconds = 0, 0.0
        rng = np.random.default_rng([seed, 0])
        init: dict[str, Any] | None = None
        if init_weights is not None and not resume:
            init = init_from_weights(model, init_weights, names)
            log.info("initialised from %s (fresh optimiser)", init_weights)
        if resume:
            blob = load_checkpoint(ckpt_path)
            if blob["architecture_hash"] != architecture_hash(config.matching, names):
                raise ModelError(f"{ckpt_path}: checkpoint architecture differs from the config's matching stage; "
                                 "resume with the config it was trained with")
            model.load_state_dict(blob["model"])
            opt.load_state_dict(blob["optimizer"])
            sched.load_state_dict(blob["scheduler"])
            start_epoch = int(blob["epoch"])
            history = json.loads(blob["history_json"])
            best = json.loads(blob["best_json"])
            train_seconds = float(blob["train_seconds"])
            init = json.loads(blob.get("init_json", "null"))
            if init_weights is not None:
                log.info("resume: --init-weights ignored, the checkpoint holds the network")
            rng.bit_generator.state = json.loads(blob["numpy_rng_json"])
            torch.set_rng_state(blob["torch_rng"])
            log.info("resumed %s at epoch %d", ckpt_path, start_epoch)
        if tc.ema_decay > 0:
            ema = _make_ema(model, tc.ema_decay)
            if resume:
                if "ema" not in blob:
                    raise ModelError(f"{ckpt_path}: checkpoint has no weight average; resume with training.ema_decay 0 "
                                     "(the config it was trained with)")
                ema.load_state_dict(blob["ema"])
        elif resume and "ema" in blob:
            raise ModelError(f"{ckpt_path}: checkpoint was trained with a weight average; resume with its "
                             "training.ema_decay")
        teacher = load_teacher(tc.distill_from, names, dev) if tc.distill_from else None
        if teacher is not None:
            log.info("distilling from %s (weight %.2f)", tc.distill_from, tc.distill_weight)
        aug = AugmentSettings(**tc.augment.model_dump())
        sampler = PairSampler(train_sequences, tc.pair_bin_edges_m, tc.pair_bin_weights)
        val_sampler = PairSampler(val_sequences, tc.pair_bin_edges_m, tc.pair_bin_weights)
        vrng = np.random.default_rng([seed, 999_999])
        val_aug = AugmentSettings(max_yaw_deg=180.0, translation_jitter_m=0.0, z_jitter_m=0.0, max_dropout=0.0,
                                  max_centroid_noise_m=0.0)
        val_pairs = sample_epoch_pairs(val_sampler, val_sequences, vrng, tc.val_pairs, val_aug, config)
        log.info("training pairs: %d candidates; validation: %d pairs", len(sampler), len(val_pairs))
        run_start = time.monotonic()
        last_epoch_s = 0.0
        stopped = False
        for epoch in range(start_epoch, epochs):
            if budget_s > 0 and (time.monotonic() - run_start) + last_epoch_s > budget_s:
                stopped = True
                log.info("time budget %.0f min reached before epoch %d", budget_s / 60, epoch + 1)
                break
            t0 = time.monotonic()
            erng = np.random.default_rng([seed, epoch + 1])
            torch.manual_seed(seed * 100_003 + epoch + 1)
            pairs = sample_epoch_pairs(sampler, train_sequences, erng, tc.pairs_per_epoch, aug, config)
            model.train()
            losses = []
            batches = size_buckets(pairs, tc.batch_size, erng)
            bar = tqdm(batches, desc=f"epoch {epoch + 1}/{epochs}", unit="batch", leave=False,
                       disable=progress is False if progress is not None else None)
            for chunk in bar:
                bx, by, tg = _batch(chunk, dev)
                log_p = model(bx, by)
                loss = matching_loss(log_p, tg)
                if teacher is not None:
                    with torch.no_grad():
                        log_t = teacher(bx, by)
                    w = tc.distill_weight
                    loss = (1.0 - w) * loss + w * distillation_loss(log_p, log_t)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                if tc.grad_clip_norm > 0:
                    torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip_norm)
                opt.step()
                if ema is not None:
                    ema.update_parameters(model)
                losses.append(float(loss.detach()))
                bar.set_postfix(loss=f"{losses[-1]:.3f}")
            lr = opt.param_groups[0]["lr"]
            sched.step()
            t_train = time.monotonic() - t0
            evaluated = model if ema is None else ema.module  # what gets validated is what gets exported
            metrics = validate(evaluated, val_pairs, config, tc.batch_size, dev)
            rec = {"epoch": epoch + 1, "train_loss": float(np.mean(losses)), "lr": lr, "train_s": t_train,
                   "val_s": time.monotonic() - t0 - t_train, **metrics}
            last_epoch_s = time.monotonic() - t0
            train_seconds += last_epoch_s
            rec["cum_train_s"] = train_seconds
            history.append(rec)
            score = _score(metrics, tc.select_metric)
            if score > best["score"]:
                best = {"epoch": epoch + 1, "score": score, "metrics": metrics}
                meta = {
                    "epoch": epoch + 1, "seed": seed, "select_metric": tc.select_metric, "validation": metrics,
                    "train_seconds": train_seconds, "training": tc.model_dump(mode="json"),
                    "init_weights": init, **(extra_metadata or {}),
                }
                save_weights(evaluated, weights_path, names, extra=meta)
            save_checkpoint(ckpt_path, model, opt, sched, epoch + 1, history, best, names, rng, train_seconds, init, ema)
            write_history(out, history)
            plot_curves(history, out / "curves.png")
            log.info("epoch %d: train loss %.3f, val loss %.3f, IP %.1f%%, IR %.1f%%, registered %.1f%% (%.0f s)",
                     epoch + 1, rec["train_loss"], metrics["val_loss"], metrics["val_ip_pct"], metrics["val_ir_pct"],
                     metrics["val_registered_pct"], last_epoch_s)
            if on_epoch is not None:
                on_epoch(rec)
        curves = out / "curves.png" if history else None
        return TrainResult(
            epochs_done=len(history), best_epoch=int(best["epoch"]), best=dict(best["metrics"]), history=history,
            weights_path=weights_path if weights_path.is_file() else None, checkpoint_path=ckpt_path,
            curves_path=curves, train_seconds=train_seconds, stopped_by_budget=stopped,
            extra={"ablation": ablation_name(config.matching), "val_pairs": len(val_pairs), "train_candidates": len(sampler),
                   "init_weights": init},
        )
    finally:
        torch.set_num_threads(threads_before)


def write_history(out_dir: Path, history: list[dict[str, float]]) -> Path:
    """``history.json``: one record per epoch (NaN as null)."""
    def clean(v: Any) -> Any:
        return None if isinstance(v, float) and not math.isfinite(v) else v

    path = out_dir / "history.json"
    path.write_text(json.dumps([{k: clean(v) for k, v in r.items()} for r in history], indent=1) + "\n")
    return path


def plot_curves(history: list[dict[str, float]], path: Path) -> Path:
    """Loss (train / validation) and validation IP / IR / registered curves per epoch as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [r["epoch"] for r in history]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].plot(ep, [r["train_loss"] for r in history], "o-", label="train")
    ax[0].plot(ep, [r["val_loss"] for r in history], "s-", label="validation")
    ax[0].set_xlabel("epoch")
    ax[0].set_ylabel("loss (-mean log P)")
    ax[0].legend()
    ax[0].grid(alpha=0.3)
    for key, lab in (("val_ip_pct", "IP"), ("val_ir_pct", "IR"), ("val_registered_pct", "registered (RANSAC)"),
                     ("val_far_ir_pct", "IR >= 10 m")):
        ax[1].plot(ep, [r.get(key, float("nan")) for r in history], "o-", label=lab)
    ax[1].set_xlabel("epoch")
    ax[1].set_ylabel("validation [%]")
    ax[1].set_ylim(0, 100)
    ax[1].legend()
    ax[1].grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def weights_summary(path: Path | str) -> dict[str, Any]:
    """Metadata of a weights file (for model cards / CLI output)."""
    meta, _ = read_weights(path)
    return meta
