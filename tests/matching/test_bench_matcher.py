"""``sgm-odometry bench matcher``: runs on tiny synthetic scenes with the shipped weights and writes its JSON."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from sgm_odometry.cli import bench_matcher
from sgm_odometry.errors import SgmError
from sgm_odometry.matching.matcher import SHIPPED_WEIGHTS


def _args(tmp_path: Path, **kw: object) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    bench_matcher.add_arguments(p)
    ns = p.parse_args(["--json", str(tmp_path / "m.json")])
    for k, v in kw.items():
        setattr(ns, k, v)
    return ns


@pytest.mark.skipif(not SHIPPED_WEIGHTS.is_file(), reason="no shipped DeepSGM weights in this checkout")
def test_bench_matcher_writes_figures_per_size(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = _args(tmp_path, instances="8,20", repeats=2, warmup=1)
    assert bench_matcher.run(args) == 0
    out = json.loads((tmp_path / "m.json").read_text())
    assert [r["instances"] for r in out["sizes"]] == [8, 20]
    for r in out["sizes"]:
        for key in ("ms_per_pair_median", "ms_per_frame_cached_median", "cpu_ms_per_pair_median",
                    "ms_encode_scene_median", "ms_match_encoded_median"):
            assert r[key] > 0
    assert out["threads"] == 1 and out["target_ms"] == 20.0
    assert out["target_met_pair"] is None  # 200 instances were not measured
    assert out["malloc_tuning"] is False  # parsed without the CLI's top-level options: nothing was tuned
    assert "pair (2 encodes + match)" in capsys.readouterr().out


@pytest.mark.parametrize("bad", ["abc", "2", ""])
def test_bench_matcher_rejects_bad_sizes(tmp_path: Path, bad: str) -> None:
    with pytest.raises(SgmError, match="--instances"):
        bench_matcher.run(_args(tmp_path, instances=bad))
