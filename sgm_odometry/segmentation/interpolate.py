"""Weight-space interpolation of two segmenter weights files of one network (WiSE-FT, Wortsman et al. 2022).

A network fine-tuned from another stays in the same basin of the loss, and the straight line between the two
weight vectors holds networks as good as either on the fine-tuning data that keep more of the starting network's
robustness to other data. Here the starting network is the shipped segmenter and the other data are real scans:
longer fine-tuning on the simulator raises the simulated scores and lowers the real ones (model card, v15).

``theta = (1 - alpha) * theta_a + alpha * theta_b`` for every floating-point tensor (weights and BatchNorm running
statistics); integer buffers (BatchNorm's step counters) come from ``b``. Both files must share the network spec,
the projection, the input normalisation and the intensity reference, as a fine-tune of ``a`` into ``b`` does.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sgm_odometry.errors import ModelError
from sgm_odometry.segmentation.projection import ProjectionParams
from sgm_odometry.segmentation.segmenter import load_weights, save_weights, weights_intensity_reference

#: metadata entries that must agree between the two files
_SHARED = ("spec", "projection", "channel_mean", "channel_std")


def interpolate_weights(path_a: Path | str, path_b: Path | str, alpha: float, out_path: Path | str) -> Path:
    """Write ``(1 - alpha) * a + alpha * b`` to ``out_path``; raises ModelError when the files do not match.

    Args:
        path_a, path_b: segmenter weights files (``b`` fine-tuned from ``a``).
        alpha: position on the line, 0 (``a``) .. 1 (``b``).
        out_path: the weights file written (metadata: ``b``'s, with ``extra.interpolated`` = {a, b, alpha, val_a,
            val_b}: the two files' validation figures; ``extra.val`` is None, the mixture is not validated here).
    """
    if not 0.0 <= alpha <= 1.0:
        raise ModelError(f"alpha {alpha}: between 0 (the first file) and 1 (the second)")
    model_a, meta_a = load_weights(path_a)
    model_b, meta_b = load_weights(path_b)
    for key in _SHARED:
        if meta_a.get(key) != meta_b.get(key):
            raise ModelError(f"{path_a} and {path_b} differ in {key}; interpolate a network with its own fine-tune")
    ref_a, bins_a = weights_intensity_reference(meta_a, path_a)
    ref_b, bins_b = weights_intensity_reference(meta_b, path_b)
    same_ref = (ref_a is None and ref_b is None) or (ref_a is not None and ref_b is not None
                                                    and np.array_equal(ref_a, ref_b) and bins_a == bins_b)
    if not same_ref:
        raise ModelError(f"{path_a} and {path_b} differ in their intensity reference; interpolate a network with its "
                         "own fine-tune")
    sa, sb = model_a.state_dict(), model_b.state_dict()
    mixed = {k: ((1.0 - alpha) * sa[k] + alpha * sb[k]) if sb[k].is_floating_point() else sb[k].clone() for k in sb}
    model_b.load_state_dict(mixed)
    extra: dict[str, Any] = dict(meta_b.get("extra", {}))
    # the validation figures of a and b are not the mixture's: kept under "interpolated", "val" is left empty
    extra["interpolated"] = {"a": str(path_a), "b": str(path_b), "alpha": float(alpha),
                             "val_a": meta_a.get("extra", {}).get("val"), "val_b": extra.get("val")}
    extra["val"] = None
    extra["summary"] = f"{1.0 - alpha:.2f} x ({meta_a.get('extra', {}).get('summary', path_a)}) + {alpha:.2f} x " \
                       f"({meta_b.get('extra', {}).get('summary', path_b)})"
    norm = meta_b.get("intensity_normalisation") or {"mode": "none"}
    return save_weights(out_path, model_b, ProjectionParams(**meta_b["projection"]), meta_b["channel_mean"],
                        meta_b["channel_std"], extra, intensity_reference=ref_b, intensity_bins=bins_b,
                        intensity_mode=str(norm.get("mode", "quantile")) if ref_b is not None else "quantile")
