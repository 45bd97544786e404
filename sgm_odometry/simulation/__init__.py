"""Procedural outdoor world + Velodyne HDL-64E simulator writing KITTI / SemanticKITTI layout.

Entry points: :func:`make_route` (built-in name or KITTI pose file), :class:`LidarSimulator` (frames on
demand, deterministic per seed), :func:`write_sequence` (KITTI layout on disk). open3d is imported only
when a scan is ray-cast.
"""

from __future__ import annotations

from pathlib import Path

from sgm_odometry.simulation.routes import BUILTIN_ROUTES, Route, builtin_route, kitti00_calib, route_from_pose_file, truncate
from sgm_odometry.simulation.sensor import HDL64E
from sgm_odometry.simulation.simulator import LidarSimulator, SimFrame, SimSettings
from sgm_odometry.simulation.writer import check_output, write_sequence


def make_route(name: str | None = None, poses_file: Path | str | None = None, frames: int | None = None,
               seed: int = 0) -> Route:
    """A built-in route by ``name`` or a KITTI pose file, cut to its first ``frames`` frames (None: all)."""
    from sgm_odometry.errors import SimulationError

    if (name is None) == (poses_file is None):
        raise SimulationError("give exactly one of a route name or a pose file")
    route = builtin_route(name, seed=seed) if name is not None else route_from_pose_file(poses_file)  # type: ignore[arg-type]
    return route if frames is None else truncate(route, frames)


__all__ = [
    "BUILTIN_ROUTES", "HDL64E", "LidarSimulator", "Route", "SimFrame", "SimSettings", "builtin_route",
    "check_output", "kitti00_calib", "make_route", "route_from_pose_file", "truncate", "write_sequence",
]
