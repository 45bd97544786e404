"""Loop-closure metrics from loops.csv: true/false/ambiguous, precision, recall over revisits, loop-pose RR."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.cli.app import main
from sgm_odometry.errors import EvaluationError
from sgm_odometry.evaluation.loops import loop_metrics, loop_table_from_records, read_loops_csv, revisit_runs
from sgm_odometry.io.loops_csv import LoopRecord, LoopsCsvWriter
from tests.evaluation.synth import rot_y, write_kitti


def _two_laps(n_per_lap: int = 300, radius_m: float = 50.0) -> np.ndarray:
    """Two laps of a circle in the x-z plane (revisit in lap 2), ~1 m per frame."""
    a = np.linspace(0.0, 4 * np.pi, 2 * n_per_lap, endpoint=False)
    P = np.tile(np.eye(4), (a.size, 1, 1))
    P[:, :3, :3] = rot_y(-a)
    P[:, 0, 3] = radius_m * np.cos(a) - radius_m
    P[:, 2, 3] = radius_m * np.sin(a)
    return P


def _rel(P: np.ndarray, m: int, q: int) -> np.ndarray:
    return np.linalg.inv(P[m]) @ P[q]


def test_revisits_on_two_laps() -> None:
    P = _two_laps()
    flag, runs = revisit_runs(P[:, :3, 3])
    # lap 2 starts at 300; frames 297-299 are already < 3 m from frame 0 (~1.05 m per frame)
    assert len(runs) == 1 and 296 <= runs[0][0] <= 300 and runs[0][1] == 599
    assert not flag[:296].any() and flag[300:].all()


def test_loop_metrics_counts_and_rr(tmp_path: Path) -> None:
    P = _two_laps()
    bad_pose = _rel(P, 10, 310).copy()
    bad_pose[:3, 3] += [3.0, 0.0, 0.0]  # 3 m off -> fails RR
    recs = [
        LoopRecord(310, 10, True, 0.9, 20, "accepted", _rel(P, 10, 310)),  # true, good pose
        LoopRecord(350, 50, True, 0.8, 15, "accepted", bad_pose),  # true, bad pose
        LoopRecord(400, 250, True, 0.7, 12, "accepted", np.eye(4)),  # false (> 20 m)
        LoopRecord(420, 115, True, 0.6, 11, "accepted", None),  # ambiguous? distance computed below
        LoopRecord(500, 200, False, 0.1, 3, "low_fitness: 0.1 < 0.5", None),  # rejected true candidate
    ]
    d_amb = np.linalg.norm(P[420, :3, 3] - P[115, :3, 3])
    assert 3.0 < d_amb < 20.0, d_amb
    with (tmp_path / "loops.csv").open("w") as fh:
        w = LoopsCsvWriter(fh)
        for r in recs:
            w.write(r)
    table = read_loops_csv(tmp_path / "loops.csv")
    m = loop_metrics(P, table)
    assert (m["accepted"], m["accepted_true"], m["accepted_false"], m["accepted_ambiguous"]) == (4, 2, 1, 1)
    assert m["precision"] == pytest.approx(2 / 3)
    assert m["candidates_true"] == 3 and m["recall_candidates"] == pytest.approx(2 / 3)
    assert m["revisits"] == 1 and m["revisits_closed"] == 1
    assert m["loop_pose_pairs"] == 3 and m["loop_pose_rr"] == pytest.approx(1 / 3)
    assert loop_metrics(P, loop_table_from_records(recs)) == m


def test_loops_csv_aliases_and_errors(tmp_path: Path) -> None:
    (tmp_path / "a.csv").write_text("query,match,accepted\n5,1,true\n6,2,no\n")
    t = read_loops_csv(tmp_path / "a.csv")
    np.testing.assert_array_equal(t.accepted, [True, False])
    assert t.T_match_query is None
    (tmp_path / "b.csv").write_text("q,m,accepted\n1,2,1\n")
    with pytest.raises(EvaluationError, match="no query frame column"):
        read_loops_csv(tmp_path / "b.csv")
    (tmp_path / "c.csv").write_text("query_frame,match_frame,accepted\n1,2,maybe\n")
    with pytest.raises(EvaluationError, match=r"c\.csv:2: accepted"):
        read_loops_csv(tmp_path / "c.csv")
    with pytest.raises(EvaluationError, match="frame 9999 has no GT pose"):
        loop_metrics(_two_laps(), read_loops_csv(_write(tmp_path / "d.csv", "query_frame,match_frame,accepted\n9999,1,1\n")))


def _write(p: Path, text: str) -> Path:
    p.write_text(text)
    return p


def test_cli_loops(tmp_path: Path) -> None:
    P = _two_laps()
    write_kitti(tmp_path / "gt.txt", P)
    with (tmp_path / "loops.csv").open("w") as fh:
        LoopsCsvWriter(fh).write(LoopRecord(310, 10, True, 0.9, 20, "accepted", _rel(P, 10, 310)))
    out = tmp_path / "l.json"
    assert main(["eval", "--gt", str(tmp_path / "gt.txt"), "--est", str(tmp_path / "gt.txt"),
                 "--loops", str(tmp_path / "loops.csv"), "--json", str(out)]) == 0
    lp = json.loads(out.read_text())["gt.txt"]["loops"]
    assert lp["precision"] == 1.0 and lp["loop_pose_rr"] == 1.0 and lp["revisits_closed"] == 1
