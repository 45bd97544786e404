"""Segmenter facade: weights file IO and per-scan inference (points -> SemanticKITTI raw labels).

Weights file (``.pt``, written by :func:`save_weights`): ``torch.save`` of ``{"metadata": {...}, "state_dict":
...}`` with metadata keys ``format`` (``sgm-odometry/segmenter-weights``), ``version``, ``spec`` (the
:class:`SegNetSpec`), ``projection`` (:class:`ProjectionParams`), ``channel_mean`` / ``channel_std`` (5 values
each, the input normalisation), ``intensity_normalisation`` (``{"mode": "quantile" | "quantile_running",
"reference": [101 floats], "bins": 1024}``: the mode the network was trained with and the training data's
intensity quantiles, see :mod:`~sgm_odometry.segmentation.intensity`; absent in older files, which means ``none``), ``torch_version`` and
``extra`` (free form: data, seed, epochs, metrics).
Loaded with ``torch.load(weights_only=True)``.

Labels come out as raw SemanticKITTI ids (``learning_map_inv`` of the predicted train class, e.g. 10 for
car), so downstream code maps them through the label map exactly like ground-truth ``.label`` files.
"""

from __future__ import annotations

import logging
import time
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from sgm_odometry.errors import ModelError
from sgm_odometry.labelmap import semantic_kitti
from sgm_odometry.segmentation.graph import InferenceGraph, resolve_graph
from sgm_odometry.segmentation.intensity import DEFAULT_BINS, MODES, RunningIntensityMatcher, match_intensities
from sgm_odometry.segmentation.model import RangeSegNet, SegNetSpec, fuse_batchnorm
from sgm_odometry.segmentation.postprocess import (
    KnnParams,
    ObjectVoteParams,
    SeeThroughParams,
    knn_labels,
    object_vote,
    see_through,
    vote_members,
)
from sgm_odometry.segmentation.projection import ProjectionParams, RangeImage, project, range_second_difference

log = logging.getLogger(__name__)

WEIGHTS_FORMAT = "sgm-odometry/segmenter-weights"
WEIGHTS_VERSION = 1
#: the shipped weights (package data); ``segmentation.weights_path`` overrides them
SHIPPED_WEIGHTS = Path(__file__).resolve().parent / "weights" / "segmenter.pt"


def train_to_raw_lut() -> NDArray[np.uint32]:
    """(20,) uint32 raw SemanticKITTI id of each train id (learning_map_inv; 0 -> 0 unlabelled)."""
    lm = semantic_kitti()
    out = np.zeros(len(lm.train_names), dtype=np.uint32)
    for t, name in lm.train_names.items():
        out[t] = 0 if t == 0 else lm.raw_id(name)
    return out


#: the row curvature channel: second difference of the range along a row, in units of this many metres
ROW_CURVATURE_SCALE_M = 0.05
#: ... clipped to +- this many units (20 cm)
ROW_CURVATURE_CLIP = 4.0


def row_curvature(range_m: NDArray[np.floating], mask: NDArray[np.bool_]) -> NDArray[np.float32]:
    """(..., H, W) range curvature along each row: ``r[c] - (r[c-1] + r[c+1]) / 2`` [m] over
    :data:`ROW_CURVATURE_SCALE_M`, clipped to +-:data:`ROW_CURVATURE_CLIP`; 0 where the pixel or a neighbour is
    empty and in the first and last column.

    The network sees centimetre relief through it (a flat wall or road reads ~0.1, a hedge ~1 with the real
    sensor's ~7 mm noise along a ring), which the range channel, normalised by ~10 m, hides.
    """
    d2, _ok = range_second_difference(range_m, mask, axis=-1)  # 0 where undefined
    return np.clip(d2 * np.float32(1.0 / ROW_CURVATURE_SCALE_M), -ROW_CURVATURE_CLIP, ROW_CURVATURE_CLIP)


