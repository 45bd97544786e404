"""DeepSGM matcher facade: weights file IO, inference on one pair of scans, hard matches.

Weights file (``.pt``, written by :func:`save_weights`): ``torch.save`` of a dict
``{"metadata": {...}, "state_dict": model.state_dict()}`` with metadata keys ``format``
(``sgm-odometry/deepsgm-weights``), ``version`` (int), ``architecture`` (the architecture keys of
``matching`` config), ``architecture_hash``, ``class_names``, ``ablation`` (DeepSGM / DeepSGM-1..4 / custom),
``torch_version`` and ``extra`` (free form: data, seed, epochs, metrics). Loaded with
``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from sgm_odometry.config import Config, MatchingConfig
from sgm_odometry.errors import ModelError
from sgm_odometry.matching.batching import collate_instances
from sgm_odometry.matching.model import RUNTIME_KEYS, DeepSGM, ablation_name
from sgm_odometry.types import InstanceGraph, Instances, Matches

log = logging.getLogger(__name__)

WEIGHTS_FORMAT = "sgm-odometry/deepsgm-weights"
WEIGHTS_VERSION = 1
#: where the shipped weights live (package data); ``matching.weights_path`` overrides it
SHIPPED_WEIGHTS = Path(__file__).resolve().parent / "weights" / "deepsgm.pt"


def resolve_weights_path(config: Config) -> Path:
    """``matching.weights_path`` if set, else the shipped weights file (which may not exist yet)."""
    return Path(config.matching.weights_path) if config.matching.weights_path else SHIPPED_WEIGHTS


#: architecture keys added after weights format 1 was fixed, with the value that gives the earlier network,
#: and the keys that only matter otherwise: left out of the architecture while they hold it, so that older
#: weights files (and their architecture hashes) stay valid
_LATER_KEYS: dict[str, tuple[Any, tuple[str, ...]]] = {
    "self_attention_geometry": ("none", ("distance_embedding_dim", "distance_embedding_max_m")),
    "attention_dim": (None, ()),
}


def architecture_dict(cfg: MatchingConfig) -> dict[str, Any]:
    """The keys of ``cfg`` that define the network (everything but the runtime keys)."""
    out = {k: v for k, v in cfg.model_dump(mode="json").items() if k not in RUNTIME_KEYS}
    for key, (legacy, dependent) in _LATER_KEYS.items():
        if out.get(key) == legacy:
            for k in (key, *dependent):
                out.pop(k, None)
    return out


def architecture_hash(cfg: MatchingConfig, class_names: tuple[str, ...]) -> str:
    """Short stable hash of the architecture keys and the class list."""
    blob = json.dumps({"arch": architecture_dict(cfg), "classes": list(class_names)}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def class_names_of(config: Config) -> tuple[str, ...]:
    """Instance class names in config order (the one-hot layout the matcher expects)."""
    return tuple(config.semantics.classes)


def save_weights(
    model: DeepSGM, path: Path | str, class_names: tuple[str, ...], extra: dict[str, Any] | None = None
) -> Path:
    """Write ``model``'s weights and metadata to ``path`` (parent directories must exist)."""
    if len(class_names) != model.num_classes:
        raise ModelError(f"{path}: {len(class_names)} class names for a model with {model.num_classes} classes")
    meta = {
        "format": WEIGHTS_FORMAT,
        "version": WEIGHTS_VERSION,
        "architecture": architecture_dict(model.cfg),
        "architecture_hash": architecture_hash(model.cfg, class_names),
        "class_names": list(class_names),
        "ablation": ablation_name(model.cfg),
        "torch_version": str(torch.__version__),
        "extra": dict(extra or {}),
    }
    path = Path(path)
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    torch.save({"metadata": meta, "state_dict": state}, path)
    return path


