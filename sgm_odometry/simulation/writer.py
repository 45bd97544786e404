"""Write simulated frames in the exact KITTI / SemanticKITTI layout, through ``sgm_odometry.io``.

``ROOT/sequences/XX/velodyne/NNNNNN.bin``, ``labels/NNNNNN.label``, ``calib.txt`` (KITTI seq-00 P0..P3
and Tr), ``times.txt`` (10 Hz), ``poses.txt`` and ``ROOT/poses/XX.txt`` (camera frame ``T_world_cam``,
12 columns, as KITTI ground truth).
"""

from __future__ import annotations

import logging
import shutil
from collections.abc import Callable
from pathlib import Path

from sgm_odometry.errors import SimulationError
from sgm_odometry.io.calib import write_calib
from sgm_odometry.io.pointcloud import write_bin, write_label
from sgm_odometry.io.poses import write_kitti_poses, write_times
from sgm_odometry.simulation.simulator import LidarSimulator

log = logging.getLogger(__name__)


def check_output(root: Path | str, sequence: str, overwrite: bool) -> Path:
    """Validate the output location; returns ``ROOT/sequences/XX``. Raises SimulationError with what to do."""
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise SimulationError(f"{root}: --out is a file; give a directory (it will hold sequences/ and poses/)")
    if not sequence.isdigit() or len(sequence) != 2:
        raise SimulationError(f"sequence {sequence!r}: use two digits like KITTI (00..99)")
    seq_dir = root / "sequences" / sequence
    if seq_dir.exists() and any(seq_dir.iterdir()) and not overwrite:
        raise SimulationError(f"{seq_dir}: sequence already exists; pass --overwrite to replace it or pick --sequence")
    for p in (root / "sequences", root / "poses"):
        if p.exists() and not p.is_dir():
            raise SimulationError(f"{p}: exists and is not a directory; remove it or choose another --out")
    return seq_dir


def write_sequence(sim: LidarSimulator, root: Path | str, sequence: str = "00", overwrite: bool = False,
                   progress: Callable[[int], None] | None = None) -> Path:
    """Simulate every frame of ``sim.route`` and write it as ``ROOT/sequences/XX``. Returns the sequence dir.

    Frames are generated and written one at a time (memory does not grow with the route). ``progress`` is
    called with 1 after each frame.
    """
    root = Path(root)
    seq_dir = check_output(root, sequence, overwrite)
    if seq_dir.exists() and overwrite:
        shutil.rmtree(seq_dir)
    velo, labels = seq_dir / "velodyne", seq_dir / "labels"
    velo.mkdir(parents=True)
    labels.mkdir()
    (root / "poses").mkdir(parents=True, exist_ok=True)
    route = sim.route
    write_calib(seq_dir / "calib.txt", route.calib)
    write_times(seq_dir / "times.txt", route.timestamps_s)
    cam = route.camera_poses()
    write_kitti_poses(seq_dir / "poses.txt", cam)
    write_kitti_poses(root / "poses" / f"{sequence}.txt", cam)
    for i in range(len(route)):
        f = sim.simulate(i)
        write_bin(velo / f"{i:06d}.bin", f.points)
        write_label(labels / f"{i:06d}.label", f.semantic_raw, f.instance_id)
        if progress is not None:
            progress(1)
    log.info("wrote %d frames to %s", len(route), seq_dir)
    return seq_dir
