"""glibc malloc tuning (:mod:`sgm_odometry.malloc_tuning`) and the CLI switch that applies it."""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

from sgm_odometry.cli.app import build_parser
from sgm_odometry.malloc_tuning import _glibc, tune_malloc


@pytest.mark.parametrize(("mmap_b", "trim_b"), [(1024, 64 << 20), (32 << 20, 2 << 30), (64 << 20, 32 << 20)])
def test_tune_malloc_rejects_bad_thresholds(mmap_b: int, trim_b: int) -> None:
    with pytest.raises(ValueError, match="threshold"):
        tune_malloc(mmap_b, trim_b)


_PROBE = """
import ctypes, sys
from sgm_odometry.malloc_tuning import tune_malloc
if sys.argv[1] == "tune":
    assert tune_malloc()
class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks",
                                              "uordblks", "fordblks", "keepcost")]
libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MallInfo2
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
before = libc.mallinfo2().hblks
block = libc.malloc(4 << 20)
print(libc.mallinfo2().hblks - before)
"""


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only")
@pytest.mark.parametrize(("mode", "mmapped"), [("tune", "0"), ("default", "1")])
def test_tuned_malloc_serves_megabyte_blocks_from_the_heap(mode: str, mmapped: str) -> None:
    # a fresh process each: glibc's defaults serve a first 4 MiB block by mmap (a page fault per page on first
    # use, unmapped again on free); with the CLI's thresholds it comes from the heap
    assert _glibc() is not None
    out = subprocess.run([sys.executable, "-c", _PROBE, mode], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == mmapped


def test_cli_tunes_by_default_and_can_be_told_not_to() -> None:
    parser = build_parser()
    assert parser.parse_args(["dump-config"]).malloc_tuning is True
    assert parser.parse_args(["--no-malloc-tuning", "dump-config"]).malloc_tuning is False