def read_weights(path: Path | str, device: torch.device | str = "cpu") -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """Load and sanity-check a weights file; returns (metadata, state_dict). Raises ModelError."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{path}: weights file not found; train one with `sgm-odometry train` or use the shipped weights")
    try:
        blob = torch.load(path, map_location=device, weights_only=True)
    except Exception as err:  # torch raises many kinds (pickle, zip, runtime) for a bad file
        first = (str(err).strip().splitlines() or [""])[0][:200]
        raise ModelError(f"{path}: not a readable DeepSGM weights file ({type(err).__name__}: {first}); re-export it") from None
    if not isinstance(blob, dict) or "metadata" not in blob or "state_dict" not in blob:
        raise ModelError(f"{path}: not a DeepSGM weights file (expected keys 'metadata' and 'state_dict')")
    meta = blob["metadata"]
    if not isinstance(meta, dict) or meta.get("format") != WEIGHTS_FORMAT:
        raise ModelError(f"{path}: unknown weights format {meta.get('format') if isinstance(meta, dict) else None!r}")
    version = meta.get("version")
    if not isinstance(version, int) or version > WEIGHTS_VERSION:
        raise ModelError(f"{path}: weights format version {version!r} is newer than supported ({WEIGHTS_VERSION}); upgrade sgm-odometry")
    return meta, blob["state_dict"]


def hard_matches(prob: NDArray[np.float64], threshold: float) -> Matches:
    """Mutual hard matches from a (M+1, N+1) assignment probability matrix with the dustbin last.

    (i, j) is a match when j is i's best column (over Y and the dustbin), i is j's best row (over X and
    the dustbin) and P_ij > threshold. Everything else is unmatched.
    """
    m, n = prob.shape[0] - 1, prob.shape[1] - 1
    if m <= 0 or n <= 0:
        return Matches(np.zeros((0, 2), np.int64), np.zeros(0), np.arange(max(m, 0)), np.arange(max(n, 0)))
    best_col = prob[:m].argmax(1)  # may be the dustbin (n)
    best_row = prob[:, :n].argmax(0)
    i = np.arange(m)
    j = best_col
    ok = (j < n)
    ok[ok] &= best_row[j[ok]] == i[ok]
    ok[ok] &= prob[i[ok], j[ok]] > threshold
    pairs = np.column_stack([i[ok], j[ok]]).astype(np.int64)
    scores = prob[pairs[:, 0], pairs[:, 1]].astype(np.float64)
    return Matches(pairs, scores, *_unmatched(m, n, pairs))


def _unmatched(m: int, n: int, pairs: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Sorted indices of X (of M) and Y (of N) that appear in no pair (as np.setdiff1d, without sorting)."""
    free_x = np.ones(m, dtype=bool)
    free_y = np.ones(n, dtype=bool)
    free_x[pairs[:, 0]] = False
    free_y[pairs[:, 1]] = False
    return np.flatnonzero(free_x).astype(np.int64), np.flatnonzero(free_y).astype(np.int64)


