"""Strict, validated configuration: one model per stage, composed into :class:`Config`.

Unknown keys are rejected with their full key path; units are in the key names. ``configs/default.yaml``
holds every key and equals ``sgm-odometry dump-config`` (a test checks this).

Adding a stage: define a ``_Strict`` model with defaults, add it as a field of :class:`Config`, then
regenerate the defaults file with ``python tools/write_default_config.py``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from sgm_odometry.errors import ConfigError


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class DataConfig(_Strict):
    """Where labels come from and which points are read."""

    labels: Literal["ground_truth", "files", "predicted"] = Field(
        "ground_truth",
        description="ground_truth: sequences/XX/labels; files: labels_dir; predicted: built-in segmenter",
    )
    labels_dir: str | None = Field(None, description="directory of NNNNNN.label files (labels: files)")


class ClusterClassConfig(_Strict):
    """Euclidean clustering parameters of one instance class."""

    tolerance_m: float = Field(gt=0.0, le=10.0)
    min_points: int = Field(ge=1)


def _default_classes() -> dict[str, ClusterClassConfig]:
    spec = {
        "car": (0.5, 100),
        "truck": (0.5, 100),
        "other-vehicle": (0.5, 100),
        "sidewalk": (2.0, 300),
        "other-ground": (2.0, 300),
        "building": (2.0, 300),
        "fence": (0.5, 100),
        "vegetation": (2.0, 200),
        "trunk": (0.2, 50),
        "terrain": (2.0, 300),
        "pole": (0.2, 100),
        "traffic-sign": (0.2, 50),
    }
    return {k: ClusterClassConfig(tolerance_m=t, min_points=n) for k, (t, n) in spec.items()}


class SemanticsConfig(_Strict):
    """Semantic instances and their adjacency graph (paper §III-A, §III-B)."""

    classes: dict[str, ClusterClassConfig] = Field(
        default_factory=_default_classes,
        description="instance classes (SemanticKITTI train-class names) with clustering tolerance and minimum size",
    )
    max_range_m: float = Field(50.0, gt=0.0, description="points farther than this are not clustered")
    cluster_method: Literal["radius", "voxel"] = Field(
        "radius", description="radius: close to exact Euclidean clustering; voxel: ~2x faster, merges nearby objects"
    )
    fps_points: int = Field(128, ge=8, le=4096, description="K points per instance by farthest point sampling")
    fps_candidates: int = Field(
        512, ge=8, le=65536, description="at most this many evenly strided points of an instance enter FPS (>= fps_points)"
    )
    graph_knn: int = Field(10, ge=1, le=64, description="neighbours per node in the semantic adjacency graph")
    gt_match_radius_m: float = Field(1.0, gt=0.0, description="beta: GT correspondence radius after the GT transform")
    centroid_voxel_m: float | None = Field(
        0.25, gt=0.0, description="instance centroid: mean over the occupied voxels of this size of each voxel's "
        "mean point (the surface counts, not the returns: near parts of an object no longer dominate); null: the "
        "mean of the points"
    )

    @field_validator("classes")
    @classmethod
    def _known_classes(cls, v: dict[str, ClusterClassConfig]) -> dict[str, ClusterClassConfig]:
        from sgm_odometry.labelmap import semantic_kitti

        known = set(semantic_kitti().train_names.values()) - {"unlabeled"}
        unknown = sorted(set(v) - known)
        if unknown:
            raise ValueError(f"unknown class name(s) {unknown}; use SemanticKITTI train classes: {sorted(known)}")
        if not v:
            raise ValueError("at least one instance class is required")
        return v


class CoarseRegistrationConfig(_Strict):
    """RANSAC + weighted Kabsch on matched instance centroids (registration/coarse.py)."""

    ransac_hypotheses: int = Field(1000, ge=1, le=100000, description="minimal 3-point samples drawn per pair")
    ransac_confidence: float = Field(
        0.9999, gt=0.0, le=1.0,
        description="stop scoring samples once an all-inlier one is found with this probability at the best inlier ratio so far (1: score all ransac_hypotheses)",
    )
    ransac_inlier_threshold_m: float = Field(
        1.0, gt=0.0, description="a match is an inlier when its transformed source centroid is this close to the target"
    )
    min_triangle_area_m2: float = Field(
        0.5, ge=0.0, description="minimal samples spanning less area (source or target) are degenerate and skipped"
    )
    min_spread_m: float = Field(
        0.2, ge=0.0, description="matched centroids whose RMS spread off their main axis is below this are collinear"
    )
    min_inliers: int = Field(3, ge=3, description="fewer RANSAC inliers is a reported failure")
    min_inlier_ratio: float = Field(0.1, ge=0.0, le=1.0, description="inliers / matches below this is a reported failure")
    require_same_class: bool = Field(True, description="drop matches whose two instances have different classes")
    refit_iterations: int = Field(3, ge=0, le=20, description="score-weighted refits on the inlier set")
    irls_iterations: int = Field(
        5, ge=0, le=50, description="after the refits: iteratively reweighted least squares on the inliers, each weight "
        "times the Cauchy weight 1 / (1 + (r / irls_scale_m)^2) of its residual r (0: off)"
    )
    irls_scale_m: float = Field(0.3, gt=0.0, description="Cauchy scale of the IRLS step [m]")
    seed: int = Field(0, description="RANSAC random seed")


class FineRegistrationConfig(_Strict):
    """Coarse-to-fine point-to-plane ICP on the raw scans (registration/fine.py, open3d)."""

    voxel_sizes_m: list[float] = Field(
        default_factory=lambda: [1.0, 0.3], min_length=1, description="voxel size of each ICP stage, coarse to fine"
    )
    max_correspondence_factor: float = Field(
        2.0, gt=0.0, description="max correspondence distance of a stage = factor x its voxel size"
    )
    tukey_factor: float = Field(
        1.0, ge=0.0, description="Tukey robust kernel k = factor x voxel size (0: no robust kernel)"
    )
    max_iterations: int = Field(40, ge=1, le=1000, description="ICP iterations per stage")
    normal_radius_factor: float = Field(2.5, gt=0.0, description="normal estimation radius = factor x voxel size")
    normal_max_nn: int = Field(30, ge=3, le=200, description="neighbours for normal estimation")
    min_range_m: float = Field(2.5, ge=0.0, description="points closer to the sensor are dropped (ego vehicle)")
    max_range_m: float = Field(100.0, gt=0.0, description="points farther from the sensor are dropped")
    overlap_distance_m: float = Field(
        0.5, gt=0.0, description="a point overlaps when the other scan has a point this close after registration"
    )
    structure_max_abs_normal_z: float = Field(
        0.7, ge=0.0, le=1.0, description="points whose |normal z| is below this are structure (not ground) for overlap"
    )


class RegistrationConfig(_Strict):
    """Pair registration: instance RANSAC, ICP refinement and the accept verdict (registration/pipeline.py)."""

    coarse: CoarseRegistrationConfig = Field(default_factory=CoarseRegistrationConfig)
    fine: FineRegistrationConfig = Field(default_factory=FineRegistrationConfig)
    min_fitness: float = Field(0.5, ge=0.0, le=1.0, description="accept: ICP fitness (source overlap) at least this")
    min_structure_overlap: float = Field(
        0.4, ge=0.0, le=1.0, description="accept: overlap of non-ground structure (both directions, min) at least this"
    )
    max_rmse_m: float | None = Field(
        0.3, gt=0.0, description="accept: ICP inlier RMSE (point to point) at most this (null: off)"
    )
    max_plane_rmse_m: float | None = Field(
        None, gt=0.0, description="accept: ICP inlier RMSE point to plane (along target normals) at most this (null: off)"
    )
    min_translation_constraint: float = Field(
        0.02, ge=0.0, le=0.34, description="accept: min eigenvalue of mean(n n^T) over ICP correspondences (0: off)"
    )
    max_coarse_fine_translation_m: float = Field(
        2.0, gt=0.0, description="accept: ICP may move the coarse estimate by at most this"
    )
    max_coarse_fine_rotation_deg: float = Field(
        5.0, gt=0.0, description="accept: ICP may rotate the coarse estimate by at most this"
    )
    min_coarse_inliers: int = Field(4, ge=3, description="accept: RANSAC inliers at least this (when instances are used)")


class KissIcpConfig(_Strict):
    """KISS-ICP 1.3 settings (registration/kiss.py); unset values take kiss_icp.config.load_config(None)'s."""

    voxel_size_m: float | None = Field(None, gt=0.0, description="map voxel size; null: max_range_m / 100")
    max_range_m: float = Field(100.0, gt=0.0, description="points farther from the sensor are dropped")
    min_range_m: float = Field(0.0, ge=0.0, description="points closer to the sensor are dropped")
    deskew: bool = Field(False, description="motion compensation (needs per-point timestamps that are not constant)")
    max_points_per_voxel: int = Field(20, ge=1, description="local map points per voxel")
    initial_threshold_m: float = Field(2.0, gt=0.0, description="adaptive threshold before enough motion is seen")
    min_motion_m: float = Field(0.1, ge=0.0, description="adaptive threshold: minimal motion to update its model")
    fixed_threshold_m: float | None = Field(None, gt=0.0, description="fixed correspondence threshold instead of adaptive")
    max_iterations: int = Field(500, ge=1, description="ICP iterations per frame")
    convergence_criterion: float = Field(1e-4, gt=0.0, description="ICP stops when the update norm is below this")
    max_threads: int = Field(0, ge=0, description="registration threads (0: automatic)")
    correct_kitti_scan: bool | Literal["auto"] = Field(
        "auto", description="KISS-ICP's KITTI vertical-angle correction (0.205 deg, IMLS-SLAM) of the scans it registers; "
        "auto: on for KITTI-layout data without the simulator's sequences/XX/simulation.json marker (real KITTI), "
        "off for simulated data; set false for other sensors"
    )


