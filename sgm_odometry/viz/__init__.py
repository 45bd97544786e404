"""Visualisation: the only package that imports rerun.

* :class:`FrameLogger` (protocol) and :class:`NullLogger` — light, never import rerun.
* :class:`RerunLogger` — writes an ``.rrd`` recording (imports rerun on first access of the name).
* :func:`make_logger` — a RerunLogger for a path, a NullLogger for None (``--no-rerun``).
* :mod:`sgm_odometry.viz.playback` — find a run's recording, open it in the rerun viewer, headless screenshots.
* :mod:`sgm_odometry.viz.recording_info` — read a recording back (entities, rows, frames).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from sgm_odometry.viz.protocol import FrameLogger, NullLogger

if TYPE_CHECKING:
    from sgm_odometry.config import VizConfig
    from sgm_odometry.viz.rerun_logger import RerunLogger

__all__ = ["FrameLogger", "NullLogger", "RerunLogger", "make_logger"]


def make_logger(
    path_rrd: Path | str | None,
    config: VizConfig | None = None,
    recording_name: str | None = None,
    spawn: bool = False,
    append: bool = False,
) -> FrameLogger:
    """A :class:`RerunLogger` writing ``path_rrd``, or a :class:`NullLogger` when ``path_rrd`` is None
    (``--no-rerun``; rerun is then never imported). Nothing is written until the first logged item.
    ``append``: a resumed run continues the recording in part files next to ``path_rrd``."""
    if path_rrd is None:
        return NullLogger()
    from sgm_odometry.viz.rerun_logger import RerunLogger

    return RerunLogger(path_rrd, config=config, recording_name=recording_name, spawn=spawn, append=append)


def __getattr__(name: str) -> Any:
    if name == "RerunLogger":
        from sgm_odometry.viz.rerun_logger import RerunLogger

        return RerunLogger
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
