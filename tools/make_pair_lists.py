"""Write pair files for ``sgm-odometry bench pairs`` from a sequence's GT poses (LiDAR frame via calib).

Consecutive pairs ``i i+1`` and/or pairs at least ``--min-distance-m`` (10 m) apart by the FCGF /
GeoTransformer KITTI protocol: starting at the first frame, pair frame i with the first later frame j that
is at least 10 m away (within ``--max-gap`` frames), then continue from j + 1. Only frames that have a scan
are used. ``--max-pairs`` keeps that many pairs, evenly spread over the list. Each file has one ``i j`` per
line after a ``#`` header saying how it was made::

    python tools/make_pair_lists.py --data /tmp/sim08 --sequence 08 \\
        --consecutive /tmp/sim08_consecutive.txt --distance /tmp/sim08_10m.txt --max-pairs 150
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from numpy.typing import NDArray


def consecutive_pairs(frames: NDArray[np.int64], step: int = 1) -> NDArray[np.int64]:
    """(P, 2) pairs (f, f + step) for every f whose partner also has a scan."""
    have = set(frames.tolist())
    return np.asarray([(f, f + step) for f in frames.tolist() if f + step in have], dtype=np.int64).reshape(-1, 2)


def distance_pairs(
    frames: NDArray[np.int64], positions_m: NDArray[np.float64], min_distance_m: float = 10.0, max_gap: int = 100
) -> NDArray[np.int64]:
    """(P, 2) FCGF-style pairs: i with the first later frame j >= ``min_distance_m`` away, then from j + 1.

    Args:
        frames: (F,) sorted frame indices with scans.
        positions_m: (F, 3) GT LiDAR positions of those frames [m].
    """
    out = []
    k = 0
    n = len(frames)
    while k < n:
        i = frames[k]
        d = np.linalg.norm(positions_m[k + 1 :] - positions_m[k], axis=1)
        ok = np.flatnonzero((d >= min_distance_m) & (frames[k + 1 :] - i <= max_gap))
        if ok.size == 0:
            k += 1
            continue
        m = k + 1 + int(ok[0])
        out.append((int(i), int(frames[m])))
        k = m + 1
    return np.asarray(out, dtype=np.int64).reshape(-1, 2)


def spread(pairs: NDArray[np.int64], max_pairs: int | None) -> NDArray[np.int64]:
    """At most ``max_pairs`` rows, evenly spaced over the list (all when None or fewer)."""
    if max_pairs is None or len(pairs) <= max_pairs:
        return pairs
    idx = np.unique(np.linspace(0, len(pairs) - 1, max_pairs).round().astype(np.int64))
    return pairs[idx]


def write_pairs(path: Path, pairs: NDArray[np.int64], header: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"# {header}", "# i j: frame j (source) is registered to frame i (target)"]
    lines += [f"{i} {j}" for i, j in pairs.tolist()]
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, required=True, help="KITTI-layout root (sequences/XX, poses/XX.txt)")
    p.add_argument("--sequence", required=True, help="sequence name, e.g. 08")
    p.add_argument("--consecutive", type=Path, default=None, metavar="OUT", help="write consecutive pairs here")
    p.add_argument("--distance", type=Path, default=None, metavar="OUT", help="write >= min-distance pairs here")
    p.add_argument("--min-distance-m", type=float, default=10.0, help="distance pairs: at least this far apart (10)")
    p.add_argument("--max-gap", type=int, default=100, help="distance pairs: at most this many frames apart (100)")
    p.add_argument("--max-pairs", type=int, default=None, help="keep at most this many pairs per file (evenly spread)")
    a = p.parse_args(argv)
    if a.consecutive is None and a.distance is None:
        p.error("give --consecutive OUT and/or --distance OUT")

    from sgm_odometry.datasets.kitti import KittiDataset
    from sgm_odometry.errors import SgmError

    try:
        ds = KittiDataset(a.data, a.sequence, load_labels=False)
        poses = ds.gt_poses_lidar()
    except SgmError as err:
        print(f"make_pair_lists: {err}", file=sys.stderr)
        return 2
    if poses is None:
        print(f"make_pair_lists: {a.data}: no GT poses for sequence {a.sequence}", file=sys.stderr)
        return 2
    frames = ds.frame_indices[ds.frame_indices < poses.shape[0]]
    src = f"sequence {a.sequence} of {a.data} ({len(frames)} frames with scans and GT)"
    if a.consecutive is not None:
        pc = spread(consecutive_pairs(frames), a.max_pairs)
        write_pairs(a.consecutive, pc, f"consecutive pairs of {src}")
        print(f"wrote {len(pc)} consecutive pairs to {a.consecutive}")
    if a.distance is not None:
        pd = distance_pairs(frames, poses[frames, :3, 3], a.min_distance_m, a.max_gap)
        pd = spread(pd, a.max_pairs)
        d = np.linalg.norm(poses[pd[:, 1], :3, 3] - poses[pd[:, 0], :3, 3], axis=1) if len(pd) else np.zeros(0)
        write_pairs(a.distance, pd, f"pairs >= {a.min_distance_m:g} m apart (FCGF protocol) of {src}")
        extra = f" ({d.min():.1f}..{d.max():.1f} m, gap {int((pd[:, 1] - pd[:, 0]).min())}..{int((pd[:, 1] - pd[:, 0]).max())})" if len(pd) else ""
        print(f"wrote {len(pd)} pairs >= {a.min_distance_m:g} m apart to {a.distance}{extra}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