class OdometryConfig(_Strict):
    """Front-end odometry settings."""

    kiss_icp: KissIcpConfig = Field(default_factory=KissIcpConfig)
    icp_residual: Literal["point_to_point", "point_to_plane"] = Field(
        "point_to_plane", description="the pipeline's scan-to-map ICP: point_to_plane (KISS-ICP's pipeline with a plane "
        "residual on our own voxel map, registration/planar.py: ~5 Gauss-Newton steps per frame instead of 15-100) or "
        "point_to_point (KISS-ICP itself). The KISS-ICP baseline is always point_to_point"
    )
    plane_knn: int = Field(8, ge=3, le=32, description="point_to_plane: nearest map points per plane fit")


class FrontendConfig(_Strict):
    """Per-frame odometry decisions of the SLAM front end (pipeline.py)."""

    use_matcher: bool = Field(True, description="register consecutive scans by instance matching (else KISS-ICP only)")
    min_instances: int = Field(6, ge=3, description="fewer instances in either scan: fall back to KISS-ICP")
    min_matches: int = Field(4, ge=3, description="fewer instance matches: fall back to KISS-ICP")
    max_coarse_fine_translation_m: float = Field(
        1.0, gt=0.0, description="ICP result farther than this from the instance estimate: fall back to KISS-ICP"
    )
    max_coarse_fine_rotation_deg: float = Field(
        3.0, gt=0.0, description="ICP result rotated more than this from the instance estimate: fall back"
    )
    seed_agree_translation_m: float = Field(
        1.0, ge=0.0, description="instance estimate within this distance of KISS-ICP's motion-model prediction "
        "(and within seed_agree_rotation_deg): ICP starts from the prediction instead (0: always start from the instance "
        "estimate). The prediction is the better seed unless the motion model broke (demo route: its translation error "
        "has median 3 mm, max 3 cm against the instance estimate's 55 mm, 1.8 m)"
    )
    seed_agree_rotation_deg: float = Field(5.0, ge=0.0, description="rotation part of seed_agree_translation_m")
    min_inliers_against_prediction: int = Field(
        8, ge=3, description="an instance estimate that disagrees with KISS-ICP's prediction (beyond seed_agree_*) "
        "needs at least this many RANSAC inliers to override it; fewer: fall back to KISS-ICP"
    )
    seeded_icp_max_iterations: int | None = Field(
        None, ge=1, description="ICP seeded by the instance estimate stops after this many iterations (null: odometry.kiss_icp.max_iterations)"
    )
    prefetch_worker: bool = Field(
        False, description="run scan loading + instances + matching in a worker process ahead of registration (runs of >= 50 frames; same results; no gain on 2 cores, where KISS-ICP already uses both)"
    )


class BackendConfig(_Strict):
    """Pose graph (graph_backend): odometry and loop edge uncertainties, robust kernel."""

    odometry_sigma_rot_rad: float = Field(0.002, gt=0.0, description="per-frame odometry rotation sigma")
    odometry_sigma_trans_m: float = Field(0.02, gt=0.0, description="per-frame odometry translation sigma")
    loop_sigma_rot_rad: float = Field(0.01, gt=0.0, description="loop edge rotation sigma")
    loop_sigma_trans_m: float = Field(0.1, gt=0.0, description="loop edge translation sigma")
    loop_kernel: Literal["cauchy", "huber", "none"] = Field("cauchy", description="robust kernel on loop edges")
    loop_kernel_param: float = Field(3.0, gt=0.0, description="robust kernel width (whitened units; k=1 rejected true loops in tests)")
    final_batch: bool = Field(True, description="run a batch Levenberg-Marquardt pass at the end of the run")
    write_interval_s: float = Field(
        30.0, ge=0.0, description="during a run, rewrite the optimised pose files after an accepted loop at most this often (always at the end; 0: after every accepted loop)"
    )


