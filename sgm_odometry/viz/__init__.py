"""Visualisation: the only package that imports rerun.

* :class:`FrameLogger` (protocol) and :class:`NullLogger` — light, never import rerun.
* :class:`RerunLogger` — writes an ``.rrd`` recording (imports rerun on first access of the name).
* :mod:`sgm_odometry.viz.playback` — find a run's recording, open it in the rerun viewer, headless screenshots.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from sgm_odometry.viz.protocol import FrameLogger, NullLogger

if TYPE_CHECKING:
    from sgm_odometry.viz.rerun_logger import RerunLogger

__all__ = ["FrameLogger", "NullLogger", "RerunLogger"]


def __getattr__(name: str) -> Any:
    if name == "RerunLogger":
        from sgm_odometry.viz.rerun_logger import RerunLogger

        return RerunLogger
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
