"""Loop closure: keyframes, rotation-invariant instance-graph retrieval, geometric verification.

``keyframes`` (selection, :class:`Keyframe`, :class:`KeyframeDatabase`), ``descriptor`` (global and
per-instance descriptors, correspondence proposals), ``detector`` (:class:`LoopDetector`), ``verify``
(:class:`GeometricVerifier`, imports open3d: import it explicitly) and ``closer`` (:class:`LoopCloser`, the
per-frame facade the pipeline uses, via :func:`make_loop_closer`).
"""

from sgm_odometry.loop_closure.descriptor import (
    DescriptorParams,
    GraphDescriptor,
    compute_descriptor,
    local_match_score,
    propose_correspondences,
    similarity,
    similarity_matrix,
)
from sgm_odometry.loop_closure.closer import LoopCloser, make_loop_closer
from sgm_odometry.loop_closure.detector import LoopCandidate, LoopDetection, LoopDetector, LoopResult
from sgm_odometry.loop_closure.keyframes import (
    Keyframe,
    KeyframeDatabase,
    KeyframeSelector,
    downsample_scan,
    make_keyframe,
)

__all__ = [
    "DescriptorParams",
    "GraphDescriptor",
    "Keyframe",
    "KeyframeDatabase",
    "KeyframeSelector",
    "LoopCandidate",
    "LoopCloser",
    "LoopDetection",
    "LoopDetector",
    "LoopResult",
    "compute_descriptor",
    "downsample_scan",
    "local_match_score",
    "make_keyframe",
    "make_loop_closer",
    "propose_correspondences",
    "similarity",
    "similarity_matrix",
]
