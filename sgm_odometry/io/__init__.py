"""File formats only: KITTI .bin scans, SemanticKITTI .label files, calib.txt, times.txt, pose files."""

from sgm_odometry.io.calib import Calib, read_calib
from sgm_odometry.io.pointcloud import decode_labels, read_bin, read_label, write_bin, write_label
from sgm_odometry.io.poses import (
    read_kitti_poses,
    read_times,
    read_trajectory,
    read_tum,
    write_kitti_poses,
    write_times,
    write_tum,
)

__all__ = [
    "Calib",
    "read_calib",
    "decode_labels",
    "read_bin",
    "read_label",
    "write_bin",
    "write_label",
    "read_kitti_poses",
    "read_times",
    "read_trajectory",
    "read_tum",
    "write_kitti_poses",
    "write_times",
    "write_tum",
]
