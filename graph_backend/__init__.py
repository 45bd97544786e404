"""Pose-graph backend on GTSAM (gtsam + numpy only; never imports sgm_odometry)."""
