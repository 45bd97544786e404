"""sgm-odometry: LiDAR SLAM by deep semantic graph matching (DeepSGM).

Importing the package is cheap: heavy dependencies (torch, open3d, rerun, gtsam) are imported only by the
sub-packages that own them.
"""

__version__ = "0.1.0"
