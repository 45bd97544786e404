"""Offline evaluation against KITTI poses: devkit metric, ATE/RPE, loop and pair metrics, reports, plots.

Modules: ``kitti_metric`` (devkit t_err/r_err), ``ate`` (none/SE(3)/Sim(3)), ``rpe``, ``pairs`` (RTE, RRE,
RR, IP, IR), ``loops`` (loops.csv precision/recall, loop-pose RR), ``trajectories`` (association and frames),
``evaluate`` (per method and sequence), ``report`` (table/Markdown), ``plots`` (matplotlib, imported lazily).
"""

from sgm_odometry.evaluation.ate import ALIGNMENTS, AteResult, ate, ate_all
from sgm_odometry.evaluation.evaluate import (
    MethodEvaluation,
    SequenceEvaluation,
    evaluate_method,
    evaluate_poses,
    method_summary,
)
from sgm_odometry.evaluation.kitti_metric import (
    DEVKIT_LENGTHS_M,
    KittiMetric,
    SegmentErrors,
    concat_segments,
    kitti_metric,
    kitti_segment_errors,
    summarize_segments,
    trajectory_distances_m,
)
from sgm_odometry.evaluation.loops import LoopTable, loop_metrics, loop_table_from_records, read_loops_csv, revisit_runs
from sgm_odometry.evaluation.pairs import (
    inlier_precision,
    inlier_recall,
    pair_metrics,
    registration_recall,
    rre_euler_sum_deg,
    rre_geodesic_deg,
    rte_m,
)
from sgm_odometry.evaluation.rpe import RpeResult, rpe_distance, rpe_frames
from sgm_odometry.evaluation.trajectories import PosePair, associate, load_pair

__all__ = [
    "ALIGNMENTS", "AteResult", "ate", "ate_all",
    "MethodEvaluation", "SequenceEvaluation", "evaluate_method", "evaluate_poses", "method_summary",
    "DEVKIT_LENGTHS_M", "KittiMetric", "SegmentErrors", "concat_segments", "kitti_metric", "kitti_segment_errors",
    "summarize_segments", "trajectory_distances_m",
    "LoopTable", "loop_metrics", "loop_table_from_records", "read_loops_csv", "revisit_runs",
    "inlier_precision", "inlier_recall", "pair_metrics", "registration_recall", "rre_euler_sum_deg",
    "rre_geodesic_deg", "rte_m",
    "RpeResult", "rpe_distance", "rpe_frames",
    "PosePair", "associate", "load_pair",
]