class MatchingConfig(_Strict):
    """DeepSGM instance matcher (paper §III-B..III-D; sgm_odometry/matching). Ablations: DeepSGM-1 =
    use_shape_branch false, DeepSGM-2 = use_spatial_branch false, DeepSGM-3 = use_self_attention false,
    DeepSGM-4 = use_cross_attention false. Keys other than the runtime ones (sinkhorn_iterations,
    match_threshold, min_instances, weights_path) define the architecture and must match the weights file."""

    gcn_dims: list[int] = Field(
        default_factory=lambda: [64, 64, 128], min_length=1, description="EdgeConv output widths (the last is each kind's feature width)"
    )
    gcn_aggregation: Literal["max", "sum"] = Field(
        "max", description="EdgeConv neighbourhood aggregation (paper writes sum; max as in DGCNN is degree independent)"
    )
    spatial_features: Literal["raw", "yaw_invariant"] = Field(
        "yaw_invariant",
        description="raw: centroids as in the paper (frame dependent); yaw_invariant: distances, height differences and "
        "angles relative to each node's neighbourhood (invariant to yaw and horizontal translation)",
    )
    shape_frame: Literal["sensor", "pca_yaw"] = Field(
        "pca_yaw", description="frame of each instance's centred FPS points: sensor axes, or yawed onto its principal horizontal axis"
    )
    coord_scale_m: float = Field(10.0, gt=0.0, description="centroid coordinates / distances are divided by this")
    shape_scale_m: float = Field(2.0, gt=0.0, description="centred instance points are divided by this")
    shape_points: int = Field(128, ge=1, description="at most this many FPS points per instance enter the shape branch")
    shape_mlp_dims: list[int] = Field(
        default_factory=lambda: [16, 16, 32], min_length=1, description="PointNet shared-MLP widths (Linear+BN+ReLU) before max pooling"
    )
    tnet: bool = Field(True, description="estimate a 3x3 input transform H per instance (PointNet T-Net)")
    tnet_dims: list[int] = Field(default_factory=lambda: [16, 16], min_length=1, description="T-Net shared-MLP widths")
    attention_heads: int = Field(4, ge=1, description="heads of the self/cross attention (the paper uses one)")
    attention_dim: int | None = Field(
        64, ge=1, description="width of the attention's queries, keys and values (null: the feature width, the last "
        "gcn_dims); the products with the instance x instance attention matrices scale with it (other than null needs "
        "attention_residual)"
    )
    attention_residual: bool = Field(
        True, description="projected residual + LayerNorm around attention (false: the paper's plain weighted sum)"
    )
    attention_ffn: bool = Field(False, description="feed-forward block after each attention (with attention_residual)")
    self_attention_geometry: Literal["none", "distance"] = Field(
        "distance",
        description="distance: self-attention logits get a query-dependent term of the embedded centroid distance to every "
        "other instance of the scene (rigid-invariant, GeoTransformer-style), so features encode the whole layout, not "
        "only the kNN neighbourhood that partial overlap changes",
    )
    distance_embedding_dim: int = Field(12, ge=1, description="Gaussian radial basis functions of the distance embedding")
    distance_embedding_max_m: float = Field(60.0, gt=0.0, description="RBF centres spread evenly over [0, this] m")
    use_shape_branch: bool = Field(True, description="PointNet shape branch (false: DeepSGM-1)")
    use_spatial_branch: bool = Field(True, description="spatial GCN on centroids (false: DeepSGM-2)")
    use_self_attention: bool = Field(True, description="self-attention within a scene (false: DeepSGM-3)")
    use_cross_attention: bool = Field(True, description="cross-attention across the scenes (false: DeepSGM-4)")
    sinkhorn_iterations: int = Field(50, ge=1, le=1000, description="Sinkhorn iterations of the optimal matching layer")
    match_threshold: float = Field(0.7, gt=0.0, lt=1.0, description="T: a mutual best pair is a match when P_ij > T")
    min_instances: int = Field(3, ge=1, description="fewer instances on either side: no matches (caller falls back)")
    registration_top_k: int = Field(
        3, ge=0, le=20, description="registration candidates for RANSAC: each instance's k most probable partners in the "
        "soft assignment, both directions (0: the hard matches only). Far pairs keep few mutual P > T matches; their "
        "true partners are usually among the top 3 (sim 08, >= 10 m: coarse RR 79 -> 98 %)"
    )
    registration_min_prob: float = Field(
        0.02, ge=0.0, lt=1.0, description="registration candidates need P_ij above this"
    )
    weights_path: str | None = Field(
        None, description="DeepSGM weights file (.pt); null: the weights shipped in sgm_odometry/matching/weights/deepsgm.pt"
    )
    inference_threads: int = Field(
        1, ge=0, description="torch threads while matching (0: leave torch's setting); 1 avoids OpenMP spin-waits "
        "stealing the cores KISS-ICP's ICP runs on (match time spikes of 0.5 s seen with 2)"
    )

    @field_validator("gcn_dims", "shape_mlp_dims", "tnet_dims")
    @classmethod
    def _positive_widths(cls, v: list[int]) -> list[int]:
        if any(d < 1 for d in v):
            raise ValueError("layer widths must be positive")
        return v

    @field_validator("attention_heads")
    @classmethod
    def _heads_ok(cls, v: int, info: Any) -> int:
        dims = info.data.get("gcn_dims")
        if dims and dims[-1] % v:
            raise ValueError(f"attention_heads must divide the feature width {dims[-1]} (last gcn_dims)")
        return v

    @model_validator(mode="after")
    def _attention_dim_ok(self) -> "MatchingConfig":
        if self.attention_dim is not None:
            if self.attention_dim % self.attention_heads:
                raise ValueError(f"attention_dim {self.attention_dim} must be a multiple of attention_heads {self.attention_heads}")
            if not self.attention_residual and self.attention_dim != self.gcn_dims[-1]:
                raise ValueError(f"attention_residual: false (the paper's plain weighted sum) needs attention_dim: null (the feature "
                                 f"width {self.gcn_dims[-1]}), not {self.attention_dim}")
        return self


