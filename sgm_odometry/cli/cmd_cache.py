"""``sgm-odometry cache``: list the training caches and free the disk that stale ones take.

    sgm-odometry cache             # table: kind, folder, size, last change, status; totals per status
    sgm-odometry cache --prune     # remove the stale ones (built by an older simulator) and interrupted builds
    sgm-odometry cache --clear     # remove them all (the next training rebuilds what it needs)

Folders a training is filling right now show as ``building`` and are kept by ``--prune``; stop the training
before ``--clear``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sgm_odometry.cli.common import add_json_option, write_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--root", type=Path, default=None, metavar="DIR",
                   help="cache root holding segmentation/ and instances/ (default: $XDG_CACHE_HOME/sgm-odometry, "
                        "~/.cache/sgm-odometry)")
    what = p.add_mutually_exclusive_group()
    what.add_argument("--prune", action="store_true", help="remove stale caches and interrupted builds")
    what.add_argument("--clear", action="store_true", help="remove every cache folder except those being built")
    add_json_option(p)


def _gb(n: int) -> str:
    return f"{n / 1e9:.2f} GB"


def run(args: argparse.Namespace) -> int:
    import time

    from sgm_odometry.cache_store import cache_home, list_caches, prunable, remove_caches

    root = args.root or cache_home()
    entries = list_caches(root)
    if not entries:
        print(f"no training caches under {root}")
    else:
        print(f"training caches under {root}:")
        print(f"  {'kind':12s} {'folder':28s} {'size':>9s}  {'last change':16s}  status")
        for e in entries:
            when = time.strftime("%Y-%m-%d %H:%M", time.localtime(e.modified_s))
            print(f"  {e.kind:12s} {e.path.name:28s} {_gb(e.size_bytes):>9s}  {when:16s}  {e.status}")
        for status in ("current", "building", "stale", "unreadable"):
            sel = [e for e in entries if e.status == status]
            if sel:
                print(f"  {status}: {len(sel)} folders, {_gb(sum(e.size_bytes for e in sel))}")
    doomed = []
    if args.prune:
        doomed = prunable(entries)
    elif args.clear:
        doomed = [e for e in entries if e.status != "building"]
    freed, failed = remove_caches(doomed)
    if args.prune or args.clear:
        print(f"removed {len(doomed) - len(failed)} folders, freed {_gb(freed)}")
        for path in failed:
            print(f"could not remove {path} (permissions?): delete it by hand")
    elif prunable(entries):
        print("`sgm-odometry cache --prune` removes the stale and unreadable ones")
    write_json(args.json, {"root": str(root), "removed": [str(e.path) for e in doomed if e.path not in failed],
                           "not_removed": [str(p) for p in failed], "freed_bytes": freed,
                           "entries": [{"kind": e.kind, "path": str(e.path), "size_bytes": e.size_bytes,
                                        "modified_s": e.modified_s, "status": e.status} for e in entries]})
    return 0
