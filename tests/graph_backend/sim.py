"""Small generated pose-graph scenarios for the graph_backend tests (numpy + gtsam only)."""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

SIDE_M = 40.0
STEP_M = 1.0
PER_LAP = int(4 * SIDE_M / STEP_M)  # 160 frames per lap


def square_laps(laps: int = 2) -> np.ndarray:
    """GT ``T_world_frame`` (N,4,4) driving ``laps`` times around a 40 m square (1 m steps, gentle z wave).

    Frame 0 is the identity; heading turns by 90 degrees at each corner.
    """
    n = laps * PER_LAP
    T = np.tile(np.eye(4), (n, 1, 1))
    corners = np.array([[0.0, 0.0], [SIDE_M, 0.0], [SIDE_M, SIDE_M], [0.0, SIDE_M]])
    for k in range(n):
        s = (k % PER_LAP) * STEP_M
        side, along = int(s // SIDE_M), s % SIDE_M
        a, b = corners[side], corners[(side + 1) % 4]
        d = (b - a) / SIDE_M
        yaw = np.arctan2(d[1], d[0])
        T[k, :2, 3] = a + along * d
        T[k, 2, 3] = 0.5 * np.sin(2 * np.pi * s / (4 * SIDE_M))
        T[k, :3, :3] = gtsam.Rot3.Yaw(yaw).matrix()
    return T


def relative(T_world: np.ndarray, i: int, j: int) -> np.ndarray:
    """GT ``T_i_j = inv(T_world_i) @ T_world_j``."""
    return np.linalg.inv(T_world[i]) @ T_world[j]


def perturb(T: np.ndarray, sigmas: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``T @ Exp(xi)`` with ``xi ~ N(0, diag(sigmas^2))`` in gtsam's rotation-first tangent order."""
    xi = rng.normal(size=6) * sigmas
    return T @ gtsam.Pose3.Expmap(xi).matrix()


@dataclass
class Scenario:
    gt: np.ndarray  # (N,4,4) T_world_frame
    odom: np.ndarray  # (N-1,4,4) noisy T_k_k+1
    loops: list[tuple[int, int, np.ndarray]]  # (i, j, noisy T_i_j), i later than j


def make_scenario(
    odom_sigmas: np.ndarray, loop_sigmas: np.ndarray, seed: int = 0, laps: int = 2, loop_every: int = 10
) -> Scenario:
    """Noisy odometry along :func:`square_laps` and true loops from lap >= 2 back to lap 1 every ``loop_every`` frames."""
    rng = np.random.default_rng(seed)
    gt = square_laps(laps)
    odom = np.array([perturb(relative(gt, k, k + 1), odom_sigmas, rng) for k in range(len(gt) - 1)])
    loops = [
        (i, i % PER_LAP, perturb(relative(gt, i, i % PER_LAP), loop_sigmas, rng))
        for i in range(PER_LAP, len(gt), loop_every)
    ]
    return Scenario(gt, odom, loops)


def position_rmse_m(est: np.ndarray, gt: np.ndarray) -> float:
    """RMSE of positions (no alignment: the first pose is fixed to the GT first pose)."""
    return float(np.sqrt(np.mean(np.sum((est[:, :3, 3] - gt[:, :3, 3]) ** 2, axis=1))))


ODOM_SIGMAS = np.array([0.002, 0.002, 0.005, 0.02, 0.02, 0.02])  # rotation first (rad), then m
LOOP_SIGMAS = np.array([0.002, 0.002, 0.002, 0.05, 0.05, 0.05])

# lap 2, frames 160 and 240: GT positions (0, 0) and (40, 40), 56.6 m apart
FALSE_I, FALSE_J = 240, 160


def build_graph(
    sc: Scenario,
    *,
    true_loops: bool = True,
    false_loop: tuple[int, int] | None = None,
    kernel: str = "cauchy",
    incremental: bool = False,
    **graph_kwargs: object,
):
    """Feed ``sc`` into a PoseGraph frame by frame; returns ``(graph, false_loop_handle_or_None)``.

    The false loop claims ``T_i_j = I`` between two frames far apart; it is added when frame ``i`` arrives.
    """
    from graph_backend import PoseGraph

    g = PoseGraph(**graph_kwargs)
    g.add_first_pose(0, sc.gt[0])
    by_frame = {i: (j, T) for i, j, T in sc.loops}
    false_h = None
    for n, T in enumerate(sc.odom):
        g.add_odometry(n, n + 1, T, ODOM_SIGMAS)
        if true_loops and n + 1 in by_frame:
            j, T_ij = by_frame[n + 1]
            g.add_loop(n + 1, j, T_ij, LOOP_SIGMAS, kernel=kernel)
        if false_loop is not None and n + 1 == false_loop[0]:
            false_h = g.add_loop(false_loop[0], false_loop[1], np.eye(4), LOOP_SIGMAS, kernel=kernel)
        if incremental:
            g.update(return_poses=False)
    return g, false_h