def network_input(image: NDArray[np.floating], mask: NDArray[np.bool_], mean: NDArray[np.floating],
                  std: NDArray[np.floating], in_channels: int = 6) -> NDArray[np.float32]:
    """(..., in_channels, H, W) float32 network input from (..., 5, H, W) channels (range [m], x, y, z [m],
    intensity) and (..., H, W) validity mask: the 5 channels normalised by ``mean`` / ``std`` (0 where empty),
    the mask, and with ``in_channels`` 7 the :func:`row_curvature` of the range.
    """
    if in_channels not in (6, 7):
        raise ValueError(f"in_channels {in_channels}: 6 (channels + mask) or 7 (+ row curvature)")
    img = np.asarray(image, dtype=np.float32)
    mb = np.asarray(mask, dtype=bool)
    m = mb.astype(np.float32)[..., None, :, :]
    mean_ = np.asarray(mean, dtype=np.float32).reshape(5, 1, 1)
    std_ = np.asarray(std, dtype=np.float32).reshape(5, 1, 1)
    x = (img - mean_) / std_ * m
    parts = [x, m]
    if in_channels == 7:
        parts.append(row_curvature(img[..., 0, :, :], mb)[..., None, :, :])
    return np.concatenate(parts, axis=-3)


def mirrored_input(x: torch.Tensor, mean_y: float, std_y: float) -> torch.Tensor:
    """(B, C, H, W) network input of the scans mirrored about the x-z plane, from (B, C, H, W) :func:`network_input`.

    y -> -y mirrors the azimuth about the forward column, so the mirror image is the range image with its columns
    reversed (column c -> W - 1 - c) and its y channel negated: the training's flip augmentation
    (:func:`~sgm_odometry.segmentation.dataset.augment`). On the normalised input, channel 2 ``(y - mean_y) /
    std_y`` becomes ``(-y - mean_y) / std_y`` on valid pixels (the mask is channel 5); the row curvature is
    unchanged by the reversal. Undo the mirror on the network's output by reversing its columns.
    """
    xf = torch.flip(x, dims=(-1,))
    xf[:, 2] = -xf[:, 2] - (2.0 * mean_y / std_y) * xf[:, 5]
    return xf


#: the values of ``segmentation.inference_precision``
PRECISIONS: tuple[str, ...] = ("auto", "float32", "bfloat16")


def cpu_has_native_bfloat16() -> bool:
    """True where oneDNN runs bfloat16 convolutions on matrix units (Intel AMX): about twice float32's speed.

    Elsewhere bfloat16 is emulated or converted and no faster, so ``auto`` keeps float32 there.
    """
    try:
        return bool(torch.cpu._is_amx_tile_supported())  # private in torch 2.x; absent: assume no AMX
    except Exception:  # noqa: BLE001
        return False


def resolve_precision(requested: str) -> str:
    """``float32`` or ``bfloat16`` for a ``segmentation.inference_precision`` value (``auto`` asks the CPU)."""
    if requested not in PRECISIONS:
        raise ValueError(f"inference precision {requested!r}: {' | '.join(PRECISIONS)}")
    if requested == "auto":
        return "bfloat16" if cpu_has_native_bfloat16() else "float32"
    return requested


@contextmanager
def _torch_threads(n: int):  # type: ignore[no-untyped-def]
    old = torch.get_num_threads()
    if n > 0 and n != old:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if n > 0 and n != old:
            torch.set_num_threads(old)


def save_weights(path: Path | str, model: RangeSegNet, projection: ProjectionParams, channel_mean: NDArray[np.floating],
                 channel_std: NDArray[np.floating], extra: dict[str, Any] | None = None,
                 intensity_reference: NDArray[np.floating] | None = None, intensity_bins: int = DEFAULT_BINS,
                 intensity_mode: str = "quantile") -> Path:
    """Write a weights file loadable by :func:`load_weights`.

    ``intensity_reference`` (Q,) quantiles: the network was trained on intensities histogram-matched onto them
    (``intensity_mode`` quantile or quantile_running); None: raw intensities (mode ``none``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "format": WEIGHTS_FORMAT, "version": WEIGHTS_VERSION, "spec": model.spec.to_dict(),
        "projection": asdict(projection), "channel_mean": [float(v) for v in channel_mean],
        "channel_std": [float(v) for v in channel_std], "torch_version": str(torch.__version__), "extra": extra or {},
        "intensity_normalisation": ({"mode": "none"} if intensity_reference is None else
                                    {"mode": intensity_mode, "reference": [float(v) for v in intensity_reference],
                                     "bins": int(intensity_bins)}),
    }
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    torch.save({"metadata": meta, "state_dict": state}, path)
    return path


def load_weights(path: Path | str) -> tuple[RangeSegNet, dict[str, Any]]:
    """(model in eval mode, metadata) from a weights file; raises ModelError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{path}: segmenter weights not found; train them with `sgm-odometry train segmenter` "
                         "or set segmentation.weights_path")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
        meta = blob["metadata"]
        if meta.get("format") != WEIGHTS_FORMAT:
            raise ModelError(f"{path}: not a segmenter weights file (format {meta.get('format')!r})")
        if int(meta.get("version", -1)) != WEIGHTS_VERSION:
            raise ModelError(f"{path}: weights version {meta.get('version')} is not {WEIGHTS_VERSION}; retrain")
        model = RangeSegNet(SegNetSpec.from_dict(meta["spec"]))
        model.load_state_dict(blob["state_dict"])
    except ModelError:
        raise
    except Exception as err:  # corrupt file, wrong keys, wrong shapes
        raise ModelError(f"{path}: cannot load segmenter weights ({type(err).__name__}: {err}); "
                         "use a file written by `sgm-odometry train segmenter`") from None
    model.eval()
    return model, meta