class LoopDescriptorConfig(_Strict):
    """Rotation-invariant instance-graph descriptors for loop retrieval (loop_closure/descriptor.py)."""

    pair_bin_m: float = Field(4.0, gt=0.0, description="global: width of a pairwise centroid-distance bin")
    pair_max_distance_m: float = Field(60.0, gt=0.0, description="global: centroid pairs farther apart are ignored")
    count_weight: float = Field(0.5, ge=0.0, description="global: weight of the class-count block vs the distance block (1)")
    local_radius_m: float = Field(30.0, gt=0.0, description="local: neighbours within this enter an instance's descriptor")
    local_bin_m: float = Field(3.0, gt=0.0, description="local: neighbour distance bin width")
    proposal_top_k: int = Field(3, ge=1, le=50, description="correspondence proposals per query instance")
    min_local_similarity: float = Field(0.5, ge=0.0, le=1.0, description="proposals need this local cosine similarity")
    proposal_max_extent_m: float = Field(
        20.0, gt=0.0, description="instances with a larger horizontal extent (centroid moves with viewpoint) propose none"
    )


def _loop_registration_default() -> RegistrationConfig:
    return RegistrationConfig(
        coarse=CoarseRegistrationConfig(ransac_hypotheses=2000, min_inliers=5, min_inlier_ratio=0.05),
        fine=FineRegistrationConfig(voxel_sizes_m=[1.0, 0.5], overlap_distance_m=0.75),
        min_fitness=0.5,
        min_structure_overlap=0.4,
        # point-to-point RMSE at 0.5 m voxels is mostly sampling (true and false loops overlap at 0.35-0.38 m);
        # point to plane separates them: true loops <= 0.125 m (sim KITTI-00) / 0.108 m (real 00 52/4501),
        # wrong look-alike places >= 0.187 m
        max_rmse_m=None,
        max_plane_rmse_m=0.16,
        min_translation_constraint=0.08,
        min_coarse_inliers=8,
    )


class LoopVerifyConfig(_Strict):
    """Geometric verification of a loop candidate (loop_closure/verify.py): RANSAC on proposed instance
    correspondences, ICP on the stored keyframe scans (0.5 m voxels, hence the coarser ICP stages and overlap
    distance), and registration's accept verdict with loop thresholds (a false loop is the worst error)."""

    registration: RegistrationConfig = Field(
        default_factory=_loop_registration_default, description="RANSAC, ICP and accept thresholds used for loops"
    )
    max_translation_m: float = Field(
        10.0, gt=0.0, description="reject loops whose estimated keyframe-to-keyframe distance exceeds this (protocol: a true loop is < 3 m, a non-loop > 20 m)"
    )
    prepared_cache_size: int = Field(16, ge=1, le=10000, description="keyframe clouds kept prepared for ICP (LRU)")


class LoopClosureConfig(_Strict):
    """Keyframes, loop-candidate retrieval and verification (loop_closure/)."""

    enabled: bool = Field(True, description="detect loops at all")
    keyframe_distance_m: float = Field(2.0, gt=0.0, description="new keyframe after this odometry travel")
    keyframe_rotation_deg: float = Field(15.0, gt=0.0, description="new keyframe after this rotation")
    keyframe_max_frame_gap: int = Field(0, ge=0, description="new keyframe after this many frames anyway (0: never)")
    scan_voxel_m: float = Field(0.5, gt=0.0, description="stored keyframe scan voxel size")
    scan_max_range_m: float = Field(60.0, gt=0.0, description="stored keyframe scan range crop")
    keep_fps_points: bool = Field(True, description="store the instances' FPS points (the matcher needs them)")
    min_frame_gap: int = Field(100, ge=1, description="candidates are at least this many frames older than the query")
    top_k: int = Field(3, ge=0, le=100, description="candidates by descriptor similarity per query keyframe")
    min_similarity: float = Field(0.6, ge=0.0, le=1.0, description="descriptor candidates need this global similarity")
    rerank_top_n: int = Field(
        25, ge=1, le=10000, description="the most similar keyframes by global descriptor are re-ranked by local match score"
    )
    min_local_score: float = Field(
        0.3, ge=0.0, le=1.0, description="descriptor candidates need this local match score (mutual instance matches)"
    )
    radius_m: float = Field(
        0.0, ge=0.0, description="also verify keyframes within this odometry distance (0: off; an OR, not a filter)"
    )
    radius_top_k: int = Field(2, ge=0, le=100, description="at most this many radius candidates (most similar first)")
    worker_process: bool = Field(
        False, description="keyframe storage, retrieval and verification in a worker process, off registration's path (runs of >= 50 frames; same decisions, reported when ready; for > 2 cores)"
    )
    max_verifications: int = Field(5, ge=1, le=100, description="at most this many candidates verified per query")
    cooldown_keyframes: int = Field(
        2, ge=0, description="after an accepted loop, the next this many keyframes are stored without loop detection "
        "(a revisit still gets a loop every cooldown_keyframes + 1 keyframes; 0: detect at every keyframe). Simulated "
        "KITTI-00, 4541 frames: 80 loops with 2, 232 with 0, the same 4 of 5 revisits closed, ATE 0.101 vs 0.096 m"
    )
    max_accepted: int = Field(1, ge=1, le=100, description="stop verifying a query after this many accepted loops")
    retarget_window_keyframes: int = Field(
        4, ge=0, le=100, description="after a loop is accepted, the keyframes within this many keyframes of the "
        "matched one are checked: when one lies nearer the query (by the loop's transform and the keyframes' poses, "
        "by at least retarget_min_gain_m), the loop is re-verified there by ICP from that seed and moves to it "
        "(more overlap; 0: off)"
    )
    retarget_min_gain_m: float = Field(0.5, ge=0.0, description="retarget only to a keyframe at least this much nearer")
    max_drift_fraction: float = Field(
        0.1, ge=0.0, description="reject a verified loop implying an odometry correction above this x path length between the keyframes + max_drift_base_m (0: off)"
    )
    max_drift_base_m: float = Field(5.0, ge=0.0, description="drift allowance independent of the path length")
    max_drift_rotation_deg: float = Field(
        15.0, ge=0.0, description="reject a verified loop implying a rotation correction above this + max_drift_deg_per_100m x path (with max_drift_fraction > 0)"
    )
    max_drift_deg_per_100m: float = Field(3.0, ge=0.0, description="rotation drift allowance per 100 m of path")
    correspondences: Literal["descriptor", "matcher", "both"] = Field(
        "both", description="verification correspondences: descriptor proposals, the instance matcher, or their union"
    )
    matcher_top_k: int = Field(
        3, ge=0, le=20, description="the matcher contributes each instance's k most probable partners in its soft "
        "assignment (as matching.registration_top_k for pairs); 0: only its hard mutual matches"
    )
    matcher_min_prob: float = Field(0.02, ge=0.0, lt=1.0, description="those partners need P_ij above this")
    descriptor: LoopDescriptorConfig = Field(default_factory=LoopDescriptorConfig)
    verify: LoopVerifyConfig = Field(default_factory=LoopVerifyConfig)


