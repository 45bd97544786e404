"""Shrink trained DeepSGM weights to a narrower architecture (the start point of a fine-tune).

Parameters whose name and shape agree are copied. The reductions, each the usual way to shrink a trained
network before fine-tuning it:

* fewer attention heads of the same per-head width: every attention layer keeps the heads with the largest
  value path ||W_o,h W_v,h||_F; a dropped head's value bias is a constant after the softmax (the weights of a
  query sum to 1), so W_o,h b_v,h moves into the output bias; or the same heads, each narrower
  (:func:`narrow_heads`: queries / keys projected onto their dominant subspace, the value path truncated by SVD);
* narrower layers of the shape MLP and the T-Net (:func:`narrow_point_mlp`): each keeps the channels with the
  largest rms activation on real scenes times the norm of the channel's column in its consumer (the next layer,
  or the head), and the consumer is refitted by least squares on those activations;
* fewer RBFs in the self-attention's distance term: the per-head maps are refitted by least squares so that
  the term agrees with the source's over distances 0 .. 1.3 x ``distance_embedding_max_m``.

Zero-shot the result is usually worse than the source (simulated 07 IP 95.7 -> 78.6 % for v5 -> v6's start) and
meant for ``sgm-odometry train matcher --init-weights``; a small cut can stand on its own (v6 -> v7, narrower
shape and T-Net layers: IP 94.9 -> 95.2 %, IR 76.9 -> 73.9 %, shipped without a fine-tune).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import numpy as np
import torch
from torch import Tensor

from sgm_odometry.config import MatchingConfig
from sgm_odometry.matching.batching import InstanceBatch
from sgm_odometry.matching.model import DeepSGM


def _rbf(d_m: np.ndarray, dim: int, max_m: float) -> np.ndarray:
    """(dim, len(d_m)) Gaussian RBF embedding of distances [m], as :func:`~sgm_odometry.matching.model.distance_embedding`."""
    step = max_m / max(dim - 1, 1)
    e = d_m[None, :] / step - np.arange(dim)[:, None]
    return np.exp(np.maximum(-0.5 * e * e, -30.0))


def refit_geo(geo: Tensor, dst_dim: int, max_m: float) -> Tensor:
    """Geometric-term maps (h, dh, G) -> (h, dh, dst_dim) with geo' r'(d) ~ geo r(d), d in [0, 1.3 max_m] (least squares)."""
    d = np.linspace(0.0, 1.3 * max_m, 2000)
    r_src, r_dst = _rbf(d, geo.shape[-1], max_m), _rbf(d, dst_dim, max_m)
    target = (geo.detach().double().numpy() @ r_src).reshape(-1, d.size)  # (h*dh, n)
    sol, *_ = np.linalg.lstsq(r_dst.T, target.T, rcond=None)  # (dst_dim, h*dh)
    return torch.from_numpy(sol.T.reshape(*geo.shape[:2], dst_dim)).to(geo.dtype)


def prune_heads(state: dict[str, Tensor], prefix: str, heads_src: int, heads_dst: int) -> dict[str, Tensor]:
    """Parameters of the attention layer ``prefix`` keeping ``heads_dst`` of its ``heads_src`` heads."""
    wq, bq = state[f"{prefix}.q.weight"], state[f"{prefix}.q.bias"]
    wkv, bkv = state[f"{prefix}.kv.weight"], state[f"{prefix}.kv.bias"]
    wo, bo = state[f"{prefix}.proj.weight"], state[f"{prefix}.proj.bias"]
    inner = wq.shape[0]
    dh = inner // heads_src
    wv, bv = wkv[inner:], bkv[inner:]

    def cols(h: int) -> slice:
        return slice(h * dh, (h + 1) * dh)

    score = [float(torch.linalg.matrix_norm(wo[:, cols(h)] @ wv[cols(h)])) for h in range(heads_src)]
    keep = sorted(int(h) for h in np.argsort(score, kind="stable")[::-1][:heads_dst])
    rows = torch.cat([torch.arange(h * dh, (h + 1) * dh) for h in keep])
    bias = bo.clone()
    for h in range(heads_src):
        if h not in keep:
            bias += wo[:, cols(h)] @ bv[cols(h)]
    out = {
        f"{prefix}.q.weight": wq[rows], f"{prefix}.q.bias": bq[rows],
        f"{prefix}.kv.weight": torch.cat([wkv[:inner][rows], wv[rows]]),
        f"{prefix}.kv.bias": torch.cat([bkv[:inner][rows], bv[rows]]),
        f"{prefix}.proj.weight": wo[:, rows], f"{prefix}.proj.bias": bias,
    }
    if f"{prefix}.geo" in state:
        out[f"{prefix}.geo"] = state[f"{prefix}.geo"][keep]
    return out


def narrow_heads(state: dict[str, Tensor], prefix: str, heads: int, dh_dst: int,
                 inputs: tuple[Tensor, Tensor] | None = None) -> dict[str, Tensor]:
    """Parameters of the attention layer ``prefix`` with each of its ``heads`` heads narrowed to ``dh_dst`` dims.

    Per head: queries and keys (and the distance term's map) are projected onto the dh_dst-dimensional
    subspace P that carries most of their energy (eigenvectors of Q^T Q / tr + K^T K / tr over ``inputs``
    (X_q (n, d), X_kv (n', d)), the inputs the layer's q and kv projections saw on real scenes; the weights'
    own Gram matrices without them), queries scaled by sqrt(dh_dst / dh) so that the logits keep their scale
    (the products are divided by sqrt(dh) per head); the value path W_o,h W_v,h is truncated to rank dh_dst by
    SVD, its bias W_o,h b_v,h (a constant after the softmax) moved into the output bias."""
    wq, bq = state[f"{prefix}.q.weight"].double(), state[f"{prefix}.q.bias"].double()
    wkv, bkv = state[f"{prefix}.kv.weight"].double(), state[f"{prefix}.kv.bias"].double()
    wo, bo = state[f"{prefix}.proj.weight"].double(), state[f"{prefix}.proj.bias"].double()
    geo = state.get(f"{prefix}.geo")
    inner = wq.shape[0]
    dh = inner // heads
    scale = (dh_dst / dh) ** 0.5
    q_w, q_b, k_w, k_b, v_w, o_w, geo_new = [], [], [], [], [], [], []
    bias = bo.clone()
    for h in range(heads):
        sl = slice(h * dh, (h + 1) * dh)
        wq_h, bq_h, wk_h, bk_h = wq[sl], bq[sl], wkv[:inner][sl], bkv[:inner][sl]
        if inputs is not None:
            qh = inputs[0].double() @ wq_h.t() + bq_h
            kh = inputs[1].double() @ wk_h.t() + bk_h
            cq, ck = qh.t() @ qh, kh.t() @ kh
        else:
            cq, ck = wq_h @ wq_h.t(), wk_h @ wk_h.t()
        gram = cq / cq.trace().clamp_min(1e-12) + ck / ck.trace().clamp_min(1e-12)
        _, vecs = torch.linalg.eigh(gram)
        proj = vecs[:, -dh_dst:]  # (dh, dh_dst), largest eigenvalues
        q_w.append(scale * proj.t() @ wq_h)
        q_b.append(scale * proj.t() @ bq_h)
        k_w.append(proj.t() @ wk_h)
        k_b.append(proj.t() @ bk_h)
        if geo is not None:
            geo_new.append(proj.t() @ geo[h].double())
        wv_h, bv_h, wo_h = wkv[inner:][sl], bkv[inner:][sl], wo[:, sl]
        u, sv, vt = torch.linalg.svd(wo_h @ wv_h, full_matrices=False)
        root = sv[:dh_dst].sqrt()
        o_w.append(u[:, :dh_dst] * root)
        v_w.append(root[:, None] * vt[:dh_dst])
        bias += wo_h @ bv_h
    dt = state[f"{prefix}.q.weight"].dtype
    out = {
        f"{prefix}.q.weight": torch.cat(q_w), f"{prefix}.q.bias": torch.cat(q_b),
        f"{prefix}.kv.weight": torch.cat([*k_w, *v_w]),
        f"{prefix}.kv.bias": torch.cat([*k_b, torch.zeros(heads * dh_dst, dtype=torch.float64)]),
        f"{prefix}.proj.weight": torch.cat(o_w, 1), f"{prefix}.proj.bias": bias,
    }
    if geo is not None:
        out[f"{prefix}.geo"] = torch.stack(geo_new)
    return {k: v.to(dt) for k, v in out.items()}


@contextmanager
def _frozen_statistics(model: DeepSGM) -> Iterator[None]:
    """Training-mode modules (eval mode folds layers and skips the module calls that hooks see) with batch norm
    on its running statistics and no autograd; the model's mode is restored afterwards."""
    was_training = model.training
    try:
        model.train()
        for mod in model.modules():
            if isinstance(mod, torch.nn.BatchNorm1d):
                mod.eval()
        with torch.no_grad():
            yield
    finally:
        model.train(was_training)


def attention_inputs(model: DeepSGM, batches: Sequence[InstanceBatch]) -> dict[str, tuple[Tensor, Tensor]]:
    """Per attention layer (``self_attention.<kind>`` / ``cross_attention.<kind>``) the inputs (X_q, X_kv) its
    query and key/value projections see when each scene of ``batches`` (single unpadded scenes) is matched
    against the next one (training-mode modules, batch norm on running statistics)."""
    caught: dict[str, tuple[list[Tensor], list[Tensor]]] = {}
    hooks = []
    for which in ("self_attention", "cross_attention"):
        for kind, layer in getattr(model, which).items():
            name = f"{which}.{kind}"
            caught[name] = ([], [])
            hooks.append(layer.q.register_forward_pre_hook(lambda _m, a, n=name: caught[n][0].append(a[0].detach().reshape(-1, a[0].shape[-1]))))
            hooks.append(layer.kv.register_forward_pre_hook(lambda _m, a, n=name: caught[n][1].append(a[0].detach().reshape(-1, a[0].shape[-1]))))
    try:
        with _frozen_statistics(model):
            for a, b in zip(batches[:-1], batches[1:]):
                model(a, b)
    finally:
        for hk in hooks:
            hk.remove()
    return {k: (torch.cat(q), torch.cat(kv)) for k, (q, kv) in caught.items() if q and kv}


def point_mlp_activations(model: DeepSGM, batches: Sequence[InstanceBatch], max_points: int = 200_000,
                          seed: int = 0) -> dict[str, Tensor]:
    """Activations of the shape branch's point MLPs on the real instances of ``batches``: per layer
    (``shape_branch.mlp.layers.<i>`` / ``shape_branch.tnet.layers.<i>``) its output after the activation,
    (n, C) for at most ``max_points`` points drawn at random (seeded), and for the last layer of each MLP also its
    max-pooled output per instance under ``<prefix>:pooled`` (instances, C). Training-mode modules, batch norm
    on its running statistics."""
    if model.shape_branch is None:
        raise ValueError("the model has no shape branch")
    mlps = {"shape_branch.mlp": model.shape_branch.mlp}
    if model.shape_branch.tnet is not None:
        mlps["shape_branch.tnet"] = model.shape_branch.tnet
    caught: dict[str, list[Tensor]] = {}
    hooks = []
    for prefix, mlp in mlps.items():
        for i, layer in enumerate(mlp.layers):
            name = f"{prefix}.layers.{i}"
            caught[name] = []
            hooks.append(layer.register_forward_hook(lambda _m, _a, out, n=name: caught[n].append(out.detach())))
    try:
        with _frozen_statistics(model):
            for b in batches:
                model.shape_branch(b.points_m, b.centroids_m, b.mask)
    finally:
        for hk in hooks:
            hk.remove()
    gen = torch.Generator().manual_seed(seed)
    out: dict[str, Tensor] = {}
    for prefix, mlp in mlps.items():
        for i in range(len(mlp.layers)):
            name = f"{prefix}.layers.{i}"
            if not caught[name]:
                continue
            real = [a[b.mask] for a, b in zip(caught[name], batches)]  # (instances, K, C) each
            pts = torch.cat([r.reshape(-1, r.shape[-1]) for r in real])
            if pts.shape[0] > max_points:
                pts = pts[torch.randperm(pts.shape[0], generator=gen)[:max_points]]
            out[name] = pts
            if i == len(mlp.layers) - 1:
                out[f"{prefix}:pooled"] = torch.cat([r.amax(1) for r in real])
    return out


def _refit_columns(w: Tensor, b: Tensor | None, keep: Tensor, x: Tensor | None) -> tuple[Tensor, Tensor]:
    """A consumer z = W x (+ b) of channels x (W (C_out, C_in)) that keeps only the input channels ``keep``:
    (W' (C_out, |keep|), c (C_out,)) with z ~ W' x_keep + c by least squares over activations x (n, C_in), or
    the plain columns (c = b or 0) without activations."""
    bias = b if b is not None else torch.zeros(w.shape[0], dtype=w.dtype)
    if x is None or x.shape[0] <= keep.numel() + 1:
        return w[:, keep], bias
    xd = x.double()
    z = xd @ w.double().t() + bias.double()
    design = torch.cat([xd[:, keep], torch.ones(xd.shape[0], 1, dtype=torch.float64)], 1)
    sol = torch.linalg.lstsq(design, z).solution  # (|keep| + 1, C_out)
    return sol[:-1].t().to(w.dtype).contiguous(), sol[-1].to(w.dtype)


def narrow_point_mlp(state: dict[str, Tensor], prefix: str, head: str, src_dims: Sequence[int], dst_dims: Sequence[int],
                     acts: dict[str, Tensor] | None = None) -> dict[str, Tensor]:
    """Parameters of the point MLP ``prefix`` (layers Linear + BN + act, widths ``src_dims``) and of the
    linear ``head`` that reads its max-pooled output, with layer i narrowed to ``dst_dims[i]`` channels.

    Layer i keeps the channels with the largest rms activation (``acts`` from :func:`point_mlp_activations`)
    times the norm of the channel's column in its consumer (the next layer, or the head), weights alone
    without activations. The consumer's weights are then refitted by least squares so that its input to the
    batch norm (the head's output) stays as close as the kept channels allow on those activations; the constant
    part of the fit moves into the batch norm's running mean (the head's bias)."""
    if len(dst_dims) != len(src_dims) or any(d > s for d, s in zip(dst_dims, src_dims)):
        raise ValueError(f"{prefix}: only narrower layers of the same depth are supported ({list(src_dims)} -> {list(dst_dims)})")
    acts = acts or {}
    out: dict[str, Tensor] = {}
    last = len(src_dims) - 1

    def consumer(i: int) -> str:
        return f"{head}.weight" if i == last else f"{prefix}.layers.{i + 1}.linear.weight"

    keep_prev: Tensor | None = None
    for i in range(len(src_dims)):
        pre = f"{prefix}.layers.{i}"
        w = state[f"{pre}.linear.weight"]
        mean = state[f"{pre}.bn.running_mean"]
        if keep_prev is not None:  # this layer's input was narrowed: refit its columns
            w, c = _refit_columns(w, None, keep_prev, acts.get(f"{prefix}.layers.{i - 1}"))
            mean = mean - c
        score = state[consumer(i)].norm(dim=0)
        x = acts.get(f"{prefix}:pooled" if i == last else pre)
        if x is not None:
            score = score * x.double().pow(2).mean(0).sqrt().to(score.dtype)
        keep = torch.sort(torch.argsort(score, descending=True, stable=True)[: dst_dims[i]]).values
        out[f"{pre}.linear.weight"] = w[keep]
        out[f"{pre}.bn.running_mean"] = mean[keep]
        for t in ("weight", "bias", "running_var"):
            out[f"{pre}.bn.{t}"] = state[f"{pre}.bn.{t}"][keep]
        keep_prev = keep if dst_dims[i] < src_dims[i] else None
    if keep_prev is not None:
        out[f"{head}.weight"], out[f"{head}.bias"] = _refit_columns(state[f"{head}.weight"], state[f"{head}.bias"], keep_prev,
                                                                    acts.get(f"{prefix}:pooled"))
    return out


def shrink_state(state: dict[str, Tensor], src: MatchingConfig, dst: MatchingConfig, num_classes: int,
                 point_acts: dict[str, Tensor] | None = None,
                 attention_stats: dict[str, tuple[Tensor, Tensor]] | None = None) -> tuple[dict[str, Tensor], list[str]]:
    """A state dict of ``DeepSGM(dst, num_classes)`` from the trained ``state`` of ``DeepSGM(src, num_classes)``.

    Returns (state, keys left at their random initialisation). Raises ValueError for a reduction other than
    the supported ones (module docstring)."""
    target = DeepSGM(dst, num_classes).state_dict()
    dim = dst.gcn_dims[-1]
    inner_src, inner_dst = src.attention_dim or src.gcn_dims[-1], dst.attention_dim or dim
    new: dict[str, Tensor] = {}
    if (dst.attention_heads, inner_dst) != (src.attention_heads, inner_src):
        dh_src, dh_dst = inner_src // src.attention_heads, inner_dst // dst.attention_heads
        same_width = dh_dst == dh_src and dst.attention_heads < src.attention_heads
        same_heads = dst.attention_heads == src.attention_heads and dh_dst < dh_src
        if not (same_width or same_heads):
            raise ValueError(f"attention: only fewer heads of the source's width {dh_src} or the same {src.attention_heads} "
                             "heads narrower are supported")
        for key in target:
            if key.endswith(".q.weight") and key.startswith(("self_attention.", "cross_attention.")):
                prefix = key[: -len(".q.weight")]
                if same_width:
                    new.update(prune_heads(state, prefix, src.attention_heads, dst.attention_heads))
                else:
                    new.update(narrow_heads(state, prefix, src.attention_heads, dh_dst, (attention_stats or {}).get(prefix)))
    if dst.distance_embedding_dim != src.distance_embedding_dim and dst.self_attention_geometry == "distance":
        if dst.distance_embedding_max_m != src.distance_embedding_max_m:
            raise ValueError("distance_embedding_max_m must stay the same")
        for key in target:
            if key.endswith(".geo"):
                new[key] = refit_geo(new.get(key, state[key]), dst.distance_embedding_dim, src.distance_embedding_max_m)
    for prefix, head, sd, dd in (("shape_branch.mlp", "shape_branch.head", src.shape_mlp_dims, dst.shape_mlp_dims),
                                 ("shape_branch.tnet", "shape_branch.tnet_head", src.tnet_dims, dst.tnet_dims)):
        if list(dd) != list(sd) and f"{prefix}.layers.0.linear.weight" in state:
            name = "shape_mlp_dims" if prefix.endswith("mlp") else "tnet_dims"
            try:
                new.update(narrow_point_mlp(state, prefix, head, sd, dd, point_acts))
            except ValueError as err:
                raise ValueError(f"{name}: {err}") from None
    missing = []
    for key, value in target.items():
        if key in new:
            continue
        if key in state and state[key].shape == value.shape:
            new[key] = state[key]
        else:
            new[key] = value
            missing.append(key)
    return {k: v.clone() for k, v in new.items()}, missing
