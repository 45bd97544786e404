from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.errors import DataError
from sgm_odometry.io.loops_csv import LoopRecord, LoopsCsvWriter, read_loops_csv


def test_roundtrip(tmp_path: Path) -> None:
    T = np.eye(4)
    T[:3, 3] = [1.5, -2.0, 0.25]
    p = tmp_path / "loops.csv"
    with p.open("w", newline="") as fh:
        w = LoopsCsvWriter(fh)
        w.write(LoopRecord(4501, 52, True, 0.93, 17, "ok", T))
        w.write(LoopRecord(900, 10, False, 0.2, 0, "too few matches", None))
    recs = read_loops_csv(p)
    assert [r.accepted for r in recs] == [True, False]
    np.testing.assert_array_equal(recs[0].T_match_query, T)
    assert recs[1].T_match_query is None and recs[1].reason == "too few matches"


def test_malformed(tmp_path: Path) -> None:
    p = tmp_path / "loops.csv"
    p.write_text("a,b\n1,2\n")
    with pytest.raises(DataError, match="not a loops.csv"):
        read_loops_csv(p)
    p.write_text("query_frame,match_frame,accepted,score,n_matches,reason\nx,1,1,0.5,3,ok\n")
    with pytest.raises(DataError, match=":2: malformed"):
        read_loops_csv(p)