class VizConfig(_Strict):
    """rerun recording contents (viz/rerun_logger.py); sizes bound the .rrd file and the logging cost."""

    max_points_per_scan: int = Field(
        5000, ge=0, description="scans are strided down to at most this many points for the recording (0: no scans)"
    )
    scan_every_n_frames: int = Field(1, ge=1, description="log every n-th scan (~60 KB per logged scan at 5000 points) (the others are cleared, not stale)")
    point_radius_ui: float = Field(1.5, gt=0.0, description="scan point size in UI points (screen space)")
    trajectory_block_frames: int = Field(
        100, ge=2, le=100000, description="odometry trajectory drawn in blocks of this many frames; a frame re-logs its block"
    )
    loop_block_edges: int = Field(
        50, ge=1, le=100000, description="loop edges drawn in blocks of this many; a new loop re-logs only its block"
    )
    log_graph_edges: bool = Field(True, description="draw the instance graph's kNN edges")


class SimulationConfig(_Strict):
    """Procedural world + HDL-64E simulator (simulation/); the sensor geometry itself is fixed (KITTI's)."""

    tile_size_m: float = Field(40.0, ge=10.0, le=200.0, description="world tiles are generated lazily at this size")
    neighbourhood_tiles: int = Field(2, ge=1, le=4, description="tiles around the sensor's tile in each ray-casting scene")
    tile_cache: int = Field(96, ge=9, description="tiles kept in memory (LRU)")
    scene_cache: int = Field(3, ge=1, description="ray-casting scenes (tile neighbourhoods) kept in memory")
    label_max_range_m: float = Field(50.0, gt=0.0, description="points beyond get label 0 (SemanticKITTI labels <= 50 m)")
    stuff_instance_ids: bool = Field(
        True, description="instance ids for buildings, fences, vegetation, trunks, poles, signs too (SemanticKITTI: things only)"
    )
    moving_objects: bool = Field(True, description="moving vehicles and pedestrians (ids 252-259)")
    range_noise_sigma_m: float = Field(
        0.007, ge=0.0, le=1.0, description="Gaussian range noise, independent per return (real KITTI rings: ~7 mm)"
    )
    ring_range_bias_sigma_m: float = Field(
        0.035, ge=0.0, le=1.0, description="each laser ring's own range offset, Gaussian with this sigma, fixed per world "
        "seed (real HDL-64E scans are smooth along a ring and step between rings)"
    )
    dropout_prob: float = Field(0.005, ge=0.0, lt=1.0, description="random loss of returns")
    detection_range_m: float = Field(62.0, gt=0.0, description="range of 50 % detection for reflectivity 0.3 head-on")
    foliage_depth_m: float = Field(
        0.14, ge=0.0, le=1.0, description="vegetation returns come from an exponential depth of this mean inside the "
        "foliage (rough leaf volumes, not surfaces; 0: off; session 16: 0.08)"
    )
    foliage_run_share: float = Field(
        0.85, ge=0.0, lt=1.0, description="share of the foliage depth's randomness that follows each laser's sweep "
        "(correlated from one firing to the next), so vegetation is smoother along a ring than across rings, as "
        "real vegetation reads (bench sim-realism's relief rows; 0: one independent depth per return, session 16)"
    )
    grass_depth_m: float = Field(
        0.015, ge=0.0, le=0.2, description="terrain (grass) returns come from an exponential depth of this mean below "
        "the top of the grass, normal to the ground (0: off)"
    )
    mesh_depth_m: float = Field(
        0.03, ge=0.0, le=1.0, description="returns from see-through (mesh) fences come from an exponential depth of this "
        "mean behind the face (0: off)"
    )
    facade_windows: bool = Field(
        True, description="building facades get recessed windows: a third of their returns are lost, the others "
        "come from the frame or the room behind (real walls are not flat planes)"
    )
    lane_offset_m: float = Field(
        1.6, ge=0.0, le=3.0, description="the route keeps this far right of the street's centreline (right-hand "
        "traffic: the facades, parked cars and poles on the right are nearer than those on the left)"
    )
    dark_returns: bool = Field(
        True, description="some returns read intensity 0, with a per-material probability measured on real scans "
        "(specular car paint: about half)"
    )
    intensity_texture: bool = Field(
        True, description="intensity readings vary per return (speckle) and per 1 m patch of a surface, and their class "
        "medians are calibrated on real scans (simulation/intensity_texture.py); off: one reflectivity per object"
    )
    intensity_floor_power: float = Field(
        0.2, ge=0.0, description="weak returns (Lambertian received power near this, 1 = reflectivity 0.3 head-on "
        "at detection_range_m) read intensity 0, as far grazing road does on real scans (0: off)"
    )
    ring_intensity_gain_sigma: float = Field(
        0.08, ge=0.0, le=1.0, description="each laser's own intensity calibration: a log-normal gain per ring with this "
        "log sigma, fixed per world seed (real HDL-64E: ~0.08, bench sim-realism's ring intensity step; 0: off)"
    )
    smooth_intensity_texture: bool = Field(
        True, description="the intensity texture is a smooth field fixed in the world with little per-return speckle "
        "on smooth surfaces, as real intensities vary smoothly along a ring (bench sim-realism's int. corr along), and "
        "each laser's gain acts before the reading is quantised; off: 1 m patches and more speckle (session 14)"
    )
    weak_laser_share: float = Field(
        0.08, ge=0.0, le=1.0, description="share of the lasers whose intensity reads 0.3-0.6 of the others', chosen "
        "per world seed (real HDL-64E: about 5 of the 64 rows are this dark; 0: off)"
    )
    laser_intensity_drift_sigma: float = Field(
        0.15, ge=0.0, le=1.0, description="each laser's intensity gain drifts smoothly over a sweep (log-normal with "
        "this sigma, a new draw every 4 deg of azimuth and every frame): real neighbours across rings correlate less "
        "than neighbours along a ring (0: off)"
    )
    dark_return_patches: bool = Field(
        True, description="dark returns (intensity 0) come in patches on a surface (a smooth field with a 1.5 m "
        "correlation length), as on real car paint and facades, instead of one coin per return; the share per "
        "material stays (bench sim-realism's zero after zero / zero below zero; off: session 15)"
    )
    dark_return_runs: float = Field(
        0.2, ge=0.0, lt=1.0, description="share of the dark returns' randomness that belongs to the laser: dark returns "
        "(intensity 0) then also come in runs along a laser's sweep, as on real scans, where a 0 is followed by a 0 "
        "along the ring more often than across rings (bench sim-realism's zero after zero / zero below zero; 0: off)"
    )
    guard_rails: bool = Field(
        True, description="crash barriers (fence) at the road edge along stretches of country roads and suburban "
        "streets without parking"
    )
    kerb_variety: bool = Field(
        True, description="kerbs of 8-16 cm and sidewalks flush with the road on about a fifth of the streets (off: a "
        "12 cm kerb everywhere)"
    )
    lumpy_hedges: bool = Field(
        True, description="hedges are rows of irregular lumps with uneven sides and top, as real ones read (bench "
        "sim-realism's vegetation relief across rings), instead of flat boxes (off: session 16)"
    )
    front_gardens: bool = Field(
        True, description="houses stand 2.5-9.5 m behind the sidewalk instead of 2.5-5.5 m: deeper lawns behind the "
        "garden fences (off: session 17)"
    )
    picket_fences: bool = Field(
        True, description="half the low garden fences are railings or picket fences that the rays see through, and "
        "60 % of see-through fences return by their slat pattern (pitch 8-22 cm) instead of one draw per ray, as "
        "the railing on KITTI 07 reads (off: session 17)"
    )
    ray_threads: int = Field(0, ge=0, description="ray-casting threads (0: all cores)")


