"""DeepSGM network (paper §III-B..III-D) in torch: GCNs, PointNet-like shape branch, attention, optimal matching.

Per scene (M instances): spatial EdgeConv GCN on centroids, semantic EdgeConv GCN on one-hot classes (same
structure, separate weights), PointNet with T-Net on each instance's K centred FPS points. Each of the three
kinds then passes self-attention (within the scene) and cross-attention (across the two scenes); the kinds
are concatenated into F; affinity A = F_X W F_Y^T / sqrt(D); a learned dustbin score z; log-domain Sinkhorn.

Beyond the paper (all switchable in :class:`~sgm_odometry.config.MatchingConfig`):
  * EdgeConv aggregates with max (DGCNN) by default; the paper's sum is ``gcn_aggregation: sum``.
  * attention: multi-head, scaled by 1/sqrt(d), residual + LayerNorm (+ optional feed-forward) (the paper's plain
    weighted sum replaces each feature by a mixture of the *other* scene's features, so an instance loses
    its own identity after cross-attention; ``attention_residual: false`` gives the paper's form); queries, keys
    and values ``attention_dim`` wide (default 64, half the feature width: the attention's cost scales with it).
  * affinity divided by sqrt(D); W starts as the identity.
  * ``spatial_features: yaw_invariant`` (default) feeds the first EdgeConv layer with edge features that are
    invariant to yaw and horizontal translation instead of raw centroids; ``shape_frame: pca_yaw`` rotates
    each instance's points onto its principal horizontal axis. Together the network output is invariant
    to any yaw of either scan (reverse revisits), not just approximately after augmentation.

Masking: padded instances never influence real ones: they are excluded from EdgeConv neighbourhoods
(neighbour index -1), from batch-norm statistics (training mode normalises real rows only), from
attention keys and from Sinkhorn marginals, and their features are zeroed after every stage.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sgm_odometry.config import MatchingConfig
from sgm_odometry.matching.batching import InstanceBatch
from sgm_odometry.matching.optimal_transport import log_sinkhorn

#: MatchingConfig overrides reproducing the paper's ablation variants (Table of §IV-D).
ABLATIONS: dict[str, dict[str, bool]] = {
    "DeepSGM": {},
    "DeepSGM-1": {"use_shape_branch": False},
    "DeepSGM-2": {"use_spatial_branch": False},
    "DeepSGM-3": {"use_self_attention": False},
    "DeepSGM-4": {"use_cross_attention": False},
}

#: keys of MatchingConfig that do not change the architecture (may differ from the weights file's).
RUNTIME_KEYS = frozenset({
    "sinkhorn_iterations", "match_threshold", "min_instances", "weights_path", "inference_threads",
    "registration_top_k", "registration_min_prob",
})


def ablation_name(cfg: MatchingConfig) -> str:
    """The paper's name for this configuration's branch/attention switches, or ``custom``."""
    flags = {k: getattr(cfg, k) for k in ("use_shape_branch", "use_spatial_branch", "use_self_attention", "use_cross_attention")}
    for name, over in ABLATIONS.items():
        if all(flags[k] == over.get(k, True) for k in flags):
            return name
    return "custom"


class MaskedBatchNorm(nn.BatchNorm1d):
    """BatchNorm over the channel (last) axis of (..., C) whose training statistics use real rows only.

    In training mode the mean/variance (and running statistics) come from rows where ``mask`` is True;
    other rows are returned as 0. In eval mode running statistics are applied to every row.
    """

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:  # type: ignore[override]
        c = x.shape[-1]
        if not self.training:
            y = F.batch_norm(x.reshape(-1, c), self.running_mean, self.running_var, self.weight, self.bias, False, 0.0, self.eps)
            return y.view_as(x)
        rows = x[mask]
        if rows.shape[0] < 2:  # statistics undefined; normalise with running stats
            y = F.batch_norm(rows, self.running_mean, self.running_var, self.weight, self.bias, False, 0.0, self.eps)
        else:
            if self.num_batches_tracked is not None:
                self.num_batches_tracked.add_(1)
            y = F.batch_norm(rows, self.running_mean, self.running_var, self.weight, self.bias, True, self.momentum, self.eps)
        out = x.new_zeros(x.shape)
        out[mask] = y
        return out


class LinearBNAct(nn.Module):
    """Linear -> masked BatchNorm -> activation on (..., C_in). In eval mode BN is folded into the Linear."""

    def __init__(self, c_in: int, c_out: int, act: str = "relu") -> None:
        super().__init__()
        self.linear = nn.Linear(c_in, c_out, bias=False)
        self.bn = MaskedBatchNorm(c_out)
        self.act = act

    def _act(self, y: Tensor, inplace: bool = False) -> Tensor:
        if self.act == "relu":
            return y.relu_() if inplace else F.relu(y)
        return F.leaky_relu(y, 0.2, inplace=inplace)

    def folded(self) -> tuple[Tensor, Tensor]:
        """Eval-mode weight (C_out, C_in) and bias (C_out,) with the batch norm folded in.

        Without autograd (inference) the result is cached until a parameter or statistic changes (tensor
        version counters and storage), so repeated matching does not refold every call.
        """
        bn = self.bn
        tensors = (self.linear.weight, bn.weight, bn.bias, bn.running_mean, bn.running_var)
        cacheable = not torch.is_grad_enabled()
        if cacheable:
            try:
                key = tuple((t._version, t.data_ptr(), t.dtype, t.device) for t in tensors)  # type: ignore[union-attr]
            except RuntimeError:  # inference tensors have no version counter: do not cache
                key, cacheable = (), False
        if cacheable:
            cached = self.__dict__.get("_fold_cache")
            if cached is not None and cached[0] == key:
                return cached[1], cached[2]
        scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
        w, b = self.linear.weight * scale[:, None], bn.bias - bn.running_mean * scale
        if cacheable:
            self.__dict__["_fold_cache"] = (key, w, b)
        return w, b

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        if self.training:
            return self._act(self.bn(self.linear(x), mask))
        w, b = self.folded()
        y = torch.addmm(b, x.reshape(-1, x.shape[-1]), w.t()).view(*x.shape[:-1], -1)
        return self._act(y, inplace=True)


def max_over_middle(x: Tensor) -> Tensor:
    """x (N, K, C) -> (N, C), the maximum over K. torch's CPU reduction over a middle axis is fast only when
    the inner size is a multiple of 32 floats (16 channels: ~20x slower than 32); for other C, runs of f
    consecutive rows are first reduced as (N, K/f, f C) with f C a multiple of 32, then the f groups."""
    n, k, c = x.shape
    f = 32 // math.gcd(c, 32)
    if f == 1 or k % f:
        return x.amax(1)
    return x.reshape(n, k // f, f * c).amax(1).view(n, f, c).amax(1)


def gather_neighbors(x: Tensor, neighbors: Tensor, padded: bool = True) -> Tensor:
    """x (B, L, C), neighbors (B, L, k) with -1 padding -> (B, L, k, C) neighbour features (0 for padding).
    ``padded=False`` promises that no index is -1 (skips the masking)."""
    bsz, length, k = neighbors.shape
    c = x.shape[-1]
    if bsz == 1 and not padded:
        return x.reshape(-1, c).index_select(0, neighbors.reshape(-1)).view(bsz, length, k, c)
    offset = torch.arange(bsz, device=neighbors.device)[:, None, None] * x.shape[1]
    flat = (neighbors.clamp_min(0) + offset).reshape(-1)
    out = x.reshape(-1, c).index_select(0, flat).view(bsz, length, k, c)  # much faster than gather on CPU
    if not padded:
        return out
    return out * (neighbors >= 0)[..., None].to(x.dtype)  # (x finite by construction; mul is faster than masked_fill)


class EdgeConvGCN(nn.Module):
    """Stack of EdgeConv layers on a fixed kNN graph: h_i' = AGG_j phi(h_i, h_i - h_j) (paper eq. 1-2).

    The first layer takes a precomputed edge input (B, L, k, C_e) so that the spatial branch can feed
    yaw-invariant edge features; later layers build [h_i, h_i - h_j] from the previous layer.
    """

    def __init__(self, edge_in: int, dims: list[int], aggregation: str) -> None:
        super().__init__()
        layers = []
        c = edge_in
        for d in dims:
            layers.append(LinearBNAct(c, d, act="leaky"))
            c = 2 * d
        self.layers = nn.ModuleList(layers)
        self.aggregation = aggregation

    def _aggregate(self, e: Tensor, edge_mask: Tensor | None) -> Tensor:
        """Aggregate edge features (B, L, k, C) over k; ``edge_mask`` None: every edge is real."""
        if edge_mask is None:
            return e.sum(2) if self.aggregation == "sum" else e.amax(2)
        m = edge_mask[..., None]
        if self.aggregation == "sum":
            return e.masked_fill(~m, 0.0).sum(2)
        out = (e + self._edge_bias(edge_mask, e.dtype, -1.0)).amax(2)
        return torch.where(edge_mask.any(2, keepdim=True), out, torch.zeros((), dtype=e.dtype, device=e.device))

    @staticmethod
    def _edge_bias(edge_mask: Tensor, dtype: torch.dtype, sign: float) -> Tensor:
        """(B, L, k, 1) additive mask: 0 on edges, sign * huge elsewhere (cheaper than a full where)."""
        huge = torch.finfo(dtype).max / 4
        return ((~edge_mask).to(dtype) * (sign * huge))[..., None]

    def _edge_layer(self, layer: LinearBNAct, h: Tensor, neighbors: Tensor, edge_mask: Tensor | None) -> Tensor:
        """phi([h_i, h_i - h_j]) aggregated over j, via W [h_i; h_i - h_j] = (W1 + W2) h_i - W2 h_j: the
        matrix products run per node, not per edge (same result as building the edge tensor)."""
        c = h.shape[-1]
        if self.training:
            w = layer.linear.weight
            a = h @ (w[:, :c] + w[:, c:]).t()  # (B, L, C_out)
            b = h @ w[:, c:].t()
            e = a[:, :, None, :] - gather_neighbors(b, neighbors)
            return self._aggregate(layer._act(layer.bn(e, edge_mask)), edge_mask)
        w, bias = layer.folded()
        a = torch.addmm(bias, h.reshape(-1, c), (w[:, :c] + w[:, c:]).t()).view(*h.shape[:-1], -1)
        b = (h.reshape(-1, c) @ w[:, c:].t()).view(*h.shape[:-1], -1)
        bj = gather_neighbors(b, neighbors, padded=edge_mask is not None)
        if self.aggregation == "sum":
            return self._aggregate(layer._act(a[:, :, None, :] - bj, inplace=True), edge_mask)
        # max_j act(a_i - b_j) = act(a_i - min_j b_j): the activation is monotone
        if edge_mask is None:
            return layer._act(a - bj.amin(2), inplace=True)
        bmin = (bj + self._edge_bias(edge_mask, h.dtype, 1.0)).amin(2)
        out = layer._act(a - bmin, inplace=True)
        return torch.where(edge_mask.any(2, keepdim=True), out, torch.zeros((), dtype=h.dtype, device=h.device))

    def forward(self, edge_input: Tensor, neighbors: Tensor, node_mask: Tensor, full: bool = False) -> Tensor:
        """edge_input (B, L, k, C_e), neighbors (B, L, k), node_mask (B, L) -> (B, L, dims[-1]).

        ``full`` (inference only): every node is real and has k real neighbours, so no masking is needed."""
        full = full and not self.training
        edge_mask = None if full else (neighbors >= 0) & node_mask[..., None]
        h = self._aggregate(self.layers[0](edge_input, edge_mask), edge_mask)
        return self._rest(h, neighbors, node_mask, edge_mask, full)

    def _rest(self, h: Tensor, neighbors: Tensor, node_mask: Tensor, edge_mask: Tensor | None, full: bool) -> Tensor:
        for layer in self.layers[1:]:
            h = self._edge_layer(layer, h, neighbors, edge_mask)  # type: ignore[arg-type]
        return h if full else h.masked_fill(~node_mask[..., None], 0.0)

    def forward_nodes(self, x: Tensor, neighbors: Tensor, node_mask: Tensor, full: bool = False) -> Tensor:
        """The same as ``forward(paper_edge_input(x, neighbors), ...)`` for node features x (B, L, C): in eval
        mode the first layer then also runs per node (:meth:`_edge_layer`) instead of on the (B, L, k, 2C)
        edge tensor."""
        if self.training:
            return self(paper_edge_input(x, neighbors, full), neighbors, node_mask, full)
        edge_mask = None if full else (neighbors >= 0) & node_mask[..., None]
        h = self._edge_layer(self.layers[0], x, neighbors, edge_mask)
        return self._rest(h, neighbors, node_mask, edge_mask, full)


def paper_edge_input(x: Tensor, neighbors: Tensor, full: bool = False) -> Tensor:
    """[x_i, x_i - x_j] per edge (B, L, k, 2C) for node features x (B, L, C)."""
    xj = gather_neighbors(x, neighbors, padded=not full)
    xi = x[:, :, None, :].expand_as(xj)
    return torch.cat([xi, xi - xj], -1)


def yaw_invariant_edge_input(centroids: Tensor, neighbors: Tensor, scale_m: float, full: bool = False) -> Tensor:
    """Edge features invariant to yaw and horizontal translation, (B, L, k, 6).

    Per edge i->j: [z_i, |m_i|, d_xy(i,j), z_j - z_i, cos a_ij, sin a_ij] with lengths / ``scale_m``, where
    m_i is the mean horizontal offset from i to its neighbours and a_ij the angle of (o_j - o_i)_xy measured
    from m_i (a local reference direction that rotates with the scene). z is the height in the LiDAR frame.
    ``full``: no neighbour index is -1 (skips the masking).
    """
    k = neighbors.shape[2]
    oj = gather_neighbors(centroids, neighbors, padded=not full)
    d = oj - centroids[:, :, None, :]  # (B, L, k, 3)
    valid: Tensor | None = None
    if not full:
        valid = (neighbors >= 0)[..., None].to(centroids.dtype)
        d = d * valid
    dxy = d[..., :2]
    mean = dxy.sum(2) / (valid.sum(2).clamp_min(1.0) if valid is not None else float(k))  # (B, L, 2)
    mean_norm = mean.norm(dim=-1, keepdim=True)  # (B, L, 1)
    dist = dxy.norm(dim=-1, keepdim=True)  # (B, L, k, 1)
    eps = 1e-6
    ref = mean / (mean_norm + eps)
    dot = (dxy * ref[:, :, None, :]).sum(-1, keepdim=True)
    crs = (ref[:, :, None, 0:1] * dxy[..., 1:2] - ref[:, :, None, 1:2] * dxy[..., 0:1])
    inv = 1.0 / (dist + eps)
    zi = centroids[:, :, None, 2:3].expand(-1, -1, k, -1)
    mi = mean_norm[:, :, None, :].expand(-1, -1, k, -1)
    feats = torch.cat([zi / scale_m, mi / scale_m, dist / scale_m, d[..., 2:3] / scale_m, dot * inv, crs * inv], -1)
    return feats if valid is None else feats * valid


def _pca_yaw_cos_sin(x: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
    """cos / sin (B, L) of the yaw that puts the principal horizontal axis of centred points x, y (B, L, K)
    on +x, sign fixed by the third moment along it."""
    sxx = (x * x).mean(-1)
    syy = (y * y).mean(-1)
    sxy = (x * y).mean(-1)
    theta = 0.5 * torch.atan2(2.0 * sxy, sxx - syy)  # (B, L)
    c, s = torch.cos(theta), torch.sin(theta)
    proj = x * c[..., None] + y * s[..., None]
    flip = (proj**3).mean(-1) < 0
    return torch.where(flip, -c, c), torch.where(flip, -s, s)


def canonical_instance_transform(p: Tensor, frame: str, scale_m: float) -> Tensor:
    """(B, L, 3, 3) linear map A with A p_k = :func:`canonical_instance_points` / ``scale_m`` for points p
    (B, L, K, 3) already centred on their centroid (the rotation as a matrix, for folding into a layer)."""
    bsz, length = p.shape[:2]
    a = p.new_zeros(bsz, length, 3, 3)
    if frame != "pca_yaw":
        a[..., 0, 0] = a[..., 1, 1] = 1.0
    else:
        c, s = _pca_yaw_cos_sin(p[..., 0], p[..., 1])
        a[..., 0, 0], a[..., 0, 1], a[..., 1, 0], a[..., 1, 1] = c, s, -s, c
    a[..., 2, 2] = 1.0
    return a.div_(scale_m)


def canonical_instance_points(points: Tensor, centroids: Tensor, frame: str) -> Tensor:
    """Centre (B, L, K, 3) points on their instance centroid (B, L, 3); for ``pca_yaw`` also yaw them so
    that the principal horizontal axis is +x (sign fixed by the third moment along it)."""
    p = points - centroids[:, :, None, :]
    if frame != "pca_yaw":
        return p
    x, y = p[..., 0], p[..., 1]
    c, s = _pca_yaw_cos_sin(x, y)
    xr = x * c[..., None] + y * s[..., None]
    yr = -x * s[..., None] + y * c[..., None]
    return torch.stack([xr, yr, p[..., 2]], -1)


_LOG2_E = 1.0 / math.log(2.0)


def distance_embedding(centroids: Tensor, dim: int, max_m: float) -> Tensor:
    """Gaussian RBF embedding of the pairwise centroid distances d_ij of (B, L, 3) centroids [m], laid out
    (B, L, dim, L) (for the batched product with the queries): exp(-(d_ij / s - g)^2 / 2) for g = 0..dim-1,
    s = max_m / (dim - 1), i.e. centres evenly on [0, max_m], width = their spacing. Invariant to any rigid
    motion of the scene."""
    step = max_m / max(dim - 1, 1)
    t = torch.cdist(centroids, centroids).div_(step)  # (B, L, L) distances in units of the spacing
    centres = torch.arange(dim, dtype=centroids.dtype, device=centroids.device)
    e = t[:, :, None, :] - centres[None, None, :, None]  # (B, L, dim, L)
    # exponents below -30 (values < 1e-13) are clamped: exp would return subnormal floats, which are slow
    if torch.is_grad_enabled():
        return torch.exp((-0.5 * e * e).clamp_min(-30.0))
    # inference: exp(x) = 2^(x log2 e); torch's float32 exp2 is ~4x faster than its exp on CPU (same values
    # to a few ulp: the one extra rounding of x log2 e is < 2e-6 relative at the clamp)
    return e.square_().mul_(-0.5 * _LOG2_E).clamp_min_(-30.0 * _LOG2_E).exp2_()


class PointMLP(nn.Module):
    """Shared per-point MLP (Linear+BN+ReLU per layer) followed by max pooling over the K points."""

    POINTS_PER_CHUNK = 16384

    def __init__(self, c_in: int, dims: list[int]) -> None:
        super().__init__()
        layers = []
        c = c_in
        for d in dims:
            layers.append(LinearBNAct(c, d, act="relu"))
            c = d
        self.layers = nn.ModuleList(layers)

    def forward(self, pts: Tensor, node_mask: Tensor) -> Tensor:
        """pts (B, L, K, C), node_mask (B, L) -> (B, L, dims[-1])."""
        pmask = node_mask[:, :, None].expand(pts.shape[:3])
        h = pts
        if self.training:
            for layer in self.layers:
                h = layer(h, pmask)
            return h.amax(2)
        # eval: BN folded into each Linear; max_k relu(W h_k + b) = relu(max_k (W h_k) + b), so the last
        # bias and ReLU run after pooling; instances go in chunks of ~POINTS_PER_CHUNK points so that the
        # activations stay in cache (the full (B*L*K, C) tensors are tens of MB)
        bsz, length, k, c = pts.shape
        return self.pooled_eval(pts.reshape(bsz * length, k, c)).view(bsz, length, -1)

    def pooled_eval(self, flat: Tensor, input_map: Tensor | None = None) -> Tensor:
        """Eval mode: (N, K, C) point sets -> (N, dims[-1]) pooled features; with ``input_map`` (N, C, C) the
        MLP sees M_n p instead of p for each set n, folded into a per-set first layer (W M_n)."""
        n_all, k, c = flat.shape
        folded = [layer.folded() for layer in self.layers]
        first_t: Tensor | None = None
        if input_map is not None:
            w0, _ = folded[0]
            first_t = torch.matmul(input_map.transpose(1, 2), w0.t())  # (N, C, C1) = (W M_n)^T
        step = max(1, self.POINTS_PER_CHUNK // k)
        outs = []
        for i in range(0, n_all, step):
            part = flat[i : i + step]
            n = part.shape[0]
            rest = folded
            if first_t is None:
                h = part.reshape(n * k, c)
            else:
                w_t = first_t[i : i + step]
                if len(folded) == 1:  # the first layer is the pooled one
                    outs.append(max_over_middle(torch.bmm(part, w_t)).add_(folded[0][1]).relu_())
                    continue
                h = torch.baddbmm(folded[0][1], part, w_t).relu_().view(n * k, -1)
                rest = folded[1:]
            for w, b in rest[:-1]:
                h = torch.addmm(b, h, w.t()).relu_()
            w, b = rest[-1]
            outs.append(max_over_middle(torch.mm(h, w.t()).view(n, k, -1)).add_(b).relu_())
        return torch.cat(outs, 0)


class ShapeBranch(nn.Module):
    """PointNet-like global shape feature of each instance (paper §III-B, eq. 3-4) with a 3x3 T-Net."""

    def __init__(self, cfg: MatchingConfig, out_dim: int) -> None:
        super().__init__()
        self.cfg = cfg
        self.tnet: PointMLP | None = None
        if cfg.tnet:
            self.tnet = PointMLP(3, list(cfg.tnet_dims))
            self.tnet_head = nn.Linear(cfg.tnet_dims[-1], 9)
            nn.init.normal_(self.tnet_head.weight, std=1e-3)  # near identity, but gradients reach the T-Net
            nn.init.zeros_(self.tnet_head.bias)
        self.mlp = PointMLP(3, list(cfg.shape_mlp_dims))
        self.head = nn.Linear(cfg.shape_mlp_dims[-1], out_dim)

    def forward(self, points: Tensor, centroids: Tensor, node_mask: Tensor) -> Tensor:
        """points (B, L, K, 3) absolute [m], centroids (B, L, 3) [m] -> (B, L, out_dim)."""
        k = points.shape[2]
        if k > self.cfg.shape_points:
            step = k / self.cfg.shape_points
            idx = (torch.arange(self.cfg.shape_points, device=points.device) * step).long()
            points = points[:, :, idx]
        if not self.training:
            return self._forward_eval(points, centroids, node_mask)
        p = canonical_instance_points(points, centroids, self.cfg.shape_frame) / self.cfg.shape_scale_m
        if self.tnet is not None:
            t = self.tnet_head(self.tnet(p, node_mask))  # (B, L, 9)
            h_mat = t.view(*t.shape[:2], 3, 3) + torch.eye(3, dtype=p.dtype, device=p.device)
            # p~^T = H p^T, written out (a batched 3x3 matmul per instance is slow on CPU)
            p = p[..., 0:1] * h_mat[:, :, None, :, 0] + p[..., 1:2] * h_mat[:, :, None, :, 1] + p[..., 2:3] * h_mat[:, :, None, :, 2]
        out = self.head(self.mlp(p, node_mask))
        return out.masked_fill(~node_mask[..., None], 0.0)

    def _forward_eval(self, points: Tensor, centroids: Tensor, node_mask: Tensor) -> Tensor:
        """Eval mode, the same function as training mode's: the canonical rotation / scale A and the T-Net's
        3x3 map H are folded into per-instance first layers (W A, W H A) instead of transforming every point."""
        bsz, length, k, _ = points.shape
        pc = (points - centroids[:, :, None, :]).reshape(bsz * length, k, 3)
        a = canonical_instance_transform(pc.view(bsz, length, k, 3), self.cfg.shape_frame, self.cfg.shape_scale_m)
        m = a.view(bsz * length, 3, 3)
        if self.tnet is not None:
            t = self.tnet_head(self.tnet.pooled_eval(pc, m))  # (B*L, 9)
            m = torch.matmul(t.view(-1, 3, 3) + torch.eye(3, dtype=pc.dtype, device=pc.device), m)
        out = self.head(self.mlp.pooled_eval(pc, m)).view(bsz, length, -1)
        if bool(node_mask.all()):
            return out
        return out.masked_fill(~node_mask[..., None], 0.0)


class AttentionLayer(nn.Module):
    """Attention of queries x (B, L, d) over a source set (B, S, d) (paper eq. 5-12).

    Self-attention: source = x (same scene); cross-attention: source = the other scene. q = W1 x + b1,
    [k; v] = [W2; W3] src + b, each of width a = ``inner_dim`` (default d; smaller is cheaper: the products
    with the L x S attention matrix scale with a). With ``residual`` the message is projected and added back with LayerNorm
    (and, with ``ffn``, a feed-forward block); without, the output is the plain weighted sum of values as in
    the paper. Padded sources get zero weight.
    """

    def __init__(self, dim: int, heads: int, residual: bool, ffn: bool = False, geo_dim: int = 0,
                 inner_dim: int | None = None) -> None:
        super().__init__()
        inner = dim if inner_dim is None else inner_dim
        if inner % heads or (not residual and inner != dim):
            raise ValueError(f"attention width {inner}: must be a multiple of the {heads} heads (and {dim} without residual)")
        self.heads = heads
        self.inner_dim = inner
        self.q = nn.Linear(dim, inner)
        self.kv = nn.Linear(dim, 2 * inner)
        self.geo: nn.Parameter | None = None
        if geo_dim:  # per head (dh, G): logit_ij += q_i^h W_h r_ij (query-dependent geometric term)
            self.geo = nn.Parameter(torch.randn(heads, inner // heads, geo_dim) / math.sqrt(geo_dim))
        self.residual = residual
        self.ffn: nn.Sequential | None = None
        if residual:
            self.proj = nn.Linear(inner, dim)
            self.norm1 = nn.LayerNorm(dim)
            if ffn:
                self.ffn = nn.Sequential(nn.Linear(dim, 2 * dim), nn.ReLU(), nn.Linear(2 * dim, dim))
                self.norm2 = nn.LayerNorm(dim)

    def project_query(self, x: Tensor) -> Tensor:
        """Queries (B, h, L, dh) of x (B, L, d), dh = inner_dim / h."""
        bsz, length, _ = x.shape
        return self.q(x).view(bsz, length, self.heads, self.inner_dim // self.heads).transpose(1, 2)

    def project_source(self, src: Tensor) -> tuple[Tensor, Tensor]:
        """Keys and values (B, h, S, dh) each of the source set src (B, S, d)."""
        bsz, s_len, _ = src.shape
        k, v = self.kv(src).view(bsz, s_len, 2, self.heads, self.inner_dim // self.heads).permute(2, 0, 3, 1, 4)
        return k, v

    def geo_query(self, q: Tensor) -> Tensor:
        """(B, L, h, G) queries of the geometric term, q W_h / sqrt(dh), for queries q (B, h, L, dh)."""
        assert self.geo is not None
        return torch.einsum("bhld,hdg->blhg", q, self.geo / math.sqrt(q.shape[-1]))

    def attend(self, x: Tensor, x_mask: Tensor, q: Tensor, k: Tensor, v: Tensor, src_mask: Tensor,
               geo: Tensor | None = None, geo_bias: Tensor | None = None) -> Tensor:
        """The layer's output for queries x (B, L, d) from projected q (B, h, L, dh) and a source's k, v
        (B, h, S, dh) (:meth:`project_query` / :meth:`project_source`, so a scene's projections can be cached).
        The geometric term comes from ``geo`` (B, L, G, S), or precomputed as ``geo_bias`` (B, h, L, S)."""
        bsz, length, _ = x.shape
        # softmax(q k^T / sqrt(dh) + bias) v; bias -1e9 on padded keys: exp underflows to exactly 0, and a
        # source without any real key still gives finite (uniform) weights instead of NaN. Without padding
        # (a single scene at inference) the mask is left out.
        bias: Tensor | None = None
        if self.training or not bool(src_mask.all()):
            bias = ((~src_mask).to(q.dtype) * -1e9)[:, None, None, :]
        if self.geo is not None:
            if geo_bias is None:
                if geo is None:
                    raise ValueError("this attention layer needs the pair embedding geo (B, L, G, S)")
                geo_bias = torch.matmul(self.geo_query(q), geo).transpose(1, 2)  # (B, L, h, S) -> (B, h, L, S)
            bias = geo_bias if bias is None else bias + geo_bias
        msg = F.scaled_dot_product_attention(q, k, v, attn_mask=bias)  # (B, h, L, dh)
        msg = msg.transpose(1, 2).reshape(bsz, length, self.inner_dim)
        if self.residual:
            out = self.norm1(x + self.proj(msg))
            if self.ffn is not None:
                out = self.norm2(out + self.ffn(out))
        else:
            out = msg
        if self.training or not bool(x_mask.all()):
            out = out.masked_fill(~x_mask[..., None], 0.0)
        return out

    def forward(self, x: Tensor, x_mask: Tensor, src: Tensor, src_mask: Tensor, geo: Tensor | None = None) -> Tensor:
        """x (B, L, d), src (B, S, d) with masks; ``geo`` (B, L, G, S): pair embedding for the geometric term
        (:func:`distance_embedding`; only for a layer built with ``geo_dim``)."""
        return self.attend(x, x_mask, self.project_query(x), *self.project_source(src), src_mask, geo)


def _pad_to(t: Tensor, length: int, dim: int, value: float | int | bool = 0) -> Tensor:
    extra = length - t.shape[dim]
    if extra <= 0:
        return t
    shape = list(t.shape)
    shape[dim] = extra
    return torch.cat([t, torch.full(shape, value, dtype=t.dtype, device=t.device)], dim)


def _stack_sides(x: InstanceBatch, y: InstanceBatch) -> InstanceBatch:
    """Both scenes of every pair in one (2B, L) batch, L = max(M, N), so shared weights run once."""
    length = max(x.max_instances, y.max_instances)
    k = max(x.neighbors.shape[2], y.neighbors.shape[2])

    def side(b: InstanceBatch) -> list[Tensor]:
        nb = _pad_to(_pad_to(b.neighbors, length, 1, -1), k, 2, -1)
        return [
            _pad_to(b.centroids_m, length, 1),
            _pad_to(b.one_hot, length, 1),
            _pad_to(b.points_m, length, 1),
            nb,
            _pad_to(b.mask, length, 1, False),
        ]

    return InstanceBatch(*(torch.cat([a, c], 0) for a, c in zip(side(x), side(y))))


class DeepSGM(nn.Module):
    """DeepSGM matcher network. ``forward(x, y)`` -> (B, M+1, N+1) log assignment (dustbin last).

    Args:
        cfg: matching configuration (architecture, ablation switches, Sinkhorn iterations).
        num_classes: C, the length of the one-hot class vectors.

    Construction only creates randomly initialised parameters (no IO, no weights).
    """

    def __init__(self, cfg: MatchingConfig, num_classes: int) -> None:
        super().__init__()
        self.cfg = cfg
        self.num_classes = num_classes
        dims = list(cfg.gcn_dims)
        self.dim = dims[-1]
        self.kinds: list[str] = []
        self.semantic_gcn = EdgeConvGCN(2 * num_classes, dims, cfg.gcn_aggregation)
        self.kinds.append("semantic")
        self.spatial_gcn: EdgeConvGCN | None = None
        if cfg.use_spatial_branch:
            edge_in = 6  # yaw_invariant: 6 features; raw: [o_i, o_i - o_j] = 3 + 3
            self.spatial_gcn = EdgeConvGCN(edge_in, dims, cfg.gcn_aggregation)
            self.kinds.append("spatial")
        self.shape_branch: ShapeBranch | None = None
        if cfg.use_shape_branch:
            self.shape_branch = ShapeBranch(cfg, self.dim)
            self.kinds.append("shape")
        self.geo_dim = cfg.distance_embedding_dim if cfg.self_attention_geometry == "distance" else 0
        self.self_attention = nn.ModuleDict()
        self.cross_attention = nn.ModuleDict()
        for kind in self.kinds:
            if cfg.use_self_attention:
                self.self_attention[kind] = AttentionLayer(self.dim, cfg.attention_heads, cfg.attention_residual, cfg.attention_ffn,
                                                           geo_dim=self.geo_dim, inner_dim=cfg.attention_dim)
            if cfg.use_cross_attention:
                self.cross_attention[kind] = AttentionLayer(self.dim, cfg.attention_heads, cfg.attention_residual, cfg.attention_ffn,
                                                            inner_dim=cfg.attention_dim)
        feat = self.dim * len(self.kinds)
        self.feature_dim = feat
        self.affinity = nn.Parameter(torch.eye(feat))
        self.dustbin = nn.Parameter(torch.tensor(1.0))

    # -- encoders ---------------------------------------------------------------------------------

    def encode(self, batch: InstanceBatch) -> dict[str, Tensor]:
        """Per-kind instance features before attention: {kind: (B, L, d)}."""
        mask, nb = batch.mask, batch.neighbors
        # inference on scenes without padding (every node real with k real neighbours): no masking needed
        full = not self.training and bool(mask.all()) and bool((nb >= 0).all())
        out: dict[str, Tensor] = {}
        out["semantic"] = self.semantic_gcn.forward_nodes(batch.one_hot, nb, mask, full)
        if self.spatial_gcn is not None:
            if self.cfg.spatial_features == "yaw_invariant":
                e = yaw_invariant_edge_input(batch.centroids_m, nb, self.cfg.coord_scale_m, full)
                out["spatial"] = self.spatial_gcn(e, nb, mask, full)
            else:
                out["spatial"] = self.spatial_gcn.forward_nodes(batch.centroids_m / self.cfg.coord_scale_m, nb, mask, full)
        if self.shape_branch is not None:
            out["shape"] = self.shape_branch(batch.points_m, batch.centroids_m, mask)
        return out

    def encode_scenes(self, batch: InstanceBatch) -> dict[str, Tensor]:
        """Per-kind features after self-attention, {kind: (B, L, d)}: everything that depends on one scene
        alone (encoders + self-attention), so a scene can be encoded once and matched against many."""
        enc = self.encode(batch)
        mask = batch.mask
        kinds = [k for k in self.kinds if k in self.self_attention]
        if not kinds:
            return enc
        if self._stackable(self.self_attention) and bool(mask.all()):
            return self._stacked_self_attention(enc, batch.centroids_m)
        layers = [self.self_attention[k] for k in kinds]
        q = [layer.project_query(enc[k]) for k, layer in zip(kinds, layers)]
        geo_bias: list[Tensor | None] = [None] * len(kinds)
        if self.geo_dim:
            # the geometric terms of all kinds in one batched product with the (B, L, G, S) embedding
            geo = distance_embedding(batch.centroids_m, self.geo_dim, self.cfg.distance_embedding_max_m)
            qg = torch.cat([layer.geo_query(qk) for layer, qk in zip(layers, q)], 2)  # (B, L, kinds*h, G)
            g = torch.matmul(qg, geo).transpose(1, 2)  # (B, kinds*h, L, S)
            geo_bias = list(torch.split(g, [layer.heads for layer in layers], 1))
        for kind, layer, qk, gb in zip(kinds, layers, q, geo_bias):  # each scene attends to itself
            f = enc[kind]
            enc[kind] = layer.attend(f, mask, qk, *layer.project_source(f), mask, geo_bias=gb)
        return enc

    def cross_features(self, ex: dict[str, Tensor], mask_x: Tensor, ey: dict[str, Tensor], mask_y: Tensor) -> tuple[Tensor, Tensor]:
        """Final features F_X (B, M, D), F_Y (B, N, D) from per-scene encodings (:meth:`encode_scenes`) of X
        (B, M, d per kind, mask (B, M)) and Y (B, N, d, mask (B, N)): cross-attention, then concatenation.

        Both directions run as one stacked (2B, L) call per kind (L = max(M, N), padding masked out)."""
        bsz, m, n = mask_x.shape[0], mask_x.shape[1], mask_y.shape[1]
        length = max(m, n)
        mask = torch.cat([_pad_to(mask_x, length, 1, False), _pad_to(mask_y, length, 1, False)], 0)
        swap = torch.cat([mask[bsz:], mask[:bsz]], 0)
        feats = []
        for kind in self.kinds:
            f = torch.cat([_pad_to(ex[kind], length, 1), _pad_to(ey[kind], length, 1)], 0)
            if kind in self.cross_attention:  # X attends to Y and Y to X, from the same (self) features
                f = self.cross_attention[kind](f, mask, torch.cat([f[bsz:], f[:bsz]], 0), swap)
            feats.append(f)
        out = torch.cat(feats, -1)
        return out[:bsz, :m], out[bsz:, :n]

    def features(self, x: InstanceBatch, y: InstanceBatch) -> tuple[Tensor, Tensor]:
        """Final instance features F_X (B, M, D) and F_Y (B, N, D) after attention, padded rows zero."""
        bsz, m, n = x.batch_size, x.max_instances, y.max_instances
        if y.batch_size != bsz:
            raise ValueError(f"batch sizes differ: {bsz} and {y.batch_size}")
        both = _stack_sides(x, y)  # rows [0, B) are the X scenes, [B, 2B) the Y scenes
        enc = self.encode_scenes(both)
        ex = {k: v[:bsz, :m] for k, v in enc.items()}
        ey = {k: v[bsz:, :n] for k, v in enc.items()}
        return self.cross_features(ex, both.mask[:bsz, :m], ey, both.mask[bsz:, :n])

    def scene_cache(self, batch: InstanceBatch) -> dict[str, Tensor]:
        """Inference cache of B scenes: per kind ``kind`` the features after self-attention (B, L, d) and, with
        cross-attention, their cross-attention query ``kind:q`` and key / value ``kind:k``, ``kind:v``
        (B, h, L, dh): everything of the network that depends on one scene alone."""
        enc = self.encode_scenes(batch)
        if self._stackable(self.cross_attention) and bool(batch.mask.all()):
            return self._stacked_cross_cache(enc)
        for kind in self.kinds:
            if kind in self.cross_attention:
                layer = self.cross_attention[kind]
                enc[f"{kind}:q"] = layer.project_query(enc[kind])
                enc[f"{kind}:k"], enc[f"{kind}:v"] = layer.project_source(enc[kind])
        return enc

    def cached_features(self, cx: dict[str, Tensor], mask_x: Tensor, cy: dict[str, Tensor], mask_y: Tensor) -> tuple[Tensor, Tensor]:
        """Final features F_X (B, M, D), F_Y (B, N, D) from two :meth:`scene_cache` results (same B); the same
        as :meth:`cross_features` on their features, without padding X and Y to one length."""
        if "stack:q" in cx and "stack:q" in cy and not self.training and bool(mask_x.all()) and bool(mask_y.all()):
            return self._stacked_cross_features(cx, cy)
        fx, fy = [], []
        for kind in self.kinds:
            a, b = cx[kind], cy[kind]
            if kind in self.cross_attention:
                layer = self.cross_attention[kind]
                a, b = (layer.attend(cx[kind], mask_x, cx[f"{kind}:q"], cy[f"{kind}:k"], cy[f"{kind}:v"], mask_y),
                        layer.attend(cy[kind], mask_y, cy[f"{kind}:q"], cx[f"{kind}:k"], cx[f"{kind}:v"], mask_x))
            fx.append(a)
            fy.append(b)
        return torch.cat(fx, -1), torch.cat(fy, -1)

    # -- inference fast path: the attention layers of all kinds as one stacked (kinds, ...) computation --------
    #
    # Same arithmetic as AttentionLayer per kind (projections, SDPA, residual, LayerNorm), but the kinds run as
    # one batch: one baddbmm per projection and one SDPA call instead of one each per kind. Only in eval mode,
    # with residual attention without FFN, an attention layer for every kind and no padding; otherwise the
    # per-kind code runs.

    def _stackable(self, layers: nn.ModuleDict) -> bool:
        return (not self.training and self.cfg.attention_residual and not self.cfg.attention_ffn
                and len(layers) == len(self.kinds) and all(k in layers for k in self.kinds))

    def _stacked_params(self, which: str) -> dict[str, Tensor]:
        """Weights of the ``which`` (self / cross) attention layers of all kinds stacked along a leading
        kinds axis, input projections [q | k | v] transposed for baddbmm: w_in (K, d, 3a), b_in (K, 1, 3a), w_out
        (K, a, d) for the attention width a, b_out / gamma / beta (K, 1, d), geo (K, h, dh, G) / sqrt(dh) or absent.
        Cached until one of these parameters changes (version counters and storage, as :meth:`LinearBNAct.folded`)."""
        layers = [(self.self_attention if which == "self" else self.cross_attention)[k] for k in self.kinds]
        # the tensors used below, listed directly (walking ``parameters()`` costs ~0.1 ms per call)
        params = [t for la in layers for t in (la.q.weight, la.q.bias, la.kv.weight, la.kv.bias, la.proj.weight,
                                                la.proj.bias, la.norm1.weight, la.norm1.bias, la.geo) if t is not None]
        try:
            key: tuple | None = tuple((t._version, t.data_ptr(), t.dtype, t.device) for t in params)  # type: ignore[union-attr]
        except RuntimeError:  # inference tensors have no version counter: do not cache
            key = None
        cache = self.__dict__.setdefault("_stack_cache", {})
        hit = cache.get(which)
        if key is not None and hit is not None and hit[0] == key:
            return hit[1]
        out = {
            "w_in": torch.stack([torch.cat([la.q.weight, la.kv.weight], 0).t() for la in layers]),
            "b_in": torch.stack([torch.cat([la.q.bias, la.kv.bias], 0) for la in layers])[:, None, :],
            "w_out": torch.stack([la.proj.weight.t() for la in layers]),
            "b_out": torch.stack([la.proj.bias for la in layers])[:, None, :],
            "gamma": torch.stack([la.norm1.weight for la in layers])[:, None, :],
            "beta": torch.stack([la.norm1.bias for la in layers])[:, None, :],
        }
        if layers[0].geo is not None:
            dh = layers[0].inner_dim // layers[0].heads
            out["geo"] = torch.stack([la.geo for la in layers]) / math.sqrt(dh)  # type: ignore[misc]
        if key is not None:
            cache[which] = (key, out)
        return out

    def _stacked_out(self, p: dict[str, Tensor], x: Tensor, msg: Tensor, eps: float) -> Tensor:
        """LayerNorm(x + proj(msg)) per kind for x, msg (K, R, d)."""
        y = torch.baddbmm(p["b_out"], msg, p["w_out"]).add_(x)
        return torch.addcmul(p["beta"], F.layer_norm(y, (y.shape[-1],), None, None, eps), p["gamma"])

    def _stacked_self_attention(self, enc: dict[str, Tensor], centroids_m: Tensor) -> dict[str, Tensor]:
        """Self-attention of every kind of B unpadded scenes; returns enc with each kind replaced by its
        output (views into one (K, B, L, d) tensor, kept under ``stack:feat``)."""
        p = self._stacked_params("self")
        kn = len(self.kinds)
        layer0 = self.self_attention[self.kinds[0]]
        h = layer0.heads
        x = torch.stack([enc[k] for k in self.kinds])  # (K, B, L, d)
        _, bsz, length, d = x.shape
        a = layer0.inner_dim
        dh = a // h
        qkv = torch.baddbmm(p["b_in"], x.view(kn, bsz * length, d), p["w_in"]).view(kn, bsz, length, 3, h, dh)
        q, k, v = (qkv[:, :, :, i].permute(0, 1, 3, 2, 4).reshape(kn * bsz, h, length, dh) for i in range(3))
        bias: Tensor | None = None
        if "geo" in p:
            geo = distance_embedding(centroids_m, self.geo_dim, self.cfg.distance_embedding_max_m)  # (B, L, G, S)
            qg = torch.einsum("kbhld,khdg->blkhg", q.view(kn, bsz, h, length, dh), p["geo"])
            # as one bmm over the B*L rows (torch.matmul on the 4-D operands is about twice as slow on CPU)
            g = torch.bmm(qg.reshape(bsz * length, kn * h, -1), geo.view(bsz * length, self.geo_dim, length))
            bias = g.view(bsz, length, kn, h, length).permute(2, 0, 3, 1, 4).reshape(kn * bsz, h, length, length)
        msg = F.scaled_dot_product_attention(q, k, v, attn_mask=bias)  # (K*B, h, L, dh)
        msg = msg.transpose(1, 2).reshape(kn, bsz * length, a)
        out = self._stacked_out(p, x.view(kn, bsz * length, d), msg, layer0.norm1.eps).view(kn, bsz, length, d)
        res = dict(enc)
        res["stack:feat"] = out
        for i, kind in enumerate(self.kinds):
            res[kind] = out[i]
        return res

    def _stacked_cross_cache(self, enc: dict[str, Tensor]) -> dict[str, Tensor]:
        """:meth:`scene_cache` entries of the stacked path: cross-attention q, k, v of every kind as
        (K*B, h, L, dh) under ``stack:q`` / ``stack:k`` / ``stack:v`` (per-kind views as ``kind:q`` ...)."""
        p = self._stacked_params("cross")
        kn = len(self.kinds)
        h = self.cross_attention[self.kinds[0]].heads
        x = enc.get("stack:feat")
        if x is None:
            x = torch.stack([enc[k] for k in self.kinds])
        _, bsz, length, d = x.shape
        dh = self.cross_attention[self.kinds[0]].inner_dim // h
        qkv = torch.baddbmm(p["b_in"], x.reshape(kn, bsz * length, d), p["w_in"]).view(kn, bsz, length, 3, h, dh)
        q, k, v = (qkv[:, :, :, i].permute(0, 1, 3, 2, 4).reshape(kn * bsz, h, length, dh) for i in range(3))
        out = dict(enc)
        out["stack:feat"], out["stack:q"], out["stack:k"], out["stack:v"] = x, q, k, v
        for i, kind in enumerate(self.kinds):
            sl = slice(i * bsz, (i + 1) * bsz)
            out[kind] = x[i]
            out[f"{kind}:q"], out[f"{kind}:k"], out[f"{kind}:v"] = q[sl], k[sl], v[sl]
        return out

    def _stacked_cross_features(self, cx: dict[str, Tensor], cy: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """Cross-attention of two stacked scene caches (same B, no padding) -> F_X (B, M, D), F_Y (B, N, D)."""
        p = self._stacked_params("cross")
        kn = len(self.kinds)
        eps = self.cross_attention[self.kinds[0]].norm1.eps
        xf, yf = cx["stack:feat"], cy["stack:feat"]  # (K, B, M, d), (K, B, N, d)
        _, bsz, m, d = xf.shape
        n = yf.shape[2]
        mx = F.scaled_dot_product_attention(cx["stack:q"], cy["stack:k"], cy["stack:v"])  # (K*B, h, M, dh)
        my = F.scaled_dot_product_attention(cy["stack:q"], cx["stack:k"], cx["stack:v"])
        a = self.cross_attention[self.kinds[0]].inner_dim
        msg = torch.cat([mx.transpose(1, 2).reshape(kn, bsz * m, a), my.transpose(1, 2).reshape(kn, bsz * n, a)], 1)
        x = torch.cat([xf.reshape(kn, bsz * m, d), yf.reshape(kn, bsz * n, d)], 1)
        out = self._stacked_out(p, x, msg, eps)  # (K, B*(M+N), d)
        ox = out[:, : bsz * m].reshape(kn, bsz, m, d).permute(1, 2, 0, 3).reshape(bsz, m, kn * d)
        oy = out[:, bsz * m :].reshape(kn, bsz, n, d).permute(1, 2, 0, 3).reshape(bsz, n, kn * d)
        return ox, oy

    def scores(self, fx: Tensor, fy: Tensor) -> Tensor:
        """Affinity A = F_X W F_Y^T / sqrt(D), (B, M, N)."""
        return torch.matmul(torch.matmul(fx, self.affinity), fy.transpose(1, 2)) / math.sqrt(self.feature_dim)

    def log_assignment(self, fx: Tensor, fy: Tensor, mask_x: Tensor, mask_y: Tensor, fast_sinkhorn: bool | None = None) -> Tensor:
        """Log assignment (B, M+1, N+1) from final features F_X (B, M, D), F_Y (B, N, D) and masks."""
        if fast_sinkhorn is None:
            fast_sinkhorn = not torch.is_grad_enabled()
        return log_sinkhorn(self.scores(fx, fy), self.dustbin, mask_x, mask_y, self.cfg.sinkhorn_iterations, fast=fast_sinkhorn)

    def forward(self, x: InstanceBatch, y: InstanceBatch, fast_sinkhorn: bool | None = None) -> Tensor:
        """Log assignment (B, M+1, N+1) of X's instances (rows) to Y's (columns), dustbin last, padding -inf.

        ``fast_sinkhorn`` defaults to True when gradients are disabled (inference) and False otherwise.
        """
        fx, fy = self.features(x, y)
        return self.log_assignment(fx, fy, x.mask, y.mask, fast_sinkhorn)
