"""The demo re-simulates its data when an older simulator (or another seed) wrote it, and reuses it otherwise."""

from __future__ import annotations

from pathlib import Path

import pytest

import sgm_odometry.simulation as simulation
from sgm_odometry.cli.cmd_demo import _ensure_simulated
from sgm_odometry.datasets.synthetic import simulation_metadata
from sgm_odometry.io.provenance import write_simulation_marker


def _fake_sequence(root: Path, frames: int, marker: dict | None) -> None:
    seq = root / "sequences" / "00"
    (seq / "velodyne").mkdir(parents=True)
    for i in range(frames):
        (seq / "velodyne" / f"{i:06d}.bin").write_bytes(b"")
    (root / "poses").mkdir()
    (root / "poses" / "00.txt").write_text("")
    if marker is not None:
        write_simulation_marker(seq, marker)


@pytest.mark.parametrize("case", ["current", "old_simulator", "other_seed"])
def test_demo_data_is_reused_only_when_this_simulator_wrote_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                              case: str) -> None:
    calls: list[str] = []

    def fake_write(sim, root, seq, overwrite=False, progress=None):  # type: ignore[no-untyped-def]
        calls.append(seq)
        return Path(root) / "sequences" / seq

    monkeypatch.setattr(simulation, "write_sequence", fake_write)
    marker = simulation_metadata("test", 0, 92)
    if case == "old_simulator":
        marker["simulator_code_hash"] = "0000000000000000"
    elif case == "other_seed":
        marker["seed"] = 5
    _fake_sequence(tmp_path, 92, marker)
    _ensure_simulated(tmp_path, "test", None, 0, None)
    assert calls == ([] if case == "current" else ["00"])
