"""Fine registration: coarse-to-fine point-to-plane ICP (open3d) on the raw scans, plus overlap measures.

Frames: ``T_target_source`` maps points of the source scan into the target scan. Both scans are given in
their own LiDAR frame. Scans can be prepared once (:func:`prepare_cloud`: range crop, per-stage voxel grids,
normals, KD-tree) and reused across several registrations.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import open3d as o3d
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from sgm_odometry.config import FineRegistrationConfig
from sgm_odometry.geometry.se3 import rotation_angle_rad, se3_inverse

log = logging.getLogger(__name__)

Array = NDArray[np.float64]
_reg = o3d.pipelines.registration


@dataclass(frozen=True)
class PreparedCloud:
    """A scan ready for ICP. ``stages[k]`` is the cloud voxelised at ``voxel_sizes_m[k]`` with normals.

    Attributes:
        stages: one open3d PointCloud per ICP stage (LiDAR frame of the scan), with normals.
        voxel_sizes_m: voxel size of each stage [m].
        fine_xyz_m: (P, 3) float64 points of the last (finest) stage.
        fine_normals: (P, 3) float64 unit normals of the last stage.
        tree: cKDTree over ``fine_xyz_m`` (overlap measures).
        n_raw_points: points in the scan before cropping.
    """

    stages: tuple[o3d.geometry.PointCloud, ...]
    voxel_sizes_m: tuple[float, ...]
    fine_xyz_m: Array
    fine_normals: Array
    tree: cKDTree
    n_raw_points: int

    def __len__(self) -> int:
        return int(self.fine_xyz_m.shape[0])


@dataclass(frozen=True)
class FineResult:
    """Outcome of :func:`refine_icp`.

    Attributes:
        T_target_source: (4, 4) float64 refined transform (source -> target).
        fitness: fraction of finest-stage source points with a target point within ``overlap_distance_m``.
        inlier_rmse_m: RMS point distance over those overlapping source points [m] (inf when none). Dominated
            by the voxel sampling (two independent 0.5 m voxelisations of one surface are ~0.3 m apart).
        overlap_source: same as ``fitness``.
        overlap_target: fraction of finest-stage target points with a source point within ``overlap_distance_m``.
        structure_overlap: min over both directions of the overlap of structure points (normals off the
            vertical: walls, poles, cars, trunks) — low for pairs that only share a ground plane.
        translation_constraint: smallest eigenvalue of mean(n n^T) over overlapping correspondences (target
            normals), in [0, 1/3]: how well the geometry pins down translation in its weakest direction
            (about 0.2 in KITTI streets, near 0 in a featureless corridor).
        icp_fitness: open3d's fitness of the last ICP stage (at its correspondence distance).
        icp_inlier_rmse_m: open3d's inlier RMSE of the last ICP stage [m].
        delta_translation_m: how far ICP moved the initial estimate [m].
        delta_rotation_deg: how far ICP rotated the initial estimate [deg].
        n_source_points: finest-stage source points; n_target_points likewise.
        ok: False when a cloud was empty or ICP produced no correspondences (``reason`` says which).
        reason: None when ok.
        plane_rmse_m: RMS point-to-plane distance over the overlapping source points [m] (along the target
            normal; inf when none): how well surfaces coincide, independent of where the voxels sampled them.
            Aligned KITTI scans give ~0.08-0.11 m at 0.5 m voxels, wrong alignments of look-alike places ~0.2.
    """

    T_target_source: Array
    fitness: float
    inlier_rmse_m: float
    overlap_source: float
    overlap_target: float
    structure_overlap: float
    translation_constraint: float
    icp_fitness: float
    icp_inlier_rmse_m: float
    delta_translation_m: float
    delta_rotation_deg: float
    n_source_points: int
    n_target_points: int
    ok: bool = True
    reason: str | None = None
    plane_rmse_m: float = float("inf")


def _nearest_rigid(T: Array) -> Array:
    """(4, 4) with its rotation block projected onto SO(3) (SVD). KITTI GT LiDAR poses, built through the
    7-digit ``Tr`` of calib.txt, are orthonormal only to ~1e-7, which would otherwise leak into the result."""
    U, _, Vt = np.linalg.svd(T[:3, :3])
    if np.linalg.det(U @ Vt) < 0:
        U[:, -1] *= -1
    out = np.array(T, dtype=np.float64, copy=True)
    out[:3, :3] = U @ Vt
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


def prepare_cloud(points: NDArray[np.floating], config: FineRegistrationConfig | None = None) -> PreparedCloud:
    """Crop by range, voxelise at each stage size and estimate normals.

    Args:
        points: (N, 3+) scan points [m] in its LiDAR frame (extra columns such as intensity are ignored).
        config: ICP settings (defaults when None).
    """
    cfg = config or FineRegistrationConfig()
    xyz = np.asarray(points, dtype=np.float64).reshape(-1, np.shape(points)[-1] if np.ndim(points) == 2 else 3)
    xyz = xyz[:, :3]
    n_raw = int(xyz.shape[0])
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    r = np.linalg.norm(xyz, axis=1)
    xyz = xyz[(r >= cfg.min_range_m) & (r <= cfg.max_range_m)]
    base = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    stages = []
    for v in cfg.voxel_sizes_m:
        pc = base.voxel_down_sample(float(v)) if xyz.shape[0] else o3d.geometry.PointCloud()
        if len(pc.points) >= 3:
            pc.estimate_normals(
                o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.normal_radius_factor * v, max_nn=cfg.normal_max_nn)
            )
        stages.append(pc)
    fine = stages[-1]
    fxyz = np.asarray(fine.points, dtype=np.float64).reshape(-1, 3)
    fn = np.asarray(fine.normals, dtype=np.float64).reshape(-1, 3) if fine.has_normals() else np.zeros_like(fxyz)
    return PreparedCloud(
        stages=tuple(stages),
        voxel_sizes_m=tuple(float(v) for v in cfg.voxel_sizes_m),
        fine_xyz_m=fxyz,
        fine_normals=fn,
        tree=cKDTree(fxyz if fxyz.shape[0] else np.full((1, 3), 1e12)),
        n_raw_points=n_raw,
    )


def overlap_measures(
    source: PreparedCloud, target: PreparedCloud, T_target_source: Array, config: FineRegistrationConfig | None = None
) -> dict[str, float]:
    """Symmetric overlap of two prepared scans under ``T_target_source`` (see :class:`FineResult`)."""
    cfg = config or FineRegistrationConfig()
    thr = cfg.overlap_distance_m
    T = np.asarray(T_target_source, dtype=np.float64)
    if len(source) == 0 or len(target) == 0:
        return {
            "overlap_source": 0.0,
            "overlap_target": 0.0,
            "structure_overlap": 0.0,
            "inlier_rmse_m": float("inf"),
            "plane_rmse_m": float("inf"),
            "translation_constraint": 0.0,
        }
    src_in_tgt = source.fine_xyz_m @ T[:3, :3].T + T[:3, 3]
    d_s, j_s = target.tree.query(src_in_tgt, k=1, distance_upper_bound=thr)
    tgt_in_src = (target.fine_xyz_m - T[:3, 3]) @ T[:3, :3]  # inv(T) applied
    d_t, _ = source.tree.query(tgt_in_src, k=1, distance_upper_bound=thr)
    hit_s, hit_t = d_s < thr, d_t < thr
    struct_s = np.abs(source.fine_normals[:, 2]) < cfg.structure_max_abs_normal_z
    struct_t = np.abs(target.fine_normals[:, 2]) < cfg.structure_max_abs_normal_z
    so_s = float(hit_s[struct_s].mean()) if struct_s.any() else 0.0
    so_t = float(hit_t[struct_t].mean()) if struct_t.any() else 0.0
    # point-to-plane constraint on translation: smallest eigenvalue of mean(n n^T) over the overlapping
    # correspondences (~0 in a corridor or on an open plane, where ICP can slide; ~0.2 in KITTI streets)
    n = target.fine_normals[j_s[hit_s]]
    # point-to-plane residual along the target normal: surfaces coinciding, not the voxel sampling
    r_plane = np.einsum("ij,ij->i", src_in_tgt[hit_s] - target.fine_xyz_m[j_s[hit_s]], n)
    t_con = float(np.linalg.eigvalsh(n.T @ n / n.shape[0])[0]) if n.shape[0] else 0.0
    return {
        "overlap_source": float(hit_s.mean()),
        "overlap_target": float(hit_t.mean()),
        "structure_overlap": min(so_s, so_t),
        "inlier_rmse_m": float(np.sqrt(np.mean(d_s[hit_s] ** 2))) if hit_s.any() else float("inf"),
        "plane_rmse_m": float(np.sqrt(np.mean(r_plane**2))) if hit_s.any() else float("inf"),
        "translation_constraint": t_con,
    }


def refine_icp(
    source: PreparedCloud | NDArray[np.floating],
    target: PreparedCloud | NDArray[np.floating],
    T_target_source_init: Array | None = None,
    config: FineRegistrationConfig | None = None,
) -> FineResult:
    """Coarse-to-fine point-to-plane ICP with a Tukey kernel, from ``T_target_source_init`` (identity if None).

    Args:
        source: the scan to move, (N, 3+) points [m] in its LiDAR frame or a :class:`PreparedCloud`.
        target: the reference scan, likewise (its normals are used).
        T_target_source_init: (4, 4) initial estimate mapping source points into the target frame.
        config: ICP settings; prepared clouds must have been made with the same ``voxel_sizes_m``.

    Returns:
        :class:`FineResult` (``ok`` False with a ``reason`` when a cloud is empty; never raises on geometry).
    """
    cfg = config or FineRegistrationConfig()
    src = source if isinstance(source, PreparedCloud) else prepare_cloud(source, cfg)
    tgt = target if isinstance(target, PreparedCloud) else prepare_cloud(target, cfg)
    T_init = np.eye(4) if T_target_source_init is None else np.asarray(T_target_source_init, dtype=np.float64)
    if T_init.shape != (4, 4) or not np.isfinite(T_init).all():
        return FineResult(
            np.eye(4), 0.0, float("inf"), 0.0, 0.0, 0.0, 0.0, 0.0, float("inf"), 0.0, 0.0, len(src), len(tgt),
            ok=False, reason=f"bad_init: initial transform must be a finite (4, 4) matrix, got shape {T_init.shape}",
        )
    T0 = _nearest_rigid(T_init)
    if src.voxel_sizes_m != tgt.voxel_sizes_m:
        raise ValueError("source and target were prepared with different voxel_sizes_m")
    T = T0.copy()
    last = None
    reason = None
    for k, v in enumerate(src.voxel_sizes_m):
        s_pc, t_pc = src.stages[k], tgt.stages[k]
        if len(s_pc.points) < 3 or len(t_pc.points) < 3 or not t_pc.has_normals():
            reason = f"empty_cloud: stage {k} ({v} m) has {len(s_pc.points)} source / {len(t_pc.points)} target points"
            break
        kernel = _reg.TukeyLoss(k=cfg.tukey_factor * v) if cfg.tukey_factor > 0 else None
        est = (
            _reg.TransformationEstimationPointToPlane(kernel)
            if kernel is not None
            else _reg.TransformationEstimationPointToPlane()
        )
        res = _reg.registration_icp(
            s_pc,
            t_pc,
            cfg.max_correspondence_factor * v,
            T,
            est,
            _reg.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7, max_iteration=cfg.max_iterations),
        )
        if len(res.correspondence_set) < 6:
            reason = f"no_correspondences: stage {k} ({v} m) found {len(res.correspondence_set)} pairs"
            break
        T = np.asarray(res.transformation, dtype=np.float64)
        last = res
    delta = se3_inverse(T0) @ T
    m = overlap_measures(src, tgt, T, cfg)
    return FineResult(
        T_target_source=T,
        fitness=m["overlap_source"],
        inlier_rmse_m=m["inlier_rmse_m"],
        overlap_source=m["overlap_source"],
        overlap_target=m["overlap_target"],
        structure_overlap=m["structure_overlap"],
        translation_constraint=m["translation_constraint"],
        icp_fitness=float(last.fitness) if last is not None else 0.0,
        icp_inlier_rmse_m=float(last.inlier_rmse) if last is not None else float("inf"),
        delta_translation_m=float(np.linalg.norm(delta[:3, 3])),
        delta_rotation_deg=float(np.degrees(rotation_angle_rad(delta[:3, :3]))),
        n_source_points=len(src),
        n_target_points=len(tgt),
        ok=reason is None,
        reason=reason,
        plane_rmse_m=m["plane_rmse_m"],
    )