def weights_intensity_mode(meta: dict[str, Any]) -> str:
    """The intensity normalisation a weights file was trained with (``none`` for files without the key)."""
    return str((meta.get("intensity_normalisation") or {"mode": "none"}).get("mode", "none"))


def weights_intensity_reference(meta: dict[str, Any], path: Path | str = "weights") -> tuple[NDArray[np.float32] | None, int]:
    """(reference quantiles or None, histogram bins) of a weights file's metadata; a missing key means mode none."""
    norm = meta.get("intensity_normalisation") or {"mode": "none"}
    mode = norm.get("mode", "none")
    if mode not in MODES:
        raise ModelError(f"{path}: unknown intensity_normalisation mode {mode!r} ({' | '.join(MODES)}); retrain")
    if mode == "none":
        return None, DEFAULT_BINS
    ref = np.asarray(norm.get("reference", []), dtype=np.float32)
    if ref.ndim != 1 or ref.size < 2 or not np.all(np.diff(ref) >= 0):
        raise ModelError(f"{path}: intensity_normalisation.reference must be >= 2 non-decreasing quantiles; retrain")
    return ref, int(norm.get("bins", DEFAULT_BINS))


class Segmenter:
    """Range-image segmentation of one scan at a time.

    Args:
        model: the network (a BatchNorm-folded copy is used; ``model`` itself is left as it is).
        projection: range-image geometry the network was trained with.
        channel_mean, channel_std: (5,) input normalisation.
        knn: back-projection clean-up settings.
        threads: torch threads during inference (0: leave torch's setting).
        intensity_reference: (Q,) reference quantiles: each scan's intensity channel is histogram-matched onto
            them before the network; None: raw intensities.
        intensity_bins: histogram bins of that matching.
        intensity_mode: ``quantile`` (each scan's own distribution is matched) or ``quantile_running`` (a running
            estimate over the scans segmented so far; :meth:`reset_intensity` starts a new estimate).
        object_vote: after the kNN clean-up, points predicted as one of its classes vote per object
            (:func:`~sgm_odometry.segmentation.postprocess.object_vote`); None: no vote.
        see_through_fix: before the kNN clean-up, pixels seen through a fence take their best other class
            (:func:`~sgm_odometry.segmentation.postprocess.see_through`); None: no fix.
        precision: the network's arithmetic, ``float32``, ``bfloat16`` or ``auto`` (:func:`resolve_precision`);
            the chosen one is :attr:`precision`.
        test_time_flip: also run the network on the scan mirrored about the x-z plane (y -> -y, the training's
            flip augmentation) in the same batch and average the two logit images (:func:`mirrored_input`).
        graph: how the network runs, ``eager``, ``frozen``, ``fused`` or ``auto``
            (:func:`~sgm_odometry.segmentation.graph.resolve_graph`); the chosen one is :attr:`graph`.
    """

    def __init__(self, model: RangeSegNet, projection: ProjectionParams, channel_mean: NDArray[np.floating],
                 channel_std: NDArray[np.floating], knn: KnnParams | None = None, threads: int = 1,
                 intensity_reference: NDArray[np.floating] | None = None, intensity_bins: int = DEFAULT_BINS,
                 intensity_mode: str = "quantile", object_vote: ObjectVoteParams | None = None,
                 see_through_fix: SeeThroughParams | None = None, precision: str = "float32",
                 test_time_flip: bool = False, graph: str = "eager") -> None:
        self.precision = resolve_precision(precision)
        self.test_time_flip = bool(test_time_flip)
        self.graph = resolve_graph(graph, self.precision)
        self._dtype = torch.bfloat16 if self.precision == "bfloat16" else torch.float32
        self.model = fuse_batchnorm(model).to(dtype=self._dtype, memory_format=torch.channels_last)
        self._network = InferenceGraph(self.model, self.graph)
        self.projection = projection
        self.mean = np.asarray(channel_mean, dtype=np.float32)
        self.std = np.asarray(channel_std, dtype=np.float32)
        self.knn = knn or KnnParams()
        self.threads = int(threads)
        self.intensity_reference = (None if intensity_reference is None
                                    else np.asarray(intensity_reference, dtype=np.float32))
        self.intensity_bins = int(intensity_bins)
        if intensity_mode not in ("quantile", "quantile_running"):
            raise ValueError(f"intensity_mode {intensity_mode!r}: quantile or quantile_running")
        self.intensity_mode = intensity_mode
        self._running = (RunningIntensityMatcher(self.intensity_reference, bins=self.intensity_bins)
                         if self.intensity_reference is not None and intensity_mode == "quantile_running" else None)
        self.object_vote = object_vote if object_vote is not None and len(object_vote.classes) > 1 else None
        self.see_through_fix = see_through_fix if see_through_fix is not None and see_through_fix.classes else None
        self._raw_lut = train_to_raw_lut()
        self.metadata: dict[str, Any] = {}
        #: seconds of the last call per step: project, intensity, network, knn, vote
        self.last_timing_s: dict[str, float] = {}

    def pixel_logits(self, rimg: RangeImage) -> NDArray[np.float32]:
        """(n_classes, H, W) logits of a projected scan (with :attr:`test_time_flip`, the mean of the scan's and
        its mirror image's)."""
        x = torch.from_numpy(network_input(rimg.image, rimg.mask, self.mean, self.std, self.model.spec.in_channels)[None])
        with _torch_threads(self.threads), torch.no_grad():
            if self.test_time_flip:
                x = torch.cat([x, mirrored_input(x, float(self.mean[2]), float(self.std[2]))])
            out = self._network(x.to(self._dtype).contiguous(memory_format=torch.channels_last)).float()
            if self.test_time_flip:
                return ((out[0] + torch.flip(out[1], dims=(-1,))) * 0.5).numpy()
            return out[0].numpy()

    def predict_train(self, points: NDArray[np.floating]) -> NDArray[np.int64]:
        """(N,) SemanticKITTI train ids (1..19) of (N, 4) points (x, y, z [m], intensity; LiDAR frame)."""
        pts = np.asarray(points, dtype=np.float32)
        if pts.ndim != 2 or pts.shape[1] < 4:
            raise ValueError(f"points must be (N, 4), got {pts.shape}")
        t0 = time.perf_counter()
        rimg = project(pts, self.projection)
        t1 = time.perf_counter()
        if self._running is not None:
            rimg.image[4][rimg.mask] = self._running(rimg.image[4][rimg.mask])
        elif self.intensity_reference is not None:
            rimg.image[4][rimg.mask] = match_intensities(rimg.image[4][rimg.mask], self.intensity_reference,
                                                         self.intensity_bins)
        t1b = time.perf_counter()
        logits = self.pixel_logits(rimg)
        from sgm_odometry.segmentation._kernels import best_class

        lab_img = best_class(logits, 1)  # never 'unlabelled'
        if self.see_through_fix is not None:
            lab_img = see_through(rimg.image[0], lab_img, logits, self.see_through_fix)
        t2 = time.perf_counter()
        out = knn_labels(rimg.image[0], lab_img, rimg.rows, rimg.cols, rimg.ranges_m, logits.shape[0], self.knn,
                         pixel_point=rimg.pixel_point)
        t3 = time.perf_counter()
        if self.object_vote is not None:
            out = self._vote(pts[:, :3], out, logits, rimg)
        t4 = time.perf_counter()
        self.last_timing_s = {"project": t1 - t0, "intensity": t1b - t1, "network": t2 - t1b, "knn": t3 - t2,
                              "vote": t4 - t3}
        return out

    def _vote(self, xyz_m: NDArray[np.float32], labels: NDArray[np.int64], logits: NDArray[np.float32],
              rimg: RangeImage) -> NDArray[np.int64]:
        """Object vote over the voting classes; each point's class probabilities are its pixel's softmax."""
        assert self.object_vote is not None
        cls = np.asarray(self.object_vote.classes, dtype=np.int64)
        sel = vote_members(labels, self.object_vote.classes)
        if sel.size == 0:
            return labels
        flat = rimg.rows[sel] * logits.shape[2] + rimg.cols[sel]
        lg = logits[1:].reshape(logits.shape[0] - 1, -1)[:, flat]  # (n_classes - 1, M): unlabelled (-inf) left out
        e = np.exp(lg - lg.max(axis=0, keepdims=True))
        probs = (e[cls - 1] / e.sum(axis=0, keepdims=True)).T  # (M, len(cls))
        return object_vote(xyz_m, labels, probs, self.object_vote, members=sel)

    def reset_intensity(self) -> None:
        """Start a new running intensity estimate (mode quantile_running; call it between recordings)."""
        if self._running is not None:
            self._running.reset()

    def predict(self, points: NDArray[np.floating]) -> NDArray[np.uint32]:
        """(N,) uint32 SemanticKITTI labels (raw semantic id in the low 16 bits, instance 0) of (N, 4) points."""
        return self._raw_lut[self.predict_train(points)]