class TrainingAugmentConfig(_Strict):
    """Augmentation of each training pair (matching/pair_dataset.py), each side independently."""

    max_yaw_deg: float = Field(180.0, ge=0.0, le=180.0, description="yaw uniform in [-max, max] (180: any, reverse revisits)")
    translation_jitter_m: float = Field(1.0, ge=0.0, description="horizontal offset uniform in a disc of this radius")
    z_jitter_m: float = Field(0.1, ge=0.0, description="vertical offset uniform in [-z, z]")
    max_dropout: float = Field(0.2, ge=0.0, lt=1.0, description="a fraction uniform in [0, max] of the instances is dropped")
    max_centroid_noise_m: float = Field(0.1, ge=0.0, description="per pair sigma uniform in [0, max] of Gaussian centroid noise")


class TrainingConfig(_Strict):
    """Matcher training (matching/training.py, ``sgm-odometry train``): data, pairs, optimiser, budget."""

    seed: int = Field(0, description="seed of the simulated worlds, pair sampling, augmentation and initialisation")
    train_sequences: list[str] = Field(default_factory=lambda: ["00", "01", "02", "03", "04", "05"], min_length=1)
    val_sequences: list[str] = Field(default_factory=lambda: ["06", "07"], min_length=1)
    frame_stride: int = Field(5, ge=1, description="cache every n-th frame of a sequence")
    consecutive_every: int = Field(2, ge=0, description="also cache the next frame of every n-th cached frame (0: never)")
    max_frames_per_sequence: int | None = Field(None, ge=2, description="cache at most this many frames per sequence")
    cache_dir: str | None = Field(None, description="instance cache root (null: $XDG_CACHE_HOME/sgm-odometry/instances)")
    pair_bin_edges_m: list[float] = Field(
        default_factory=lambda: [0.0, 3.0, 10.0, 20.0, 35.0], min_length=2, description="pair distance bins [m] (GT positions)"
    )
    pair_bin_weights: list[float] = Field(
        default_factory=lambda: [0.3, 0.3, 0.2, 0.2], min_length=1, description="sampling probability of each distance bin"
    )
    min_gt_matches: int = Field(3, ge=0, description="pairs with fewer GT correspondences are resampled")
    epochs: int = Field(100, ge=1, description="training epochs (the time budget max_minutes usually ends training first)")
    pairs_per_epoch: int = Field(512, ge=1, description="training pairs drawn per epoch")
    val_pairs: int = Field(192, ge=1, description="fixed validation pairs (val_sequences, yaw-augmented)")
    batch_size: int = Field(16, ge=1, description="pairs per optimiser step (paper: 32; 16 gives more steps in a CPU hour)")
    learning_rate: float = Field(1e-3, gt=0.0, description="Adam learning rate")
    lr_decay_per_epoch: float = Field(0.97, gt=0.0, le=1.0, description="learning rate factor after each epoch")
    weight_decay: float = Field(0.0, ge=0.0, description="Adam weight decay")
    grad_clip_norm: float = Field(1.0, ge=0.0, description="gradient norm clip (0: off)")
    ema_decay: float = Field(
        0.0, ge=0.0, lt=1.0,
        description="exponential moving average of the weights (parameters and BatchNorm statistics) per optimiser "
        "step, decay per step (0: off); validation and the exported weights then use the average",
    )
    threads: int = Field(2, ge=1, description="torch CPU threads while training")
    distill_from: str | None = Field(
        None, description="teacher weights file (any DeepSGM architecture, e.g. a wider network): the loss adds the "
        "cross-entropy of the student's assignment rows and columns to the teacher's on the same pairs (knowledge "
        "distillation; null: off)",
    )
    distill_weight: float = Field(0.5, ge=0.0, le=1.0, description="loss = (1 - w) ground-truth loss + w distillation loss")
    max_minutes: float = Field(60.0, ge=0.0, description="stop starting epochs once the next would exceed this (0: no limit)")
    select_metric: Literal["val_f1", "val_loss"] = Field(
        "val_f1", description="best checkpoint: highest F1 of validation IP/IR at T, or lowest validation loss"
    )
    augment: TrainingAugmentConfig = Field(default_factory=TrainingAugmentConfig)

    @field_validator("pair_bin_weights")
    @classmethod
    def _weights_ok(cls, v: list[float], info: Any) -> list[float]:
        edges = info.data.get("pair_bin_edges_m")
        if edges is not None and len(v) != len(edges) - 1:
            raise ValueError(f"need one weight per distance bin ({len(edges) - 1}), got {len(v)}")
        if any(w < 0 for w in v) or sum(v) <= 0:
            raise ValueError("bin weights must be >= 0 and not all 0")
        return v

    @field_validator("pair_bin_edges_m")
    @classmethod
    def _edges_ok(cls, v: list[float]) -> list[float]:
        if any(b <= a for a, b in zip(v, v[1:])) or v[0] < 0:
            raise ValueError("bin edges must be >= 0 and increasing")
        return v


