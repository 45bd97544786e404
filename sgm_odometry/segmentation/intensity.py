"""Per-scan intensity normalisation by histogram matching (``segmentation.intensity_normalisation: quantile``).

LiDAR intensity (reflectance) has a sensor- and calibration-specific distribution: the simulator's is narrower
than real KITTI's (percentiles 5/25/50/75/95 of sim .15/.22/.28/.33/.42, real 07/000000 0/.23/.31/.37/.52), and
a network that leans on intensity then mislabels real scans. Histogram matching maps each scan's intensities
monotonically onto a fixed reference distribution (the training data's), so the network sees the same
intensity distribution at training and inference time, whatever the sensor's scale or offset.

The mapping works on the valid pixels of a range image (the closest point of each pixel, exactly what the
network sees), identically in training (:mod:`~sgm_odometry.segmentation.training`) and inference
(:class:`~sgm_odometry.segmentation.segmenter.Segmenter`):

1. the scan's empirical CDF from a ``bins``-bin histogram over [min, max] of its intensities (O(N), no sort);
   every value gets the CDF at the middle of its bin, ``(count below its bin + count in its bin / 2) / N``,
   so tied values (real KITTI intensities are quantised to 0.01) share the mid-rank;
2. the reference quantile function (``reference``, Q values at levels ``linspace(0, 1, Q)``) at that level,
   by linear interpolation.

The map is non-decreasing in the input, invariant to any increasing affine change of the input, and close to
the identity on a scan that already follows the reference distribution (up to the bin resolution).

Mode ``quantile_running`` matches the *sensor's* distribution instead of each scan's: the scan's quantile
function is averaged into a running estimate (the mean of the quantile functions of the last ``window`` scans,
an exponential average once more were seen; the Wasserstein barycentre of their distributions) and the scan is
mapped through that estimate (:class:`RunningIntensityMatcher`). A per-scan match also removes what the
scene's make-up says through intensity (a scan full of vegetation gets its intensities lowered); the running
estimate converges to the sensor's calibration, which is what differs between the simulator and a real
HDL-64E. The first scan of a run is matched on its own. In training (sequences of one simulated sensor) the
estimate is the mean quantile function of each cached sequence, which is close to the identity.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: normalisation modes accepted by ``segmentation.intensity_normalisation``
MODES: tuple[str, ...] = ("none", "quantile", "quantile_running")
#: number of reference quantiles stored in a weights file (levels 0, 0.01, ..., 1)
N_REFERENCE_QUANTILES = 101
#: histogram bins of a scan's CDF
DEFAULT_BINS = 1024


def reference_quantiles(values: NDArray[np.floating], n: int = N_REFERENCE_QUANTILES) -> NDArray[np.float32]:
    """(n,) float32 quantiles at levels ``linspace(0, 1, n)`` of the intensities ``values`` (any shape)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        raise ValueError("reference_quantiles needs at least one intensity value")
    return np.quantile(v, np.linspace(0.0, 1.0, int(n))).astype(np.float32)


def match_intensities(values: NDArray[np.floating], reference: NDArray[np.floating],
                      bins: int = DEFAULT_BINS) -> NDArray[np.float32]:
    """(N,) float32 intensities of one scan mapped onto the ``reference`` (Q,) quantiles (see the module docstring).

    A scan whose intensities are all equal maps to the reference median.
    """
    v = np.asarray(values, dtype=np.float32).ravel()
    ref = np.asarray(reference, dtype=np.float32).ravel()
    if v.size == 0:
        return v.copy()
    lo, hi = float(v.min()), float(v.max())
    if not hi > lo:
        return np.full(v.shape, np.interp(0.5, np.linspace(0.0, 1.0, ref.size), ref), dtype=np.float32)
    scale = np.float32(bins / (hi - lo))
    b = np.minimum(((v - np.float32(lo)) * scale).astype(np.int32), bins - 1)
    counts = np.bincount(b, minlength=bins).astype(np.float32)
    mid_cdf = (np.cumsum(counts) - np.float32(0.5) * counts) * np.float32(1.0 / v.size)
    levels = np.linspace(0.0, 1.0, ref.size, dtype=np.float32)
    # map the (bins,) mid-bin CDF through the reference once, then gather per value
    bin_value = np.interp(mid_cdf, levels, ref).astype(np.float32)
    return bin_value[b]


def normalise_image_intensity(image: NDArray[np.floating], reference: NDArray[np.floating] | None,
                              bins: int = DEFAULT_BINS, source: NDArray[np.floating] | None = None) -> NDArray[np.floating]:
    """Range image(s) (..., 5, H, W) with channel 4 (intensity) histogram-matched per image over its valid pixels.

    Valid pixels are those with range (channel 0) > 0; empty pixels stay 0. ``reference`` None returns
    ``image`` unchanged (mode ``none``). ``source`` (Q,): map through this quantile function (the sequence's,
    mode quantile_running) instead of each image's own distribution. Returns a new float32 array otherwise.
    """
    if reference is None:
        return image
    img = np.array(image, dtype=np.float32, copy=True)
    flat = img.reshape(-1, *img.shape[-3:])
    for k in range(flat.shape[0]):
        valid = flat[k, 0] > 0
        if valid.any():
            flat[k, 4][valid] = (match_intensities(flat[k, 4][valid], reference, bins) if source is None
                                 else _map_binned(flat[k, 4][valid], source, reference, bins))
    return img