def resolve_weights_path(config: Any) -> Path:
    """``segmentation.weights_path`` if set, else the shipped weights file."""
    seg = getattr(config, "segmentation", None)
    wp = getattr(seg, "weights_path", None) if seg is not None else None
    return Path(wp) if wp else SHIPPED_WEIGHTS


def make_segmenter(config: Any = None, weights_path: Path | str | None = None) -> Segmenter:
    """Load the segmenter named by ``config.segmentation`` (or ``weights_path``); raises ModelError."""
    path = Path(weights_path) if weights_path is not None else resolve_weights_path(config)
    model, meta = load_weights(path)
    seg = getattr(config, "segmentation", None)
    knn = KnnParams()
    threads = 1
    mode = "quantile"
    vote = None
    through = None
    precision = "auto"
    flip = False
    graph = "auto"
    if seg is not None:
        precision = getattr(seg, "inference_precision", "auto")
        graph = getattr(seg, "inference_graph", "auto")
        flip = bool(getattr(seg, "test_time_flip", False))
        knn = KnnParams(window=seg.knn_window, k=seg.knn_k, cutoff_m=seg.knn_cutoff_m, all_points=seg.knn_all_points)
        threads = seg.inference_threads
        mode = getattr(seg, "intensity_normalisation", "quantile")
        train_id = {name: t for t, name in semantic_kitti().train_names.items()}
        if seg.object_vote_classes:
            vote = ObjectVoteParams(tuple(train_id[c] for c in seg.object_vote_classes), seg.object_vote_tolerance_m)
        if seg.see_through_classes:
            through = SeeThroughParams(tuple(train_id[c] for c in seg.see_through_classes), seg.see_through_gap_m,
                                       seg.see_through_columns)
    ref, bins = weights_intensity_reference(meta, path)
    trained = weights_intensity_mode(meta)
    if mode == "none" and ref is not None:
        log.warning("%s was trained on histogram-matched intensities; segmentation.intensity_normalisation: none "
                    "feeds it raw ones", path)
        ref = None
    elif mode != "none" and ref is None:
        log.info("%s has no intensity reference quantiles (older weights): raw intensities", path)
    elif mode != trained:
        log.warning("%s was trained with intensity normalisation %s, running it with %s", path, trained, mode)
    s = Segmenter(model, ProjectionParams(**meta["projection"]), meta["channel_mean"], meta["channel_std"], knn=knn,
                  threads=threads, intensity_reference=ref, intensity_bins=bins,
                  intensity_mode=mode if mode != "none" else "quantile", object_vote=vote,
                  see_through_fix=through, precision=precision, test_time_flip=flip,
                  graph=graph)
    s.metadata = meta
    log.info("segmenter weights %s (%s), %s, %s graph%s", path, meta.get("extra", {}).get("summary", ""), s.precision,
             s.graph, ", mirror image averaged" if s.test_time_flip else "")
    return s
