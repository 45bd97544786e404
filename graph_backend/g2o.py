"""3D g2o pose-graph files: exact-precision writer and a numpy reader (through ``gtsam.readG2o``).

``gtsam.writeG2o`` prints 6 significant digits (centimetres at KITTI's kilometre scale) and rejects
robust noise models, so :func:`write_g2o` writes the same format itself with full float64 precision.
g2o orders an edge's information matrix **translation first**; gtsam orders it rotation first, and the
writer permutes the blocks (the round-trip test checks this with distinct rotation/translation sigmas).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import gtsam
import numpy as np

from graph_backend.errors import GraphBackendError


# rotation-first (gtsam) index -> translation-first (g2o) order
_G2O_ORDER = np.array([3, 4, 5, 0, 1, 2])


def write_g2o(
    path: str | os.PathLike[str],
    keys: np.ndarray,
    poses: np.ndarray,
    edges: np.ndarray,
    T_i_j: np.ndarray,
    information: np.ndarray,
) -> None:
    """Write vertices and SE(3) edges as ``VERTEX_SE3:QUAT`` / ``EDGE_SE3:QUAT`` lines (``%.17g``).

    Args:
        keys: ``(N,)`` vertex ids; poses: ``(N,4,4)`` ``T_world_frame``.
        edges: ``(M,2)`` ``(i, j)``; T_i_j: ``(M,4,4)`` measured pose of ``j`` in ``i``.
        information: ``(M,6,6)`` information matrices in gtsam's rotation-first order.
    """
    p = Path(path)
    if not p.parent.is_dir():
        raise GraphBackendError(f"write_g2o: folder {p.parent} does not exist; create it first")
    keys = np.asarray(keys, dtype=np.int64).reshape(-1)
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    T_i_j = np.asarray(T_i_j, dtype=np.float64).reshape(-1, 4, 4)
    information = np.asarray(information, dtype=np.float64).reshape(-1, 6, 6)
    if len(keys) != len(poses) or not (len(edges) == len(T_i_j) == len(information)):
        raise GraphBackendError("write_g2o: keys/poses or edges/T_i_j/information lengths differ")

    def pose_fields(M: np.ndarray) -> list[float]:
        q = gtsam.Rot3(M[:3, :3]).toQuaternion()
        return [*M[:3, 3].tolist(), q.x(), q.y(), q.z(), q.w()]

    iu = np.triu_indices(6)
    lines = [
        "VERTEX_SE3:QUAT %d %s" % (k, " ".join("%.17g" % v for v in pose_fields(M)))
        for k, M in zip(keys.tolist(), poses, strict=True)
    ]
    for (i, j), M, info in zip(edges.tolist(), T_i_j, information, strict=True):
        info_g2o = info[np.ix_(_G2O_ORDER, _G2O_ORDER)][iu]
        fields = pose_fields(M) + info_g2o.tolist()
        lines.append("EDGE_SE3:QUAT %d %d %s" % (i, j, " ".join("%.17g" % v for v in fields)))
    p.write_text("\n".join(lines) + "\n")


@dataclass(frozen=True)
class G2oGraph:
    """Contents of a 3D g2o file.

    Attributes:
        keys: ``(N,)`` int64 vertex ids (frame indices), sorted.
        poses: ``(N,4,4)`` float64 ``T_world_frame`` per vertex, in ``keys`` order.
        edges: ``(M,2)`` int64 ``(i, j)`` per edge, in file order.
        T_i_j: ``(M,4,4)`` float64 measured pose of ``j`` in ``i`` per edge.
        sigmas: ``(M,6)`` float64 rotation-first ``[rx,ry,rz,tx,ty,tz]`` standard deviations per edge
            (square roots of the covariance diagonal).
    """

    keys: np.ndarray
    poses: np.ndarray
    edges: np.ndarray
    T_i_j: np.ndarray
    sigmas: np.ndarray


def read_g2o(path: str | os.PathLike[str]) -> G2oGraph:
    """Read a 3D (``VERTEX_SE3:QUAT`` / ``EDGE_SE3:QUAT``) g2o file with ``gtsam.readG2o``.

    Raises:
        GraphBackendError: the file is missing or gtsam cannot parse it.
    """
    p = Path(path)
    if not p.is_file():
        raise GraphBackendError(f"read_g2o: {p} does not exist")
    try:
        graph, values = gtsam.readG2o(str(p), True)
    except RuntimeError as exc:
        raise GraphBackendError(f"read_g2o: {p}: cannot parse as 3D g2o ({exc})") from exc
    keys = np.array(sorted(int(k) for k in values.keys()), dtype=np.int64)
    poses = np.array([values.atPose3(int(k)).matrix() for k in keys], dtype=np.float64).reshape(-1, 4, 4)
    edges, T, sig = [], [], []
    for n in range(graph.size()):
        f = graph.at(n)
        if not isinstance(f, gtsam.BetweenFactorPose3):
            continue
        edges.append([int(k) for k in f.keys()])
        T.append(f.measured().matrix())
        cov = np.asarray(f.noiseModel().covariance(), dtype=np.float64)
        sig.append(np.sqrt(np.diag(cov)))
    return G2oGraph(
        keys=keys,
        poses=poses,
        edges=np.array(edges, dtype=np.int64).reshape(-1, 2),
        T_i_j=np.array(T, dtype=np.float64).reshape(-1, 4, 4),
        sigmas=np.array(sig, dtype=np.float64).reshape(-1, 6),
    )
