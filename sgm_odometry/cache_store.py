"""The training caches under ``$XDG_CACHE_HOME/sgm-odometry`` (default ``~/.cache/sgm-odometry``): list them and
remove the stale ones.

Two kinds live there, each folder described by a JSON file its builder writes:

- ``segmentation/<kind>-<seq>-<tag>/``: range images for ``train segmenter`` (``meta.json``);
- ``instances/<key>/``: instance sets for ``train matcher`` (``source.json``), one sub-folder per sequence.

A folder of simulated data is *stale* when the simulator's code (not its comments or docstrings) changed since it
was built: training never reads it again (its key includes the simulator's hash), it only takes disk space (about
4 GB per simulator version for the segmenter's default recipe). Folders of KITTI-layout data stay valid while the data do.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

#: sub-folder -> the JSON file that describes each of its caches (the roots of
#: ``segmentation.training.default_cache_root`` and ``matching.pair_dataset.default_cache_root``)
CACHE_KINDS: dict[str, str] = {"segmentation": "meta.json", "instances": "source.json"}
#: a folder without a readable description that changed this recently [s] counts as being built
BUILDING_S = 3600.0
#: the statuses :func:`prunable` picks
PRUNABLE = ("stale", "unreadable")


@dataclass(frozen=True)
class CacheEntry:
    """One cache folder.

    Attributes:
        kind: ``segmentation`` or ``instances``.
        path: the folder.
        size_bytes: bytes of the files under it.
        modified_s: last modification (POSIX time [s]) of any file under it.
        status: ``current`` (built by this simulator or from KITTI-layout data), ``stale`` (an older simulator),
            ``building`` (no description file yet, written to in the last ``BUILDING_S``: a training may be filling
            it) or ``unreadable`` (no or a broken description file and older: an interrupted build).
    """

    kind: str
    path: Path
    size_bytes: int
    modified_s: float
    status: str


def cache_home() -> Path:
    """``$XDG_CACHE_HOME/sgm-odometry``, default ``~/.cache/sgm-odometry``."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "sgm-odometry"


def _status(meta_path: Path, simulator_code: str) -> str:
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError):
        return "unreadable"
    source = meta.get("source") if isinstance(meta, dict) else None
    if not isinstance(source, dict):
        return "unreadable"
    if source.get("kind") != "simulate":
        return "current"
    return "current" if source.get("simulator_code") == simulator_code else "stale"


def _size_and_time(folder: Path) -> tuple[int, float]:
    """Bytes under ``folder`` and its newest modification time; raises OSError when the folder is gone."""
    size, newest = 0, folder.stat().st_mtime
    for p in folder.rglob("*"):
        try:
            st = p.stat()
        except OSError:  # removed while we walk
            continue
        if p.is_file():
            size += st.st_size
        newest = max(newest, st.st_mtime)
    return size, newest


def list_caches(root: Path | None = None, simulator_code: str | None = None,
                now_s: float | None = None) -> list[CacheEntry]:
    """Every cache folder under ``root`` (default :func:`cache_home`), oldest first.

    ``simulator_code`` is the hash that marks current simulated caches (default: this checkout's simulator,
    :func:`sgm_odometry.datasets.synthetic.simulator_code_hash`); ``now_s`` the POSIX time that tells folders being
    built from interrupted ones (default: now).
    """
    import time

    now_s = time.time() if now_s is None else float(now_s)
    if simulator_code is None:
        from sgm_odometry.datasets.synthetic import simulator_code_hash

        simulator_code = simulator_code_hash()
    root = cache_home() if root is None else Path(root)
    out = []
    for kind, meta_name in CACHE_KINDS.items():
        base = root / kind
        if not base.is_dir():
            continue
        for folder in sorted(p for p in base.iterdir() if p.is_dir()):
            try:
                size, modified = _size_and_time(folder)
            except OSError:  # removed while we list (another prune, a finished rebuild)
                continue
            status = _status(folder / meta_name, simulator_code)
            if status == "unreadable" and now_s - modified < BUILDING_S:
                status = "building"
            out.append(CacheEntry(kind, folder, size, modified, status))
    return sorted(out, key=lambda e: e.modified_s)


def prunable(entries: Iterable[CacheEntry]) -> list[CacheEntry]:
    """The entries no training will read again: stale and unreadable ones (never current or building)."""
    return [e for e in entries if e.status in PRUNABLE]


def remove_caches(entries: Iterable[CacheEntry]) -> tuple[int, list[Path]]:
    """Delete the given cache folders: (bytes freed, folders that could not be removed). A folder that is already
    gone counts as removed."""
    freed, failed = 0, []
    for e in entries:
        shutil.rmtree(e.path, ignore_errors=True)
        if e.path.exists():
            failed.append(e.path)
        else:
            freed += e.size_bytes
    return freed, failed