class SegmentationTrainingConfig(_Strict):
    """Segmenter training (segmentation/training.py, ``sgm-odometry train segmenter``)."""

    seed: int = Field(0, description="seed of the simulated worlds (seed*1000+XX), crops, augmentation and initialisation")
    train_sequences: list[str] = Field(default_factory=lambda: ["00", "01", "02", "03", "04", "05"], min_length=1)
    train_world_seeds: list[int] | None = Field(
        None, min_length=1, description="simulated training worlds: each seed S adds the worlds S*1000+XX of every training "
        "sequence (null: [seed]; validation always uses seed; only with simulated data)"
    )
    val_sequences: list[str] = Field(default_factory=lambda: ["06", "07"], min_length=1)
    frame_stride: int = Field(10, ge=1, description="cache every n-th training frame")
    val_frame_stride: int = Field(20, ge=1, description="cache every n-th validation frame (offset by half of it)")
    max_frames_per_sequence: int | None = Field(None, ge=1, description="cache at most this many frames per sequence")
    cache_dir: str | None = Field(None, description="range-image cache root (null: $XDG_CACHE_HOME/sgm-odometry/segmentation)")
    image_width: int = Field(1024, ge=64, le=4096, description="range image columns W (rows: 64); multiple of 8 x stem_stride_w")
    widths: list[int] = Field(default_factory=lambda: [16, 32, 64, 96], min_length=2, description="stem + encoder stage widths")
    blocks: list[int] = Field(default_factory=lambda: [0, 1, 2], min_length=1, description="residual blocks per encoder stage")
    row_curvature: bool = Field(
        True, description="a 7th input channel: the range's curvature along each row (centimetre relief: hedges vs "
        "walls and fences; the shipped weights since v5)"
    )
    stem_stride_w: int = Field(
        1, ge=1, le=4, description="the stem conv strides the width by this (the head upsamples back; v1-v3: 2, since v4: 1)"
    )
    epochs: int = Field(40, ge=1, description="epochs (the time budget usually ends training first)")
    steps_per_epoch: int = Field(150, ge=1, description="optimiser steps per epoch")
    batch_size: int = Field(8, ge=1, description="crops per step")
    crop_width: int = Field(512, ge=16, description="training crops are this many columns wide")
    lr: float = Field(3e-3, gt=0.0, description="peak AdamW learning rate (cosine schedule)")
    lovasz_weight: float = Field(1.0, ge=0.0, description="weight of the Lovasz-softmax loss added to weighted CE (0: off)")
    rare_class_crops: float = Field(
        0.5, ge=0.0, le=1.0, description="share of the training crops centred on an instance class drawn with "
        "probability ~ 1 / sqrt(pixel frequency), in a frame that holds it (rare-class sampling; 0: crops anywhere, v1-v13)"
    )
    paste_crops: float = Field(
        0.0, ge=0.0, le=1.0, description="share of the training crops that get objects of paste_classes (drawn as the "
        "rare-class crops' classes) pasted in from other training frames at random azimuths, in front of what they "
        "hide (range-image object paste, after PolarMix; 0: off, v1-v16)"
    )
    paste_max_objects: int = Field(3, ge=1, le=16, description="object paste: 1 to this many objects per crop")
    paste_classes: list[str] = Field(
        default_factory=lambda: ["bicycle", "motorcycle", "truck", "other-vehicle", "person", "bicyclist", "motorcyclist"],
        description="object paste: the SemanticKITTI train classes cut out and pasted (absent ones are skipped)"
    )
    max_dropout: float = Field(0.1, ge=0.0, lt=1.0, description="a fraction uniform in [0, max] of the pixels is blanked")
    flip_y_prob: float = Field(0.5, ge=0.0, le=1.0, description="probability of mirroring a crop (y -> -y)")
    intensity_scale: float = Field(
        0.0, ge=0.0, lt=1.0, description="crop intensities are scaled by a factor uniform in [1 - s, 1 + s] (0: off)"
    )
    intensity_noise: float = Field(0.0, ge=0.0, le=0.5, description="per-pixel intensity noise, sigma uniform in [0, this]")
    range_noise_m: float = Field(0.0, ge=0.0, le=1.0, description="points move along their ray by noise of sigma uniform in [0, this] [m]")
    ring_bias_m: float = Field(
        0.0, ge=0.0, le=1.0, description="each row (laser ring) moves along its rays by one Gaussian offset, sigma uniform in "
        "[0, this] [m]"
    )
    ring_dropout: float = Field(0.0, ge=0.0, lt=1.0, description="a fraction uniform in [0, this] of the rows (laser rings) is blanked")
    height_jitter_m: float = Field(0.0, ge=0.0, le=1.0, description="z of a crop shifts by an offset uniform in [-this, this] [m]")
    pitch_jitter_deg: float = Field(0.0, ge=0.0, le=10.0, description="x, y, z rotate about y by an angle uniform in [-this, this]")
    roll_jitter_deg: float = Field(0.0, ge=0.0, le=10.0, description="x, y, z rotate about x by an angle uniform in [-this, this]")
    intensity_dropout: float = Field(0.0, ge=0.0, le=1.0, description="probability that a crop's intensities are replaced by their median")
    ring_intensity_gain: float = Field(
        0.0, ge=0.0, le=1.0, description="each row's (laser ring's) intensities are scaled by its own log-normal gain, log sigma "
        "uniform in [0, this] (per-laser intensity calibration)"
    )
    intensity_field: float = Field(
        0.0, ge=0.0, le=1.0, description="intensities are scaled by a smooth random log-normal field, log sigma uniform in "
        "[0, this], correlated over 4-48 columns and 1-4 rows (real intensities vary smoothly along a ring)"
    )
    max_minutes: float = Field(55.0, ge=0.0, description="wall-clock budget of one training run (0: none)")
    threads: int = Field(1, ge=0, description="torch threads while training (0: leave torch's setting)")
    precision: Literal["auto", "float32", "bfloat16"] = Field(
        "auto", description="arithmetic of the training passes: bfloat16 autocast (float32 weights and optimiser) is "
        "~2x faster where the CPU multiplies bfloat16 natively (Intel AMX); auto: bfloat16 on such CPUs"
    )

    @field_validator("paste_classes")
    @classmethod
    def _paste_train_classes(cls, v: list[str]) -> list[str]:
        return _known_train_classes(v)


def _known_train_classes(v: list[str]) -> list[str]:
    """``v`` unchanged if every name is a SemanticKITTI train class, else a ValueError naming the others."""
    from sgm_odometry.labelmap import semantic_kitti

    known = set(semantic_kitti().train_names.values()) - {"unlabeled"}
    bad = [c for c in v if c not in known]
    if bad:
        raise ValueError(f"unknown SemanticKITTI train classes {bad}; use names like car, truck, other-vehicle")
    return v


