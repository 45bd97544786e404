"""glibc malloc thresholds for a process that runs torch inference per scan (set by the CLI).

torch's CPU allocator takes every tensor from ``malloc``. glibc serves blocks above its mmap threshold
(128 KiB at start, raised on the fly to at most 32 MiB) with a fresh ``mmap``, and it gives free memory
at the top of the heap back to the OS once more than the trim threshold is free. The matcher's activations are
0.2-3 MB per tensor (200 instances x 128 points x 32 channels is 3.3 MB), so with the defaults much of each
call's memory is returned to the OS and faulted in again, page by page, in the next call. Fixed thresholds of
32 MiB (mmap) and 64 MiB (trim) keep those pages in the heap: DeepSGM's pair inference at 200 instances goes
from ~22 to ~19 ms on one core (``sgm-odometry bench matcher`` reports which setting it ran with). The cost is
up to 64 MiB of free heap kept by the process.

This changes the whole process, so the library never does it on its own: the CLI calls
:func:`tune_malloc` at start (``sgm-odometry --no-malloc-tuning`` leaves glibc's defaults), and a program that
embeds the library may call it too. Other C libraries (musl, macOS) are left alone.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger(__name__)

#: glibc's mallopt parameter numbers (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3

MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
TRIM_THRESHOLD_BYTES = 64 * 1024 * 1024


def tune_malloc(mmap_threshold_bytes: int = MMAP_THRESHOLD_BYTES, trim_threshold_bytes: int = TRIM_THRESHOLD_BYTES) -> bool:
    """Set glibc's mmap and trim thresholds for this process; True where applied, False without glibc.

    Raises:
        ValueError: a threshold below 128 KiB or above 1 GiB, or a trim threshold below the mmap threshold.
    """
    lo, hi = 128 * 1024, 1024**3
    if not (lo <= mmap_threshold_bytes <= hi and lo <= trim_threshold_bytes <= hi):
        raise ValueError(f"malloc thresholds must lie in [{lo}, {hi}] bytes")
    if trim_threshold_bytes < mmap_threshold_bytes:
        raise ValueError("the trim threshold must not be below the mmap threshold")
    libc = _glibc()
    if libc is None:
        return False
    ok = bool(libc.mallopt(_M_MMAP_THRESHOLD, mmap_threshold_bytes)) and bool(libc.mallopt(_M_TRIM_THRESHOLD, trim_threshold_bytes))
    log.debug("glibc malloc: mmap threshold %d B, trim threshold %d B (%s)", mmap_threshold_bytes, trim_threshold_bytes,
              "set" if ok else "refused")
    return ok


def _glibc() -> ctypes.CDLL | None:
    """The process's C library when it is glibc (has ``gnu_get_libc_version`` and ``mallopt``), else None."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.gnu_get_libc_version  # noqa: B018  (glibc only)
        libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
        libc.mallopt.restype = ctypes.c_int
    except (OSError, AttributeError):
        return None
    return libc