def candidate_matches(prob: NDArray[np.float64], top_k: int, min_prob: float) -> Matches:
    """Registration candidates from a (M+1, N+1) assignment with the dustbin last: for every instance of X its
    ``top_k`` most probable partners in Y, and for every instance of Y its ``top_k`` in X, with P_ij > ``min_prob``
    (union, not mutual; scores P_ij). A superset of the mutual hard matches above ``min_prob``; RANSAC picks the
    consistent subset. ``unmatched_*`` list instances without any candidate."""
    m, n = prob.shape[0] - 1, prob.shape[1] - 1
    if m <= 0 or n <= 0 or top_k <= 0:
        return _empty(max(m, 0), max(n, 0))
    p = np.asarray(prob[:m, :n], dtype=np.float64)
    kr, kc = min(top_k, n), min(top_k, m)
    cols = np.argpartition(-p, kr - 1, axis=1)[:, :kr]  # (M, kr) best columns of each row
    rows = np.argpartition(-p, kc - 1, axis=0)[:kc, :]  # (kc, N) best rows of each column
    i = np.concatenate([np.repeat(np.arange(m), kr), rows.reshape(-1)])
    j = np.concatenate([cols.reshape(-1), np.tile(np.arange(n), kc)])
    keep = p[i, j] > min_prob
    key = np.unique(i[keep] * n + j[keep])
    pairs = np.column_stack([key // n, key % n]).astype(np.int64)
    scores = p[pairs[:, 0], pairs[:, 1]].astype(np.float64)
    return Matches(pairs, scores, *_unmatched(m, n, pairs))


def _empty(m: int, n: int) -> Matches:
    return Matches(np.zeros((0, 2), np.int64), np.zeros(0), np.arange(m, dtype=np.int64), np.arange(n, dtype=np.int64))


@dataclass(frozen=True)
class MatchResult:
    """Outcome of matching scan X (M instances) against scan Y (N instances).

    Attributes:
        matches: hard mutual matches with P_ij > T (``matches.scores`` = P_ij).
        assignment: (M+1, N+1) float64 soft assignment P̄ (dustbin last row / column); zeros when skipped.
        status: ``ok``, ``too_few_instances``, ``non_finite_input`` or ``no_match_above_threshold``.
    """

    matches: Matches
    assignment: NDArray[np.float64]
    status: str

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def candidates(self, top_k: int, min_prob: float) -> Matches:
        """Registration candidates from the soft assignment (:func:`candidate_matches`); the hard matches when
        ``top_k`` is 0 or the match was skipped."""
        if top_k <= 0 or self.status in ("too_few_instances", "non_finite_input") or self.assignment.size == 0:
            return self.matches
        return candidate_matches(self.assignment, top_k, min_prob)


class DeepSGMMatcher:
    """Match the semantic instances of two scans with DeepSGM.

    Args:
        config: root configuration (``matching`` stage; class list from ``semantics.classes``).
        weights_path: weights file read on the first :meth:`match` (or by :meth:`load_weights`); nothing is
            read in the constructor.
        device: torch device for inference (default CPU).
    """

    def __init__(self, config: Config, weights_path: Path | str | None = None, device: torch.device | str = "cpu") -> None:
        self.config = config
        self.cfg = config.matching
        self.class_names = class_names_of(config)
        self.device = torch.device(device)
        self.weights_path = Path(weights_path) if weights_path is not None else None
        self.model = DeepSGM(self.cfg, len(self.class_names)).to(self.device).eval()
        self.metadata: dict[str, Any] | None = None
        self._token = object()  # renewed whenever the weights change

    @classmethod
    def from_model(cls, model: DeepSGM, config: Config) -> "DeepSGMMatcher":
        """Wrap an in-memory (e.g. freshly trained) model; its parameters are used as they are."""
        out = cls(config, device=next(model.parameters()).device)
        if model.num_classes != len(out.class_names):
            raise ModelError(f"model has {model.num_classes} classes, config semantics.classes has {len(out.class_names)}")
        out.model = model
        out._token = object()
        out.metadata = {"source": "in-memory model", "ablation": ablation_name(model.cfg)}
        return out

    @property
    def loaded(self) -> bool:
        return self.metadata is not None

    def load_weights(self, path: Path | str | None = None) -> dict[str, Any]:
        """Load weights (default: ``weights_path``) after checking they fit the configuration. Returns metadata.

        Raises:
            ModelError: file missing or unreadable, other format/version, other class list or architecture.
        """
        path = Path(path) if path is not None else self.weights_path
        if path is None:
            raise ModelError("no weights file given: pass weights_path to DeepSGMMatcher or call load_weights(path)")
        meta, state = read_weights(path, self.device)
        names = tuple(meta.get("class_names", ()))
        if names != self.class_names:
            raise ModelError(f"{path}: weights were trained for classes {list(names)}, config semantics.classes is {list(self.class_names)}")
        want = architecture_dict(self.cfg)
        have = dict(meta.get("architecture", {}))
        for key, (legacy, _) in _LATER_KEYS.items():  # files from before a key existed have its legacy value
            if key in want and key not in have:
                have[key] = legacy
        diff = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))
        if diff:
            detail = ", ".join(f"{k}: file {have.get(k)!r} vs config {want.get(k)!r}" for k in diff[:4])
            raise ModelError(f"{path}: architecture differs from config matching ({detail}); use the matching config the weights were trained with")
        try:
            self.model.load_state_dict(state, strict=True)
        except RuntimeError as err:
            raise ModelError(f"{path}: weights do not fit the model ({str(err).splitlines()[0]}); re-export them") from None
        self.model.eval()
        self.metadata = meta
        self._token = object()
        self.weights_path = path
        log.info("loaded DeepSGM weights %s (%s, hash %s)", path, meta.get("ablation"), meta.get("architecture_hash"))
        return meta

    @contextmanager
    def _inference(self) -> Iterator[None]:
        """Eval mode, no autograd and ``matching.inference_threads`` torch threads, restored afterwards."""
        was_training = self.model.training
        threads_before = torch.get_num_threads()
        if self.cfg.inference_threads and self.cfg.inference_threads != threads_before:
            torch.set_num_threads(self.cfg.inference_threads)
        if was_training:  # ``eval()`` walks every submodule: only when needed (it costs ~1 ms per call)
            self.model.eval()
        try:
            with torch.inference_mode():
                yield
        finally:
            if was_training:
                self.model.train(True)
            if torch.get_num_threads() != threads_before:
                torch.set_num_threads(threads_before)

    def encode_scene(self, instances: Instances, graph: InstanceGraph) -> "SceneEncoding":
        """Encode one scan's instances once (encoders + self-attention: everything that depends on this scan
        alone) for :meth:`match_encoded` against any number of other scans.

        A scan with fewer than ``matching.min_instances`` instances or non-finite inputs gives an encoding
        without features whose ``status`` says why; matching it yields no matches (never an exception).

        Raises:
            ModelError: no weights available, or instances built for another class list.
        """
        if not self.loaded:
            self.load_weights()
        m = len(instances)
        if instances.class_names != self.class_names:
            raise ModelError(f"instances use classes {list(instances.class_names)}, config semantics.classes is {list(self.class_names)}")
        if m < self.cfg.min_instances:
            return SceneEncoding(m, "too_few_instances", {}, None, self._token)
        if not (np.isfinite(instances.centroids_m).all() and np.isfinite(instances.fps_points_m).all()):
            return SceneEncoding(m, "non_finite_input", {}, None, self._token)
        batch = collate_instances([instances], [graph], device=self.device)
        with self._inference():
            feats = self.model.scene_cache(batch)
        return SceneEncoding(m, "ok", feats, batch.mask, self._token)

    def match_encoded(self, enc_x: "SceneEncoding", enc_y: "SceneEncoding") -> Matches:
        """Hard matches (X rows, Y columns) between two :meth:`encode_scene` results."""
        return self.match_encoded_detailed(enc_x, enc_y).matches

    def match_encoded_detailed(self, enc_x: "SceneEncoding", enc_y: "SceneEncoding") -> MatchResult:
        """Matches, soft assignment and status (see :class:`MatchResult`) between two encoded scans.

        Raises:
            ModelError: an encoding made by another matcher or before other weights were loaded.
        """
        for side, enc in (("X", enc_x), ("Y", enc_y)):
            if enc.token is not self._token:
                raise ModelError(f"scene encoding {side} was made by another matcher or other weights; re-encode the scan with this matcher")
        m, n = enc_x.num_instances, enc_y.num_instances
        for enc in (enc_x, enc_y):
            if enc.status == "too_few_instances" or (enc.status == "ok" and min(m, n) < self.cfg.min_instances):
                return MatchResult(_empty(m, n), np.zeros((m + 1, n + 1)), "too_few_instances")
        for enc in (enc_x, enc_y):
            if enc.status != "ok":
                return MatchResult(_empty(m, n), np.zeros((m + 1, n + 1)), enc.status)
        assert enc_x.mask is not None and enc_y.mask is not None
        with self._inference():
            fx, fy = self.model.cached_features(enc_x.features, enc_x.mask, enc_y.features, enc_y.mask)
            log_p = self.model.log_assignment(fx, fy, enc_x.mask, enc_y.mask, fast_sinkhorn=True)[0]
            prob = torch.exp(log_p).double().cpu().numpy()  # inside: with the inference thread count
        matches = hard_matches(prob, self.cfg.match_threshold)
        status = "ok" if len(matches) else "no_match_above_threshold"
        return MatchResult(matches, prob, status)

    def match(self, inst_x: Instances, graph_x: InstanceGraph, inst_y: Instances, graph_y: InstanceGraph) -> Matches:
        """Hard matches (X rows, Y columns); empty Matches when either side has too few instances."""
        return self.match_detailed(inst_x, graph_x, inst_y, graph_y).matches

    def match_detailed(self, inst_x: Instances, graph_x: InstanceGraph, inst_y: Instances, graph_y: InstanceGraph) -> MatchResult:
        """Matches plus the soft assignment matrix and a status (see :class:`MatchResult`); the same as
        ``match_encoded_detailed(encode_scene(X), encode_scene(Y))``.

        Raises:
            ModelError: no weights available, or instances built for another class list.
        """
        try:
            enc_x = self.encode_scene(inst_x, graph_x)
        except ModelError as err:
            raise ModelError(f"scan X: {err}") from None
        try:
            enc_y = self.encode_scene(inst_y, graph_y)
        except ModelError as err:
            raise ModelError(f"scan Y: {err}") from None
        return self.match_encoded_detailed(enc_x, enc_y)


