"""Back-projection of range-image labels to every point with a kNN clean-up (as RangeNet++ does).

A range image shows one point per pixel; the other points of a pixel, and points on object boundaries where
the network's output is blurred, would inherit a wrong label. For each point the ``window`` x ``window``
pixel neighbourhood around its own pixel (wrapping around the azimuth) is searched for the ``k`` pixels whose
range is closest to the point's range; pixels farther than ``cutoff_m`` in range do not vote. The point takes
the majority label of the voters, or its own pixel's label when none is close enough.

``all_points=False`` (the default, about 10x cheaper on the CPU) votes only for the points whose range differs
from the point their pixel shows by more than ``cutoff_m`` (hidden points of another surface: the shown point
and points on the same surface keep the pixel's label, which is what the vote would give them in most cases).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray


@dataclass(frozen=True)
class KnnParams:
    """kNN clean-up settings.

    Attributes:
        window: odd side of the pixel neighbourhood searched (RangeNet++: 5).
        k: voting neighbours (RangeNet++: 5).
        cutoff_m: neighbours farther than this in range do not vote (RangeNet++: 1.0).
        all_points: every point votes (RangeNet++); False: only points farther than ``cutoff_m`` in range
            from the point their pixel shows.
    """

    window: int = 5
    k: int = 5
    cutoff_m: float = 1.0
    all_points: bool = False


def knn_labels(range_image: NDArray[np.floating], label_image: NDArray[np.integer], rows: NDArray[np.integer],
               cols: NDArray[np.integer], ranges_m: NDArray[np.floating], n_classes: int,
               params: KnnParams | None = None, pixel_point: NDArray[np.integer] | None = None) -> NDArray[np.int64]:
    """(N,) label per point.

    Args:
        range_image: (H, W) range [m] of the point each pixel shows, <= 0 where empty.
        label_image: (H, W) predicted label per pixel (0..n_classes-1).
        rows, cols: (N,) pixel of each point.
        ranges_m: (N,) range of each point [m].
        n_classes: number of labels.
        params: kNN settings.
        pixel_point: unused (kept for call compatibility).
    """
    p = params or KnnParams()
    if p.window % 2 != 1 or p.window < 1:
        raise ValueError("window must be a positive odd number")
    h, w = range_image.shape
    rows_t = torch.as_tensor(np.asarray(rows, dtype=np.int64))
    cols_t = torch.as_tensor(np.asarray(cols, dtype=np.int64))
    lab_img = torch.as_tensor(np.asarray(label_image, dtype=np.int64))
    own = lab_img[rows_t, cols_t]
    if rows_t.numel() == 0:
        return own.numpy()
    r_img = torch.as_tensor(np.asarray(range_image, dtype=np.float32))
    pt_r = torch.as_tensor(np.asarray(ranges_m, dtype=np.float32))
    if p.all_points:
        todo = torch.arange(rows_t.numel())
    else:
        todo = torch.nonzero((pt_r - r_img[rows_t, cols_t]).abs() > p.cutoff_m, as_tuple=False).squeeze(1)
        if todo.numel() == 0:
            return own.numpy()
    r_img = torch.where(r_img > 0, r_img, torch.full_like(r_img, float("inf")))
    half = p.window // 2
    # pad rows with empty pixels, wrap columns around the azimuth
    padded = torch.nn.functional.pad(r_img[None, None], (half, half, 0, 0), mode="circular")[0, 0]
    padded = torch.nn.functional.pad(padded, (0, 0, half, half), value=float("inf"))
    lab_pad = torch.nn.functional.pad(lab_img[None, None].float(), (half, half, 0, 0), mode="circular")[0, 0]
    lab_pad = torch.nn.functional.pad(lab_pad, (0, 0, half, half), value=0.0).long()
    wp = w + 2 * half
    dr, dc = torch.meshgrid(torch.arange(p.window), torch.arange(p.window), indexing="ij")
    offs = (dr * wp + dc).reshape(-1)  # (S*S,)
    base = rows_t[todo] * wp + cols_t[todo]  # top-left of each point's window in the padded image
    idx = base[:, None] + offs[None, :]  # (M, S*S)
    nb_r = padded.reshape(-1)[idx]
    dist = (nb_r - pt_r[todo][:, None]).abs()
    k = min(p.k, dist.shape[1])
    d_k, j_k = torch.topk(dist, k, dim=1, largest=False, sorted=False)
    lab_k = lab_pad.reshape(-1)[torch.gather(idx, 1, j_k)]
    vote = (d_k <= p.cutoff_m).float()
    counts = torch.zeros(todo.numel(), n_classes)
    counts.scatter_add_(1, lab_k, vote)
    best = counts.argmax(dim=1)
    has = counts.sum(dim=1) > 0
    out = own.clone()
    out[todo] = torch.where(has, best, own[todo])
    return out.numpy()
