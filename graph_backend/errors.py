"""Errors raised by the pose-graph backend.

``graph_backend`` stands apart from ``sgm_odometry`` (it must not import it), so it has its own root
error. Callers in ``sgm_odometry`` may catch :class:`GraphBackendError` and re-raise their own type.
"""

from __future__ import annotations


class GraphBackendError(ValueError):
    """The pose graph was given something it cannot use (unknown key, bad shape, non-SE(3) matrix, ...)."""
