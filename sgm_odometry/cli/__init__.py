"""The ``sgm-odometry`` command line: the only place that prints results or exits.

Each command lives in its own module under ``sgm_odometry.cli`` and is imported only when it runs, so
``sgm-odometry --help`` stays fast (no torch, open3d or rerun import).
"""

from sgm_odometry.cli.app import main

__all__ = ["main"]
