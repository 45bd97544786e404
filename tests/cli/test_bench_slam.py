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
