"""Spherical projection of a LiDAR scan to an H x W range image and back (RangeNet++ style).

Rows follow the elevation angle linearly from ``fov_up_deg`` (row 0) to ``fov_down_deg`` (row H-1); columns
follow the azimuth, column 0 looking backwards (-x) and the forward direction (+x) in the middle column, the
azimuth decreasing to the right (clockwise seen from above, as the HDL-64E sweeps). Where several points fall
into one pixel the closest one is kept. Every point keeps its pixel (``rows``, ``cols``) for back-projection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

#: channel order of :attr:`RangeImage.image`
CHANNELS: tuple[str, ...] = ("range", "x", "y", "z", "intensity")


@dataclass(frozen=True)
class ProjectionParams:
    """Geometry of the range image.

    Attributes:
        height: rows H (64 for the HDL-64E).
        width: columns W.
        fov_up_deg: elevation of the top edge [deg] (HDL-64E: +3).
        fov_down_deg: elevation of the bottom edge [deg] (HDL-64E: -25).
        min_range_m: closer points are left out of the image (they still get a label by back-projection).
    """

    height: int = 64
    width: int = 1024
    fov_up_deg: float = 3.0
    fov_down_deg: float = -25.0
    min_range_m: float = 0.5


@dataclass(frozen=True)
class RangeImage:
    """A projected scan.

    Attributes:
        image: (5, H, W) float32 channels range [m], x, y, z [m], intensity in the LiDAR frame; 0 where empty.
        mask: (H, W) bool, True where a point was projected.
        rows: (N,) int64 row of every input point (clipped into the image).
        cols: (N,) int64 column of every input point.
        ranges_m: (N,) float32 range of every input point.
        pixel_point: (H, W) int64 index of the input point shown in each pixel, -1 where empty.
    """

    image: NDArray[np.float32]
    mask: NDArray[np.bool_]
    rows: NDArray[np.int64]
    cols: NDArray[np.int64]
    ranges_m: NDArray[np.float32]
    pixel_point: NDArray[np.int64]


def pixel_coordinates(points: NDArray[np.floating], params: ProjectionParams) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float32]]:
    """(rows, cols, ranges_m) of (N, >=3) points [m] in the LiDAR frame; rows/cols clipped into the image."""
    x = np.ascontiguousarray(points[:, 0], dtype=np.float32)
    y = np.ascontiguousarray(points[:, 1], dtype=np.float32)
    z = np.ascontiguousarray(points[:, 2], dtype=np.float32)
    r = np.sqrt(x * x + y * y + z * z)
    down = np.float32(np.deg2rad(params.fov_down_deg))
    fov = np.float32(np.deg2rad(params.fov_up_deg)) - down
    yaw = np.arctan2(y, x)
    pitch = np.arcsin(np.clip(z / np.maximum(r, np.float32(1e-6)), np.float32(-1.0), np.float32(1.0)))
    u = np.float32(0.5 * params.width) - yaw * np.float32(0.5 * params.width / np.pi)
    v = (np.float32(1.0) - (pitch - down) / fov) * np.float32(params.height)
    # truncation of the non-negative values is floor; int32 min/max is much cheaper than np.clip on int64
    cols = np.minimum(np.maximum(u, np.float32(0.0)).astype(np.int32), params.width - 1).astype(np.int64)
    rows = np.minimum(np.maximum(v, np.float32(0.0)).astype(np.int32), params.height - 1).astype(np.int64)
    return rows, cols, r


def project(points: NDArray[np.floating], params: ProjectionParams | None = None) -> RangeImage:
    """Project (N, 4) points (x, y, z [m], intensity, LiDAR frame) to a range image; closest point per pixel wins."""
    p = params or ProjectionParams()
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] < 4:
        raise ValueError(f"points must be (N, 4), got {pts.shape}")
    rows, cols, r = pixel_coordinates(pts, p)
    from sgm_odometry.segmentation._kernels import closest_point_per_pixel, fill_image

    pixel_point = closest_point_per_pixel(rows, cols, r, float(p.min_range_m), p.height, p.width)
    mask = pixel_point >= 0
    image = fill_image(pts, r, pixel_point)
    return RangeImage(image=image, mask=mask, rows=rows, cols=cols, ranges_m=r, pixel_point=pixel_point)


def project_labels(labels: NDArray[np.integer], rimg: RangeImage, fill: int = 0) -> NDArray[np.int64]:
    """(H, W) int64 label of the point shown in each pixel of ``rimg`` (``fill`` where empty); labels is (N,)."""
    out = np.full(rimg.mask.shape, fill, dtype=np.int64)
    out[rimg.mask] = np.asarray(labels)[rimg.pixel_point[rimg.mask]]
    return out


def range_second_difference(range_m: NDArray[np.floating], valid: NDArray[np.bool_],
                            axis: int = -1) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """``r[i] - (r[i-1] + r[i+1]) / 2`` [m] along ``axis`` of a (..., H, W) range image (-1: along the rows, the
    laser rings; -2: across them), and where it is defined (the pixel and both neighbours ``valid``; never at
    the first and last index). Both (..., H, W); the difference is 0 where undefined.
    """
    r = np.moveaxis(np.asarray(range_m, dtype=np.float32), axis, -1)
    m = np.moveaxis(np.asarray(valid, dtype=bool), axis, -1)
    d2 = np.zeros(r.shape, dtype=np.float32)
    ok = np.zeros(r.shape, dtype=bool)
    ok[..., 1:-1] = m[..., 1:-1] & m[..., :-2] & m[..., 2:]
    d2[..., 1:-1] = np.where(ok[..., 1:-1], r[..., 1:-1] - np.float32(0.5) * (r[..., :-2] + r[..., 2:]), np.float32(0.0))
    return np.moveaxis(d2, -1, axis), np.moveaxis(ok, -1, axis)