@dataclass(frozen=True, eq=False)
class SceneEncoding:
    """One scan encoded by :meth:`DeepSGMMatcher.encode_scene` (opaque: pass it to ``match_encoded``).

    Attributes:
        num_instances: M, the scan's instance count (rows/columns of the assignment it takes part in).
        status: ``ok``, ``too_few_instances`` or ``non_finite_input`` (then ``features`` is empty).
        features: per-scene network state on the matcher's device (:meth:`DeepSGM.scene_cache`: features after
            self-attention and their cross-attention projections).
        mask: (1, M) bool tensor (all True), None without features.
        token: identity of the matcher + weights that made it (encodings of different weights never mix).
    """

    num_instances: int
    status: str
    features: dict[str, torch.Tensor] = field(repr=False)
    mask: torch.Tensor | None = field(repr=False)
    token: object = field(repr=False)


def make_matcher(config: Config, device: torch.device | str = "cpu") -> DeepSGMMatcher | None:
    """A ready matcher with its weights loaded, or None when there is no weights file (callers fall back
    to point registration). An existing but incompatible file raises ModelError (a configuration error)."""
    path = resolve_weights_path(config)
    if not path.is_file():
        log.warning("no DeepSGM weights at %s: instance matching is off (set matching.weights_path)", path)
        return None
    matcher = DeepSGMMatcher(config, weights_path=path, device=device)
    matcher.load_weights()
    return matcher