def _histogram(v: NDArray[np.float32], bins: int) -> tuple[NDArray[np.int32], NDArray[np.float64], float, float]:
    """(bin of each value, (bins+1,) CDF at the bin edges, lo, hi) of non-constant values over [min, max]."""
    lo, hi = float(v.min()), float(v.max())
    b = np.minimum(((v - np.float32(lo)) * np.float32(bins / (hi - lo))).astype(np.int32), bins - 1)
    cdf = np.concatenate([[0.0], np.cumsum(np.bincount(b, minlength=bins)) / v.size])
    return b, cdf, lo, hi


def _quantiles_from_cdf(cdf: NDArray[np.float64], lo: float, hi: float, n: int) -> NDArray[np.float32]:
    # the inverse CDF: on a plateau of cdf (empty bins) np.interp takes the first edge, which is fine here
    return np.interp(np.linspace(0.0, 1.0, n), cdf, np.linspace(lo, hi, cdf.size)).astype(np.float32)


def scan_quantiles(values: NDArray[np.floating], n: int, bins: int = DEFAULT_BINS) -> NDArray[np.float32]:
    """(n,) quantiles at levels ``linspace(0, 1, n)`` of one scan's intensities from a ``bins``-bin histogram (O(N))."""
    v = np.asarray(values, dtype=np.float32).ravel()
    if v.size == 0:
        raise ValueError("scan_quantiles needs at least one intensity value")
    if not float(v.max()) > float(v.min()):
        return np.full(n, float(v.min()), dtype=np.float32)
    _, cdf, lo, hi = _histogram(v, bins)
    return _quantiles_from_cdf(cdf, lo, hi, n)


def map_through_quantiles(values: NDArray[np.floating], source: NDArray[np.floating],
                          reference: NDArray[np.floating]) -> NDArray[np.float32]:
    """(N,) values mapped from the ``source`` (Q,) quantile function onto the ``reference`` (Q',) one.

    Each value's level is the source CDF at it (linear between the source quantiles; a value on a run of
    equal quantiles gets the middle of that run), then the reference quantile at that level. Non-decreasing.
    """
    v = np.asarray(values, dtype=np.float32).ravel()
    src = np.maximum.accumulate(np.asarray(source, dtype=np.float32).ravel())
    ref = np.asarray(reference, dtype=np.float32).ravel()
    lv = np.linspace(0.0, 1.0, src.size, dtype=np.float32)
    lo = np.interp(v, src, lv)  # first level of a run of equal quantiles
    hi = np.interp(-v, -src[::-1], lv[::-1])  # last level of it
    return np.interp(np.float32(0.5) * (lo + hi), np.linspace(0.0, 1.0, ref.size, dtype=np.float32), ref).astype(np.float32)


def _map_binned(v: NDArray[np.float32], source: NDArray[np.floating], reference: NDArray[np.floating],
                bins: int) -> NDArray[np.float32]:
    """:func:`map_through_quantiles` evaluated at the centres of ``bins`` bins over [min, max] of ``v`` (cheaper)."""
    lo, hi = float(v.min()), float(v.max())
    if not hi > lo:
        return map_through_quantiles(v, source, reference)
    b = np.minimum(((v - np.float32(lo)) * np.float32(bins / (hi - lo))).astype(np.int32), bins - 1)
    centres = (lo + (np.arange(bins) + 0.5) * ((hi - lo) / bins)).astype(np.float32)
    return map_through_quantiles(centres, source, reference)[b]


class RunningIntensityMatcher:
    """Histogram matching against a running estimate of the sensor's intensity distribution (mode quantile_running).

    Args:
        reference: (Q,) reference quantiles (the training data's).
        window: the estimate is the mean quantile function of up to this many scans (then an exponential average).
        bins: histogram bins of each scan's quantile estimate.
    """

    def __init__(self, reference: NDArray[np.floating], window: int = 200, bins: int = DEFAULT_BINS) -> None:
        self.reference = np.asarray(reference, dtype=np.float32)
        self.window = max(1, int(window))
        self.bins = int(bins)
        self.scans_seen = 0
        self.quantiles: NDArray[np.float32] | None = None

    def reset(self) -> None:
        """Forget the estimate (a new sensor / recording)."""
        self.scans_seen = 0
        self.quantiles = None

    def __call__(self, values: NDArray[np.floating]) -> NDArray[np.float32]:
        """(N,) intensities of the next scan, matched; updates the estimate with this scan first.

        Values are mapped per histogram bin (the bin's centre; ``bins`` bins over the scan's [min, max]).
        """
        v = np.asarray(values, dtype=np.float32).ravel()
        if v.size == 0:
            return v.copy()
        const = not float(v.max()) > float(v.min())
        if const:
            q = np.full(self.reference.size, float(v[0]), dtype=np.float32)
        else:
            _, cdf, lo, hi = _histogram(v, self.bins)
            q = _quantiles_from_cdf(cdf, lo, hi, self.reference.size)
        self.scans_seen += 1
        if self.quantiles is None:
            self.quantiles = q
        else:
            self.quantiles = self.quantiles + (q - self.quantiles) / np.float32(min(self.scans_seen, self.window))
        return _map_binned(v, self.quantiles, self.reference, self.bins)


def sequence_quantiles(images: NDArray[np.floating], n: int, bins: int = DEFAULT_BINS) -> NDArray[np.float32]:
    """(n,) mean quantile function of the intensities of range images (F, 5, H, W) (valid pixels of each)."""
    qs = [scan_quantiles(im[4][im[0] > 0], n, bins) for im in np.asarray(images, dtype=np.float32) if (im[0] > 0).any()]
    if not qs:
        raise ValueError("sequence_quantiles: no valid pixels")
    return np.mean(qs, axis=0).astype(np.float32)