class SegmentationConfig(_Strict):
    """Built-in range-image segmenter (segmentation/), used by ``data.labels: predicted`` and ``segment``."""

    weights_path: str | None = Field(
        None, description="segmenter weights (.pt); null: the weights shipped in sgm_odometry/segmentation/weights/segmenter.pt"
    )
    inference_threads: int = Field(1, ge=0, description="torch threads while segmenting (0: leave torch's setting)")
    inference_precision: Literal["auto", "float32", "bfloat16"] = Field(
        "auto", description="the network's arithmetic: bfloat16 is ~2x faster where the CPU multiplies it natively "
        "(Intel AMX) and changes ~0.4 % of the pixel labels; auto: bfloat16 on such CPUs, float32 elsewhere"
    )
    inference_graph: Literal["auto", "eager", "frozen", "fused"] = Field(
        "auto", description="how the network runs: eager (the torch module), frozen (TorchScript trace + freeze, the "
        "weights prepacked once: same logits, ~40 % faster in float32), fused (frozen with oneDNN Graph fusion: each "
        "conv one kernel with its addition and leaky ReLU, ~2x faster than eager in bfloat16, ~0.3 % of the pixel "
        "argmaxes change); auto: fused in bfloat16, frozen in float32. Traced per input shape on first use (~1 s)"
    )
    test_time_flip: bool = Field(
        False, description="also segment the scan mirrored about the x-z plane (y -> -y, as the training's flip "
        "augmentation) in the same network batch and average the two logit images: +0.005 held-out sim and +0.007 "
        "real mIoU for one more network pass (in bfloat16 +6-11 ms per scan with 2 threads, +16 with 1)"
    )
    intensity_normalisation: Literal["none", "quantile", "quantile_running"] = Field(
        "quantile", description="intensity histogram matching onto the training data's reference quantiles (stored in "
        "the weights; weights without them run on raw intensities): quantile matches each scan's distribution, "
        "quantile_running a running estimate over the scans so far (the sensor's); training uses and stores it"
    )
    knn_window: int = Field(5, ge=1, le=15, description="kNN clean-up: odd side of the pixel window searched per point")
    knn_k: int = Field(5, ge=1, le=100, description="kNN clean-up: voting neighbours")
    knn_cutoff_m: float = Field(1.0, gt=0.0, description="kNN clean-up: neighbours farther in range do not vote")
    knn_all_points: bool = Field(
        True, description="kNN clean-up votes for every point (RangeNet++; the points within the cutoff of the range "
        "their pixel shows take that range's vote, once per pixel): +0.003 held-out sim, +0.014 real mIoU for ~5 ms "
        "per scan; false: only for points farther than the cutoff in range from the point their pixel shows"
    )
    object_vote_classes: list[str] = Field(
        default_factory=lambda: ["car", "truck", "other-vehicle"], description="after the kNN clean-up the points "
        "predicted as one of these SemanticKITTI train classes are clustered together and each cluster takes the one "
        "of them with the largest summed probability (a truck's cab and box are one object); []: no vote"
    )
    object_vote_tolerance_m: float = Field(0.5, gt=0.0, le=5.0, description="object vote: Euclidean clustering tolerance")
    see_through_classes: list[str] = Field(
        default_factory=lambda: ["fence"], description="before the kNN clean-up a pixel of one of these "
        "SemanticKITTI train classes lying more than see_through_gap_m behind pixels of its class on both sides "
        "along its ring (seen through a railing's gap) takes its best other class; []: no fix"
    )
    see_through_gap_m: float = Field(1.0, gt=0.0, description="see-through fix: range gap behind the fence [m]")
    see_through_columns: int = Field(3, ge=1, le=16, description="see-through fix: pixels searched on each side "
                                     "along the ring")
    training: SegmentationTrainingConfig = Field(default_factory=SegmentationTrainingConfig)

    @field_validator("knn_window")
    @classmethod
    def _odd(cls, v: int) -> int:
        if v % 2 != 1:
            raise ValueError("knn_window must be odd")
        return v

    @field_validator("object_vote_classes", "see_through_classes")
    @classmethod
    def _train_classes(cls, v: list[str]) -> list[str]:
        return _known_train_classes(v)


class Config(_Strict):
    """Root configuration."""

    data: DataConfig = Field(default_factory=DataConfig)
    semantics: SemanticsConfig = Field(default_factory=SemanticsConfig)
    matching: MatchingConfig = Field(default_factory=MatchingConfig)
    registration: RegistrationConfig = Field(default_factory=RegistrationConfig)
    odometry: OdometryConfig = Field(default_factory=OdometryConfig)
    frontend: FrontendConfig = Field(default_factory=FrontendConfig)
    backend: BackendConfig = Field(default_factory=BackendConfig)
    loop_closure: LoopClosureConfig = Field(default_factory=LoopClosureConfig)
    viz: VizConfig = Field(default_factory=VizConfig)
    simulation: SimulationConfig = Field(default_factory=SimulationConfig)
    training: TrainingConfig = Field(default_factory=TrainingConfig)
    segmentation: SegmentationConfig = Field(default_factory=SegmentationConfig)


# --------------------------------------------------------------------------------------------------


def _deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in override.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict) and k != "classes":
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def _format_errors(source: str, err: ValidationError) -> str:
    parts = []
    for e in err.errors():
        path = ".".join(str(p) for p in e["loc"]) or "<root>"
        if e["type"] == "extra_forbidden":
            parts.append(f"unknown key '{path}'")
        else:
            parts.append(f"'{path}': {e['msg']}")
    return f"{source}: invalid config: " + "; ".join(parts) + " (see configs/default.yaml for every key)"


def config_from_dict(data: dict[str, Any] | None, source: str = "<config>") -> Config:
    """Validate a (partial) config mapping merged over the defaults. Raises ConfigError."""
    defaults = Config().model_dump(mode="python")
    merged = _deep_merge(defaults, data or {})
    try:
        return Config.model_validate(merged)
    except ValidationError as err:
        raise ConfigError(_format_errors(source, err)) from None


def load_config(path: Path | str | None = None, overrides: dict[str, Any] | None = None) -> Config:
    """Defaults, merged with the YAML file at ``path`` (if any), merged with ``overrides`` (if any)."""
    data: dict[str, Any] = {}
    source = "<defaults>"
    if path is not None:
        path = Path(path)
        source = str(path)
        if not path.is_file():
            raise ConfigError(f"{path}: config file not found")
        try:
            loaded = yaml.safe_load(path.read_text())
        except yaml.YAMLError as err:
            mark = getattr(err, "problem_mark", None)
            where = f":{mark.line + 1}" if mark is not None else ""
            raise ConfigError(f"{path}{where}: not valid YAML ({getattr(err, 'problem', err)})") from None
        if loaded is None:
            loaded = {}
        if not isinstance(loaded, dict):
            raise ConfigError(f"{path}: top level must be a mapping of sections (data:, semantics:, ...)")
        data = loaded
    if overrides:
        data = _deep_merge(data, overrides)
    return config_from_dict(data, source)


def dump_config(config: Config) -> str:
    """The config as YAML text, every key, in declaration order."""
    return yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False, default_flow_style=False)


def resolve_for_dataset(config: Config, simulated: bool) -> Config:
    """``config`` with its data-dependent ``auto`` settings decided for a dataset (``simulated``: written by the
    simulator): ``odometry.kiss_icp.correct_kitti_scan`` auto -> not simulated. Other settings unchanged."""
    kiss = config.odometry.kiss_icp
    if kiss.correct_kitti_scan != "auto":
        return config
    odo = config.odometry.model_copy(update={"kiss_icp": kiss.model_copy(update={"correct_kitti_scan": not simulated})})
    return config.model_copy(update={"odometry": odo})
