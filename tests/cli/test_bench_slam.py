"""bench slam helpers (the full bench runs on real-sized data outside the tests)."""

from __future__ import annotations

from pathlib import Path

import pytest

from sgm_odometry.cli.bench_slam import _stage_times


def test_stage_times_from_stats_csv(tmp_path: Path) -> None:
    p = tmp_path / "stats.csv"
    p.write_text(
        "frame,path,t_load_ms,t_register_ms,t_total_ms\n"
        "0,kiss_icp,,10,12\n"
        "1,deepsgm,2,20,25\n"
        "2,deepsgm,4,60,70\n"
    )
    st = _stage_times(p)
    assert set(st) == {"load", "register", "total"}  # empty cells are skipped, non-time columns ignored
    assert st["register"]["mean"] == pytest.approx(30.0) and st["register"]["median"] == pytest.approx(20.0)
    assert st["load"]["mean"] == pytest.approx(3.0)
    assert st["total"]["p90"] == pytest.approx(61.0)


def test_bench_slam_interleaved_baseline_equals_sequential(tmp_path: Path) -> None:
    import json

    from sgm_odometry.cli.app import main
    from sgm_odometry.io.provenance import write_simulation_marker
    from sgm_odometry.simulation import LidarSimulator, make_route, write_sequence

    route = make_route("test", None, frames=8, seed=5)
    write_simulation_marker(write_sequence(LidarSimulator(route, seed=5), tmp_path / "d", "00"), {"seed": 5})
    out = {}
    for mode in ("interleaved", "sequential"):
        j = tmp_path / f"{mode}.json"
        argv = ["bench", "slam", "--data", str(tmp_path / "d"), "--no-external", "--out", str(tmp_path / mode), "--json", str(j)]
        assert main(argv + (["--sequential"] if mode == "sequential" else [])) == 0
        out[mode] = json.loads(j.read_text())
    a, b = out["interleaved"]["kiss_icp"], out["sequential"]["kiss_icp"]
    assert a["ate_se3_m"] == pytest.approx(b["ate_se3_m"], abs=1e-9)  # the same baseline, only timed beside ours
    assert out["interleaved"]["frames"] == 8 and out["interleaved"]["fps"] > 0
    assert out["interleaved"]["per_frame_cost_ratio"] > 0
