"""Access to the real SemanticKITTI/KITTI files in ``<repo>/../shared/data/real`` for tests.

The files there are not in KITTI layout (they come from several public repositories); these helpers build a
KITTI-layout tree of symlinks in a temporary directory so the loaders read them as a user's data would be.
Tests that use them skip with a clear reason when the shared folder is absent.
"""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
REAL = (REPO_ROOT / ".." / "shared" / "data" / "real").resolve()
KITTI_META = REAL / "mdgat_kitti" / "KITTI"

# (scan dir, label dir, frames) per sequence, as listed in INDEX.md
_SOURCES: dict[str, list[tuple[Path, Path | None, list[int]]]] = {
    "07": [(REAL / "segnet4d/demo_data/velodyne", REAL / "segnet4d/demo_data/labels", [0, 1, 2, 3])],
    "00": [
        (REAL / "patchworkpp/data", REAL / "semkitti_visualizer/src/example/label", [0, 1, 2]),
        (REAL / "sglc/demo_data/positive", REAL / "sglc/demo_data/positive", [52, 4501]),
    ],
}


def require_real() -> Path:
    """Skip the calling test unless the real data folder exists; returns its path."""
    if not (REAL / "INDEX.md").is_file():
        pytest.skip(f"real KITTI data not found at {REAL} (needs ../shared/data/real beside the repo)")
    return REAL


def kitti_tree(tmp_root: Path, sequence: str, with_labels: bool = True, frames: list[int] | None = None) -> Path:
    """Build ``tmp_root/sequences/<seq>/{velodyne,labels,calib.txt,times.txt}`` + ``tmp_root/poses/<seq>.txt``
    from symlinks to the real files, for the labelled frames of ``sequence`` ("07" or "00"). Returns tmp_root."""
    require_real()
    seq_dir = tmp_root / "sequences" / sequence
    (seq_dir / "velodyne").mkdir(parents=True, exist_ok=True)
    if with_labels:
        (seq_dir / "labels").mkdir(exist_ok=True)
    for scan_dir, label_dir, present in _SOURCES[sequence]:
        for f in present:
            if frames is not None and f not in frames:
                continue
            (seq_dir / "velodyne" / f"{f:06d}.bin").symlink_to(scan_dir / f"{f:06d}.bin")
            if with_labels and label_dir is not None:
                (seq_dir / "labels" / f"{f:06d}.label").symlink_to(label_dir / f"{f:06d}.label")
    meta = KITTI_META / "calib" / "sequences" / sequence
    (seq_dir / "calib.txt").symlink_to(meta / "calib.txt")
    (seq_dir / "times.txt").symlink_to(meta / "times.txt")
    (tmp_root / "poses").mkdir(exist_ok=True)
    (tmp_root / "poses" / f"{sequence}.txt").symlink_to(KITTI_META / "poses" / f"{sequence}.txt")
    return tmp_root
