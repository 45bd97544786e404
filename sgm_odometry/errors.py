"""Error hierarchy. Every message names the file or key involved and says what to do.

The CLI turns any :class:`SgmError` into exit code 2 and a single line on stderr.
"""

from __future__ import annotations


class SgmError(Exception):
    """Root of all errors the user can act on."""


class DataError(SgmError):
    """A data file (scan, labels, calib, times) is missing or malformed."""


class PoseFileError(DataError):
    """A trajectory file is malformed (wrong column count, NaN, not SE(3))."""


class ConfigError(SgmError):
    """A configuration file has unknown keys, wrong types or out-of-range values."""


class SimulationError(SgmError):
    """The simulator was asked for something it cannot do (unknown route, bad frame count, ...)."""


class EvaluationError(SgmError):
    """Trajectories cannot be compared (length mismatch, too short, unknown format, ...)."""


class RegistrationError(SgmError):
    """Registration could not produce a transform (too few instances, degenerate geometry)."""


class ModelError(SgmError):
    """Model weights are missing, incompatible or corrupt."""


class RunError(SgmError):
    """A run directory cannot be created, resumed or read."""
