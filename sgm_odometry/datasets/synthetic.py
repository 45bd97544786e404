"""In-memory simulated sequence: the same frames ``sgm-odometry simulate`` writes, without the disk.

Scans are ray-cast on demand (deterministic per seed and frame index, any access order); nothing but the
simulator's bounded tile/scene caches is kept between calls.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.io.calib import Calib
from sgm_odometry.types import Scan


def simulation_seed(seed: int, sequence: str) -> int:
    """World seed of simulated training sequence XX: ``seed * 1000 + int(XX)`` (a hash for non-numeric names), so
    sequences differ (the KITTI routes all start at the origin)."""
    try:
        num = int(sequence)
    except ValueError:
        num = int(hashlib.sha256(sequence.encode()).hexdigest()[:6], 16)
    return int(seed) * 1000 + num


def code_fingerprint(source: str) -> str:
    """The code of a Python source without its comments, docstrings and layout (``ast.dump`` of the tree with the
    docstrings removed), so that edits to the documentation alone do not change it. Falls back to the text itself
    when it does not parse."""
    import ast

    try:
        tree = ast.parse(source)
    except SyntaxError:
        return source
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and body
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree)


def simulator_code_hash() -> str:
    """Hash of the simulator's code (``sgm_odometry/simulation/*.py``, without comments and docstrings:
    :func:`code_fingerprint`): caches of simulated training data key on it, so they are regenerated when the
    simulator changes, and kept when only its documentation does."""
    import sgm_odometry.simulation as sim

    h = hashlib.sha256()
    for f in sorted(Path(sim.__file__).parent.glob("*.py")):
        h.update(f.name.encode() + code_fingerprint(f.read_text(encoding="utf-8")).encode())
    return h.hexdigest()[:16]


def simulation_metadata(route_name: str, seed: int, frames: int) -> dict[str, Any]:
    """What a simulated sequence's marker records: route, seed, frames, simulator code hash, package version."""
    from sgm_odometry import __version__

    return {"route": route_name, "seed": int(seed), "frames": int(frames), "simulator_code_hash": simulator_code_hash(),
            "version": __version__}


class SyntheticDataset:
    """A simulated KITTI-like sequence implementing the Dataset protocol.

    Args:
        route: built-in route name (``demo``, ``test``); ignored when ``poses_file`` is given.
        poses_file: a KITTI pose file (camera frame) to drive instead.
        frames: number of frames (first N of the route); None = the whole route.
        seed: world/noise seed.
        sequence: sequence name reported (default ``"00"``).
        config: a ``SimulationConfig`` (or None for defaults).
    """

    def __init__(self, route: str | None = "test", poses_file: Path | str | None = None, frames: int | None = None,
                 seed: int = 0, sequence: str = "00", config=None) -> None:  # type: ignore[no-untyped-def]
        from sgm_odometry.simulation import LidarSimulator, SimSettings, make_route

        r = make_route(None if poses_file is not None else route, poses_file, frames=frames, seed=seed)
        self.sequence = str(sequence)
        self.simulator = LidarSimulator(r, seed=seed, settings=SimSettings.from_config(config))
        self._indices = np.arange(len(r), dtype=np.int64)

    @property
    def simulated(self) -> bool:
        """Always True (see ``KittiDataset.simulated``)."""
        return True

    @property
    def frame_indices(self) -> NDArray[np.int64]:
        return self._indices

    @property
    def calib(self) -> Calib:
        return self.simulator.route.calib

    def scan(self, frame_index: int) -> Scan:
        from sgm_odometry.errors import DataError

        i = int(frame_index)
        if not 0 <= i < len(self._indices):
            raise DataError(f"synthetic sequence {self.sequence}: frame {i:06d} is not present ({len(self)} frames)")
        f = self.simulator.simulate(i)
        return Scan(frame_index=i, points=f.points, semantic_raw=f.semantic_raw, instance_id=f.instance_id,
                    timestamp_s=float(i) * 0.1)

    def gt_poses_lidar(self) -> NDArray[np.float64] | None:
        """(N,4,4) ``T_world_lidar`` of every frame."""
        return self.simulator.route.T_world_lidar.copy()

    def gt_poses_camera(self) -> NDArray[np.float64]:
        """(N,4,4) ``T_world_cam`` (what poses/XX.txt holds)."""
        return self.simulator.route.camera_poses()

    def timestamps_s(self) -> NDArray[np.float64] | None:
        return self.simulator.route.timestamps_s

    def __len__(self) -> int:
        return int(self._indices.shape[0])

    def __iter__(self) -> Iterator[Scan]:
        for i in self._indices:
            yield self.scan(int(i))
